"""Tests of drake_skin.skin.segments: eqs. 1–9 in the consistent forms of docs/errata.md."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from oracles.segments_reference import closed_form_reference, locate_on_patch

from drake_skin.errors import CalibrationError
from drake_skin.signals import DEFAULT_OUTSIDE_TOL
from drake_skin.skin.segments import (
    ContactGeometry,
    QuadInverse,
    ReadingStatus,
    bilinear,
    check_quads,
    contact_forces,
    contact_points,
    contact_rows,
    corner_jacobians,
    inverse_bilinear,
    locate,
    locate_rows,
    quad_is_valid,
)

UNIT_SQUARE = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]])
# A generic convex quad: no two sides parallel (F and A both nonzero).
GENERIC = np.array([[0.0, 0.0], [0.1, 1.0], [1.3, 1.4], [1.1, -0.2]])


def _rotate(v: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return v @ np.array([[c, s], [-s, c]])


def _mirror(v: np.ndarray) -> np.ndarray:
    """The same shape with the opposite orientation (x -> -x)."""
    return v * np.array([-1.0, 1.0])


def _grid(n: int = 11) -> tuple[np.ndarray, np.ndarray]:
    """Parameters on an n×n grid, including the corners and edges."""
    lam, alpha = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    return lam.ravel(), alpha.ravel()


HAND_MADE = {
    "unit_square": UNIT_SQUARE,
    "rotated_rectangle": _rotate(np.array([[0, 0], [0, 0.4], [2.0, 0.4], [2.0, 0]]), 0.7) + 3.0,
    "parallelogram": np.array([[0.0, 0.0], [0.5, 1.0], [2.5, 1.0], [2.0, 0.0]]),
    # sides v1v4 and v2v3 parallel: F = 0
    "trapezoid_F0": np.array([[0.0, 0.0], [0.3, 1.0], [1.2, 1.0], [2.0, 0.0]]),
    # sides v1v2 and v4v3 parallel: A = 0
    "trapezoid_A0": np.array([[0.0, 0.0], [0.0, 2.0], [1.0, 1.4], [1.0, 0.5]]),
    "generic": GENERIC,
}
ALL_HAND_MADE = {**HAND_MADE, **{f"{k}_mirrored": _mirror(v) for k, v in HAND_MADE.items()}}


# --------------------------------------------------------------------------- bilinear


def test_bilinear_reproduces_corners_2d_and_3d():
    corners3 = np.array([[0.0, 0, 0], [0, 1, 0.2], [1, 1, 0.5], [1, 0, -0.1]])
    for corners in (UNIT_SQUARE, corners3):
        got = bilinear(corners, np.array([0, 0, 1, 1]), np.array([0, 1, 1, 0]))
        np.testing.assert_array_equal(got, corners)


def test_bilinear_weights_and_broadcasting():
    v = np.stack([GENERIC, 2 * GENERIC])  # (2, 4, 2)
    got = bilinear(v, 0.25, np.array([0.5, 0.75]))
    w = np.array([[0.375, 0.375, 0.125, 0.125], [0.1875, 0.5625, 0.1875, 0.0625]])
    np.testing.assert_allclose(got, np.einsum("nk,nkd->nd", w, v), rtol=0, atol=1e-15)
    assert bilinear(GENERIC, np.zeros((3, 5)), 0.5).shape == (3, 5, 2)


# --------------------------------------------------------------------------- inverse


def test_unit_square_inverse_is_identity():
    lam, alpha = inverse_bilinear(UNIT_SQUARE, np.array([0.3, 0.7]))
    assert (lam, alpha) == pytest.approx((0.3, 0.7), abs=1e-15)


@pytest.mark.parametrize("name", sorted(ALL_HAND_MADE))
def test_hand_made_round_trip(name):
    v = ALL_HAND_MADE[name]
    assert quad_is_valid(v)
    lam, alpha = _grid()
    u = bilinear(v, lam, alpha)
    got_lam, got_alpha = inverse_bilinear(v, u)  # one quad, 121 points
    np.testing.assert_allclose(got_lam, lam, rtol=0, atol=1e-13)
    np.testing.assert_allclose(got_alpha, alpha, rtol=0, atol=1e-13)
    # Without the Newton step it is already accurate.
    got_lam, got_alpha = inverse_bilinear(v, u, polish=False)
    np.testing.assert_allclose(got_lam, lam, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got_alpha, alpha, rtol=0, atol=1e-12)


def test_hand_made_shapes_have_the_claimed_degeneracy():
    J = {k: corner_jacobians(v) for k, v in HAND_MADE.items()}
    # corner Jacobians: (ab, ab + A, ab - F + A, ab - F)
    A = {k: j[1] - j[0] for k, j in J.items()}
    F = {k: j[0] - j[3] for k, j in J.items()}
    for k in ("unit_square", "rotated_rectangle", "parallelogram"):
        assert A[k] == pytest.approx(0, abs=1e-15) and F[k] == pytest.approx(0, abs=1e-15)
    assert F["trapezoid_F0"] == 0 and A["trapezoid_F0"] != 0
    assert A["trapezoid_A0"] == 0 and F["trapezoid_A0"] != 0
    assert A["generic"] != 0 and F["generic"] != 0
    assert np.all(J["generic"] > 0) and np.all(corner_jacobians(_mirror(GENERIC)) < 0)


def test_extrapolates_outside_the_quad():
    lam = np.array([-0.3, 1.2, 0.5, 1.5])
    alpha = np.array([0.5, -0.2, 1.4, 1.5])
    for v in (GENERIC, _mirror(GENERIC), HAND_MADE["trapezoid_F0"]):
        got = inverse_bilinear(v, bilinear(v, lam, alpha))
        np.testing.assert_allclose(got, (lam, alpha), rtol=0, atol=1e-12)


def test_quad_inverse_precomputed_and_indexed():
    v = np.stack(list(ALL_HAND_MADE.values()))  # (12, 4, 2)
    rng = np.random.default_rng(3)
    lam, alpha = rng.uniform(0, 1, (2, len(v)))
    u = bilinear(v, lam, alpha)
    inv = QuadInverse(v)
    assert inv.shape == (len(v),)
    np.testing.assert_allclose(inv(u), (lam, alpha), rtol=0, atol=1e-13)
    index = np.array([7, 2, 2, 11])
    got_lam, got_alpha, status = inv.locate(u[index], index=index)
    np.testing.assert_allclose(got_lam, lam[index], rtol=0, atol=1e-13)
    np.testing.assert_allclose(got_alpha, alpha[index], rtol=0, atol=1e-13)
    assert np.all(status == ReadingStatus.INSIDE)


# --------------------------------------------------------------------------- outside policy


@pytest.mark.parametrize("v", [UNIT_SQUARE, GENERIC, _mirror(GENERIC)])
def test_locate_inside_clamped_outside(v):
    lam = np.array([0.0, 1.0, 0.4, 1.03, -0.04, 0.4, 1.3, 0.4, -0.5])
    alpha = np.array([1.0, 0.0, 0.6, 0.4, 0.5, 1.02, 0.4, -0.2, 1.5])
    expected = [ReadingStatus.INSIDE] * 3 + [ReadingStatus.CLAMPED] * 3 + [
        ReadingStatus.OUTSIDE] * 3
    got_lam, got_alpha, status = locate(v, bilinear(v, lam, alpha))
    assert status.tolist() == expected
    np.testing.assert_allclose(got_lam, np.clip(lam, 0, 1), rtol=0, atol=1e-13)
    np.testing.assert_allclose(got_alpha, np.clip(alpha, 0, 1), rtol=0, atol=1e-13)
    # The tolerance is the documented knob between CLAMPED and OUTSIDE.
    assert DEFAULT_OUTSIDE_TOL == 0.05
    _, _, status = locate(v, bilinear(v, lam, alpha), tol=0.6)
    assert ReadingStatus.OUTSIDE not in status.tolist()


def test_locate_no_preimage():
    # a = (1, 0), b = (0, 1), e = (1, 1): J = 1 + λ + α, fold on λ + α = −1.
    # u = (λ(1+α), α(1+λ)); (−1, −1) is beyond the fold: no (λ, α) maps to it.
    v = np.array([[0.0, 0.0], [0.0, 1.0], [2.0, 2.0], [1.0, 0.0]])
    u = np.array([[-1.0, -1.0], [0.5, 0.5], [np.nan, 0.0]])
    lam, alpha, status = locate(v, u)
    assert status.tolist() == [ReadingStatus.NO_PREIMAGE, ReadingStatus.INSIDE,
                               ReadingStatus.NO_PREIMAGE]
    # No preimage: the fold point's parameters (√Δ := 0: λ = α = −1/2), clamped.
    # Non-finite reading: the patch centre.  Always finite, always in [0, 1]².
    inside = (np.sqrt(3.0) - 1) / 2  # λ = α = t with t + t² = 1/2
    np.testing.assert_allclose(lam, [0.0, inside, 0.5], rtol=0, atol=1e-15)
    np.testing.assert_allclose(alpha, [0.0, inside, 0.5], rtol=0, atol=1e-15)
    raw = QuadInverse(v)(u[:1])
    np.testing.assert_allclose(raw, [[-0.5], [-0.5]], rtol=0, atol=1e-15)


def test_locate_scalar_reading():
    lam, alpha, status = locate(UNIT_SQUARE, np.array([1.02, 0.5]))
    assert (float(lam), float(alpha), int(status)) == (1.0, 0.5, ReadingStatus.CLAMPED)


# --------------------------------------------------------------------------- hypothesis round trip

FAMILIES = ("rectangle", "parallelogram", "trapezoid", "near_degenerate", "generic")


@st.composite
def quads(draw) -> np.ndarray:
    """Random valid quads of every family, any pose, scale and orientation."""
    family = draw(st.sampled_from(FAMILIES))
    w = draw(st.floats(0.2, 1.0))
    h = draw(st.floats(0.2, 1.0))
    k = draw(st.floats(-0.4, 0.4))
    if family == "rectangle":
        v = np.array([[0, 0], [0, h], [w, h], [w, 0]])
    elif family == "parallelogram":
        v = np.array([[0, 0], [k, h], [w + k, h], [w, 0]])
    elif family in ("trapezoid", "near_degenerate"):
        top = draw(st.floats(0.2, 1.0))
        v = np.array([[0, 0], [k, h], [k + top, h], [w, 0]])
        if family == "near_degenerate":  # F = w·δ ~ 1e-9
            v = v + np.array([[0, 0], [0, 0], [0, draw(st.floats(-2e-9, 2e-9))], [0, 0]])
    else:
        jitter = draw(st.lists(st.floats(-0.2, 0.2), min_size=8, max_size=8))  # J >= 0.2
        v = UNIT_SQUARE + np.reshape(jitter, (4, 2))
    v = np.roll(np.asarray(v, dtype=float), draw(st.integers(0, 3)), axis=0)  # F=0 <-> A=0
    if draw(st.booleans()):
        v = _mirror(v)
    scale = 10.0 ** draw(st.floats(-1, 1))
    offset = np.array([draw(st.floats(-5, 5)), draw(st.floats(-5, 5))])
    return _rotate(v * scale, draw(st.floats(0, 2 * np.pi))) + offset


@settings(derandomize=True, max_examples=300, deadline=None)
@given(v=quads(), lam0=st.floats(0, 1), alpha0=st.floats(0, 1))
def test_round_trip_random_quads(v, lam0, alpha0):
    assert quad_is_valid(v)
    lam, alpha = _grid(6)
    lam, alpha = np.append(lam, lam0), np.append(alpha, alpha0)
    got_lam, got_alpha, status = locate(v, bilinear(v, lam, alpha))
    assert np.max(np.abs(got_lam - lam)) < 1e-9
    assert np.max(np.abs(got_alpha - alpha)) < 1e-9
    assert np.all(status == ReadingStatus.INSIDE)


# --------------------------------------------------------------------------- closed form


def test_closed_form_agrees_on_generic_quads():
    rng = np.random.default_rng(7)
    v = UNIT_SQUARE + rng.uniform(-0.2, 0.2, (2000, 4, 2))
    v[1::2] = _mirror(v[1::2])  # both orientations
    assert np.all(quad_is_valid(v))
    lam, alpha = rng.uniform(0, 1, (2, len(v)))
    u = bilinear(v, lam, alpha)
    ref = closed_form_reference(v, u)
    robust = inverse_bilinear(v, u)
    assert np.all(np.isfinite(ref))
    np.testing.assert_allclose(ref, robust, rtol=0, atol=1e-9)
    np.testing.assert_allclose(robust, (lam, alpha), rtol=0, atol=1e-13)


def test_closed_form_fails_on_rectangles_and_trapezoids():
    lam, alpha = _grid(5)
    for name in ("unit_square", "rotated_rectangle", "parallelogram"):
        v = HAND_MADE[name]  # F = A = 0 (up to round-off when rotated)
        ref_lam, ref_alpha = closed_form_reference(v, bilinear(v, lam, alpha))
        recovered = (np.isfinite(ref_lam) & np.isfinite(ref_alpha)
                     & (np.abs(ref_lam - lam) < 1e-6) & (np.abs(ref_alpha - alpha) < 1e-6))
        assert not np.any(recovered), name
        assert not np.any(np.isfinite(ref_lam)), name
    v = HAND_MADE["unit_square"]
    assert not np.any(np.isfinite(closed_form_reference(v, bilinear(v, lam, alpha))))
    v = HAND_MADE["trapezoid_F0"]  # F = 0: λ fails, α is fine
    ref_lam, ref_alpha = closed_form_reference(v, bilinear(v, lam, alpha))
    assert not np.any(np.isfinite(ref_lam))
    np.testing.assert_allclose(ref_alpha, alpha, rtol=0, atol=1e-12)
    v = HAND_MADE["trapezoid_A0"]  # A = 0: α fails, λ is fine
    ref_lam, ref_alpha = closed_form_reference(v, bilinear(v, lam, alpha))
    assert not np.any(np.isfinite(ref_alpha))
    np.testing.assert_allclose(ref_lam, lam, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- validation

DART = np.array([[0.0, 0.0], [0.0, 1.0], [0.3, 0.3], [1.0, 0.0]])
BOW_TIE = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [1.0, 1.0]])
ZERO_AREA = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 2.0], [0.0, 3.0]])
NAN_QUAD = np.where(UNIT_SQUARE == 1.0, np.nan, UNIT_SQUARE)


def test_quad_is_valid():
    v = np.stack([UNIT_SQUARE, _mirror(UNIT_SQUARE), GENERIC, DART, BOW_TIE, ZERO_AREA,
                  NAN_QUAD, UNIT_SQUARE[[0, 0, 2, 3]]])
    assert quad_is_valid(v).tolist() == [True, True, True] + [False] * 5
    assert quad_is_valid(v.reshape(2, 4, 4, 2)).shape == (2, 4)
    with pytest.raises(ValueError):
        quad_is_valid(np.zeros((3, 2)))


@pytest.mark.parametrize(("bad", "reason"), [(DART, "non-convex"), (BOW_TIE, "self-intersecting"),
                                             (ZERO_AREA, "degenerate"), (NAN_QUAD, "non-finite")])
def test_check_quads_names_the_segment(bad, reason):
    v = np.stack([UNIT_SQUARE, GENERIC, bad])
    check_quads(v[:2], where="layout.yaml", ids=[10, 11])  # fine
    with pytest.raises(CalibrationError, match=reason) as info:
        check_quads(v, where="layout.yaml", ids=[10, 11, 42])
    assert str(info.value).startswith("layout.yaml: segment 42: voltages: quad ")
    assert info.value.item == "segment 42"
    with pytest.raises(CalibrationError, match=r"segment 2: .*\(also invalid: segments 3\)"):
        check_quads(np.concatenate([v, bad[None]]))


# --------------------------------------------------------------------------- contact points, force


def _random_affine(rng) -> tuple[np.ndarray, np.ndarray]:
    R = rng.normal(size=(3, 3)) + 2 * np.eye(3)
    return R, rng.normal(size=3)


def test_contact_points_reproduce_corners_and_normals():
    rng = np.random.default_rng(11)
    corners = rng.normal(size=(5, 4, 3))
    normals = rng.normal(size=(5, 4, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    for k, (lam, alpha) in enumerate([(0, 0), (0, 1), (1, 1), (1, 0)]):
        c, n = contact_points(corners, normals, np.full(5, lam), np.full(5, alpha))
        np.testing.assert_array_equal(c, corners[:, k])
        np.testing.assert_allclose(n, normals[:, k], rtol=0, atol=1e-15)
    c, n = contact_points(corners[0], normals[0], 0.3, 0.6)  # one segment, shape ()
    assert c.shape == (3,) and n.shape == (3,)
    assert np.linalg.norm(n) == pytest.approx(1.0, abs=1e-15)


def test_flat_patch_equals_errata_affine_form():
    """docs/errata.md eq. 8: c = R·[f; 0] + t with f = bilinear(w), for s_i = M·w_i."""
    rng = np.random.default_rng(5)
    w = np.stack([UNIT_SQUARE * 0.05, GENERIC * 0.03])  # two virtual quads W (2, 4, 2)
    R, t = _random_affine(rng)
    s = np.concatenate([w, np.zeros((2, 4, 1))], axis=-1) @ R.T + t
    normals = np.broadcast_to(np.array([0.0, 0.0, 1.0]), (2, 4, 3))
    lam, alpha = rng.uniform(0, 1, (2, 2))
    f = bilinear(w, lam, alpha)
    expected = np.concatenate([f, np.zeros((2, 1))], axis=-1) @ R.T + t
    c, _ = contact_points(s, normals, lam, alpha)
    np.testing.assert_allclose(c, expected, rtol=0, atol=1e-15)
    c0, _ = contact_points(s, normals, lam, alpha, bulge=np.zeros((2, 2)))
    np.testing.assert_array_equal(c0, c)  # bulge 0 is exactly the flat form


def _cylinder_sector(r: float = 0.06, theta: float = np.pi / 2, length: float = 0.05):
    """Corners and radial normals of a sector curved along α (λ along the axis x)."""
    phi = np.array([-theta / 2, theta / 2, theta / 2, -theta / 2])
    x = np.array([0.0, 0.0, length, length])
    corners = np.stack([x, r * np.sin(phi), r * np.cos(phi)], axis=-1)
    normals = np.stack([0 * x, np.sin(phi), np.cos(phi)], axis=-1)
    bulge = np.array([0.0, r * (1 - np.cos(theta / 2))])
    return corners, normals, bulge


@pytest.mark.parametrize("theta_deg", [30.0, 90.0, 150.0])
@pytest.mark.parametrize("concave", [False, True])
def test_bulged_cylinder_sector_lies_on_the_cylinder(theta_deg, concave):
    r = 0.06
    corners, normals, bulge = _cylinder_sector(r, np.radians(theta_deg))
    if concave:  # the inside of the sector: normals towards the axis, negative height
        normals, bulge = -normals, -bulge
    lam, alpha = _grid(41)
    c, n = contact_points(corners, normals, lam, alpha, bulge)
    radius = np.hypot(c[:, 1], c[:, 2])
    assert np.max(np.abs(radius - r)) < 0.3e-3  # the goal; it is in fact exact:
    assert np.max(np.abs(radius - r)) < 1e-12
    radial = c * [0, 1, 1] / r
    np.testing.assert_allclose(n, -radial if concave else radial, rtol=0, atol=1e-12)
    mid, _ = contact_points(corners, normals, 0.5, 0.5, bulge)
    chord, _ = contact_points(corners, normals, 0.5, 0.5)
    assert mid[2] - chord[2] == pytest.approx(abs(bulge[1]), abs=1e-15)  # h at mid-span


def _curved_patch():
    """A non-planar, doubly bulged patch with interpolated (non-radial) normals."""
    corners = np.array([[0.0, 0.0, 0.0], [0.0, 0.05, 0.004], [0.06, 0.055, -0.002],
                        [0.05, -0.005, 0.003]])
    normals = np.array([[-0.2, -0.3, 1.0], [-0.1, 0.4, 1.0], [0.3, 0.3, 1.0], [0.25, -0.2, 1.0]])
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    return corners, normals, np.array([0.004, 0.008])


@pytest.mark.parametrize("patch", ["flat", "cylinder", "curved"])
def test_locate_on_patch_round_trip(patch):
    rng = np.random.default_rng(13)
    if patch == "flat":
        R, t = _random_affine(rng)
        corners = np.concatenate([GENERIC * 0.04, np.zeros((4, 1))], axis=-1) @ R.T + t
        normals = np.cross(R[:, 0], R[:, 1]) + 0.1 * rng.normal(size=(4, 3))
        normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
        bulge = None
    elif patch == "cylinder":
        corners, normals, bulge = _cylinder_sector()
    else:
        corners, normals, bulge = _curved_patch()
    lam, alpha = rng.uniform(-0.1, 1.1, (2, 500))
    height = rng.uniform(-0.01, 0.01, 500)
    S, n = contact_points(corners, normals, lam, alpha, bulge)
    got_lam, got_alpha, got_h = locate_on_patch(corners, normals, bulge, S + height[:, None] * n)
    assert np.max(np.abs(got_lam - lam)) < 1e-9
    assert np.max(np.abs(got_alpha - alpha)) < 1e-9
    assert np.max(np.abs(got_h - height)) < 1e-12


def test_locate_on_patch_many_segments_at_once():
    corners, normals, bulge = _cylinder_sector()
    corners = np.stack([corners, corners + [0.1, 0, 0], _curved_patch()[0]])
    normals = np.stack([normals, normals, _curved_patch()[1]])
    bulge = np.stack([bulge, bulge, _curved_patch()[2]])
    lam, alpha, height = np.array([0.2, 0.9, 0.5]), np.array([0.5, 0.1, 0.0]), 0.003
    S, n = contact_points(corners, normals, lam, alpha, bulge)
    got = locate_on_patch(corners, normals, bulge, S + height * n)
    np.testing.assert_allclose(got, (lam, alpha, np.full(3, height)), rtol=0, atol=1e-12)


def test_contact_forces_push_inward():
    rng = np.random.default_rng(17)
    n_hat = rng.normal(size=(6, 3))
    n_hat /= np.linalg.norm(n_hat, axis=-1, keepdims=True)
    pressure = np.array([0.0, 0.5, 1.0, 2.0, 10.0, 3.0])
    force = contact_forces(n_hat, pressure)
    np.testing.assert_array_equal(force, -pressure[:, None] * n_hat)
    np.testing.assert_allclose(np.sum(force * n_hat, axis=-1), -pressure, rtol=1e-15)
    assert contact_forces(n_hat[0], 2.0).tolist() == (-2.0 * n_hat[0]).tolist()


# ------------------------------------------------------------------------ the per-tick fast forms


def _reference_locate(v, u, tol=DEFAULT_OUTSIDE_TOL, polish=True):
    """QuadInverse.locate as first written (one quad parameter per line), the reference
    for the blocked per-tick implementation: the numbers must be the same, bit for bit."""
    v = np.asarray(v, float)
    u = np.asarray(u, float)
    v1 = v[..., 0, :]
    a, b = v[..., 3, :] - v1, v[..., 1, :] - v1
    e = v[..., 2, :] - v[..., 1, :] - a
    ax, ay, bx, by, ex, ey = a[..., 0], a[..., 1], b[..., 0], b[..., 1], e[..., 0], e[..., 1]
    ab, A, F = ax * by - ay * bx, ex * by - ey * bx, ex * ay - ey * ax
    s = np.where(ab + 0.5 * (A - F) >= 0.0, 1.0, -1.0)
    dx, dy = u[..., 0] - v1[..., 0], u[..., 1] - v1[..., 1]
    G, B, de = dx * by - dy * bx, dx * ay - dy * ax, dx * ey - dy * ex
    D, C = de - ab, de + ab
    FG4 = 4.0 * F * G
    DD = D * D
    delta = DD - FG4
    no_preimage = delta < -1e-12 * (DD + np.abs(FG4))
    r = s * np.sqrt(np.maximum(delta, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        t, t2 = -D - r, r - D
        first = np.abs(t) >= np.abs(t2)
        lam = np.where(first, t, 2.0 * G) / np.where(first, 2.0 * F, t2)
        t, t2 = r - C, -C - r
        first = np.abs(t) >= np.abs(t2)
        alpha = np.where(first, t, 2.0 * B) / np.where(first, 2.0 * A, t2)
        if polish:
            j1x, j1y = ax + alpha * ex, ay + alpha * ey
            j2x, j2y = bx + lam * ex, by + lam * ey
            rx, ry = lam * ax + alpha * j2x - dx, lam * ay + alpha * j2y - dy
            det = j1x * j2y - j1y * j2x
            det = np.where(no_preimage | (det == 0.0), np.inf, det)
            lam = lam - (rx * j2y - ry * j2x) / det
            alpha = alpha - (j1x * ry - j1y * rx) / det
        lam_c, alpha_c = np.clip(lam, 0.0, 1.0), np.clip(alpha, 0.0, 1.0)
        excess = np.maximum(np.abs(lam - lam_c), np.abs(alpha - alpha_c))
        status = np.array(excess > 1e-10, dtype=np.int8) + (excess > tol)
    nan = np.isnan(excess)
    status[no_preimage | nan] = ReadingStatus.NO_PREIMAGE
    return np.where(nan, 0.5, lam_c), np.where(nan, 0.5, alpha_c), status


@settings(derandomize=True, max_examples=200, deadline=None)
@given(v=quads(), seed=st.integers(0, 2**32 - 1), polish=st.booleans())
def test_quad_inverse_is_the_reference_bit_for_bit(v, seed, polish):
    rng = np.random.default_rng(seed)
    quads_ = np.stack([v, _mirror(v), HAND_MADE["trapezoid_F0"], GENERIC])
    u = bilinear(quads_, *rng.uniform(-0.4, 1.4, (2, 4))) + rng.normal(0, 0.05, (4, 2))
    u[3] = [np.nan, 0.5] if seed % 3 == 0 else u[3]
    for got, want in zip(locate(quads_, u, polish=polish), _reference_locate(quads_, u,
                                                                             polish=polish),
                         strict=True):
        assert got.dtype == want.dtype and got.shape == want.shape
        np.testing.assert_array_equal(got, want)
    index = rng.integers(0, 4, 7)  # repeated, unordered selections; one quad, many points
    got = QuadInverse(quads_).locate(u[index], index=index)
    for g, w in zip(got, _reference_locate(quads_[index], u[index]), strict=True):
        np.testing.assert_array_equal(g, w)
    for g, w in zip(locate(v, u), _reference_locate(v, u), strict=True):
        np.testing.assert_array_equal(g, w)


@pytest.mark.parametrize("bulged", [False, True])
def test_contact_geometry_is_contact_points_bit_for_bit(bulged):
    rng = np.random.default_rng(7)
    n = 12
    corners = rng.normal(0, 0.05, (n, 4, 3))
    normals = rng.normal(0, 1, (n, 4, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    bulge = rng.uniform(-0.004, 0.004, (n, 2)) * (np.arange(n) % 3 != 0)[:, None]
    geometry = ContactGeometry(corners, normals, bulge if bulged else None)
    for index in (None, np.array([3, 0, 11, 3]), np.arange(n)[::-1]):
        k = n if index is None else len(index)
        lam, alpha = rng.uniform(0, 1, (2, k))
        lam[0], alpha[-1] = 0.0, 1.0
        sel = slice(None) if index is None else index
        want = contact_points(corners[sel], normals[sel], lam, alpha,
                              bulge[sel] if bulged else None)
        for got, ref in zip(geometry(lam, alpha, index=index), want, strict=True):
            np.testing.assert_array_equal(got, ref)


# ------------------------------------------------------------------------ the compiled kernels


@settings(derandomize=True, max_examples=200, deadline=None)
@given(v=quads(), seed=st.integers(0, 2**32 - 1), polish=st.booleans())
def test_compiled_locate_is_the_reference_bit_for_bit(v, seed, polish):
    """locate_rows / QuadInverse.locate_compiled == the numpy reference, on random quads
    of every family and readings inside, near and far outside, beyond the fold, NaN."""
    rng = np.random.default_rng(seed)
    quads_ = np.stack([v, _mirror(v), HAND_MADE["trapezoid_F0"], GENERIC,
                       np.array([[0.0, 0.0], [0.0, 1.0], [2.0, 2.0], [1.0, 0.0]])])
    index = rng.integers(0, len(quads_), 40)
    u = bilinear(quads_[index], *rng.uniform(-0.6, 1.6, (2, len(index))))
    u += rng.normal(0, 0.05, u.shape)
    u[0] = [-1.0, -1.0] if index[0] == 4 else u[0]  # beyond that quad's fold
    u[1] = [np.nan, 0.5] if seed % 3 == 0 else u[1]
    inv = QuadInverse(quads_)
    want = _reference_locate(quads_[index], u, polish=polish)
    if polish:
        for got, ref in zip(inv.locate_compiled(u, index=index), want, strict=True):
            assert got.dtype == ref.dtype and got.shape == ref.shape
            np.testing.assert_array_equal(got, ref)
    lam, alpha, status = np.empty(len(index)), np.empty(len(index)), np.empty(len(index),
                                                                             np.int64)
    locate_rows(inv.table, index, u[:, 0].copy(), u[:, 1].copy(), DEFAULT_OUTSIDE_TOL, polish,
                lam, alpha, status)
    np.testing.assert_array_equal(lam, want[0])
    np.testing.assert_array_equal(alpha, want[1])
    np.testing.assert_array_equal(status, want[2])


@settings(derandomize=True, max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), bulged=st.booleans())
def test_compiled_contact_points_are_the_reference(seed, bulged):
    """contact_rows / ContactGeometry.compiled == contact_points (1e-15; in practice the
    same bits) on random patches, flat and curved (arc profile), concave and convex."""
    rng = np.random.default_rng(seed)
    n = 9
    corners = rng.normal(0, 0.05, (n, 4, 3))
    normals = rng.normal(0, 1, (n, 4, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    bulge = rng.uniform(-0.004, 0.004, (n, 2)) * (np.arange(n) % 3 != 0)[:, None]
    geometry = ContactGeometry(corners, normals, bulge if bulged else None)
    index = rng.integers(0, n, 30)
    lam, alpha = rng.uniform(0, 1, (2, len(index)))
    lam[:2], alpha[2:4] = (0.0, 1.0), (1.0, 0.0)
    want = contact_points(corners[index], normals[index], lam, alpha,
                          bulge[index] if bulged else None)
    got = geometry.compiled(lam, alpha, index=index)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-15)
    c, n_hat = np.empty((len(index), 3)), np.empty((len(index), 3))
    contact_rows(geometry.table, index, lam, alpha, geometry.curved, c, n_hat)
    np.testing.assert_array_equal(c, got[0])
    np.testing.assert_array_equal(n_hat, got[1])
