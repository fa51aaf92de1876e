"""Segment geometry: robust inverse vs the paper's closed form; one control tick.

Each family has 1e5 random quads (random pose, scale and orientation), one
point each at known (λ, α) in [0, 1]²; a call inverts all of them at once
(per-quad setup included).  Errors are maximum absolute parameter errors.
"""

from __future__ import annotations

import numpy as np

from benchmarks.runner import Row, median_time
from drake_skin.skin.segments import (
    ContactGeometry,
    QuadInverse,
    ReadingStatus,
    bilinear,
    contact_points,
    contact_rows,
    inverse_bilinear,
    locate,
    locate_rows,
    quad_is_valid,
)
from tests.oracles.segments_reference import closed_form_reference, locate_on_patch

N_POINTS = 100_000
N_SEGMENTS = 45
ERROR_GOAL = 1e-9


def _pose(rng: np.random.Generator, v: np.ndarray) -> np.ndarray:
    """Random rotation, scale (0.5–5 V), offset and orientation per quad."""
    n = len(v)
    ang = rng.uniform(0, 2 * np.pi, n)
    c, s = np.cos(ang), np.sin(ang)
    rot = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)  # (n, 2, 2)
    v = np.einsum("nkd,nde->nke", v, rot) * rng.uniform(0.5, 5.0, (n, 1, 1))
    flip = rng.random(n) < 0.5
    v[flip, :, 0] *= -1.0
    return v + rng.uniform(-2.0, 2.0, (n, 1, 2))


def _rectangles(rng: np.random.Generator, n: int) -> np.ndarray:
    w, h = rng.uniform(0.2, 1.0, (2, n))
    z = np.zeros(n)
    return np.stack([np.stack([z, z], -1), np.stack([z, h], -1), np.stack([w, h], -1),
                     np.stack([w, z], -1)], axis=1)


def _trapezoids(rng: np.random.Generator, n: int, eps: float = 0.0) -> np.ndarray:
    """v1v4 ∥ v2v3 (F = 0), or v1v2 ∥ v4v3 (A = 0) for half of them (rolled).

    ``eps`` > 0 lifts v3 by up to eps: near-degenerate, F ~ eps.
    """
    w, h, top = rng.uniform(0.2, 1.0, (3, n))
    k = rng.uniform(-0.4, 0.4, n)
    z = np.zeros(n)
    v = np.stack([np.stack([z, z], -1), np.stack([k, h], -1), np.stack([k + top, h], -1),
                  np.stack([w, z], -1)], axis=1)
    v[:, 2, 1] += rng.uniform(-eps, eps, n)
    half = n // 2
    v[:half] = np.roll(v[:half], 1, axis=1)
    return v


def _generic(rng: np.random.Generator, n: int) -> np.ndarray:
    """Well-shaped convex quads: 4 sorted angles on a ring of radius 0.6–1."""
    out = []
    while sum(len(o) for o in out) < n:
        ang = np.sort(rng.uniform(0, 2 * np.pi, (n, 4)), axis=1)
        rad = rng.uniform(0.6, 1.0, (n, 4))
        v = np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=-1)
        out.append(v[quad_is_valid(v, rtol=0.05)])
    return np.concatenate(out)[:n]


def _family_rows(name: str, v: np.ndarray, rng: np.random.Generator,
                 closed_metric: str) -> list[Row]:
    lam, alpha = rng.uniform(0, 1, (2, len(v)))
    u = bilinear(v, lam, alpha)
    n = len(v)
    rows = []
    t = median_time(lambda: inverse_bilinear(v, u), repeats=5)
    got = inverse_bilinear(v, u)
    err = max(np.max(np.abs(got[0] - lam)), np.max(np.abs(got[1] - alpha)))
    rows.append(Row(f"inverse/{name}/robust", t * 1e6, "us", note=f"{t / n * 1e9:.0f} ns/point, "
                    f"{n} points"))
    rows.append(Row(f"inverse/{name}/robust_max_error", err, "", goal=f"< {ERROR_GOAL:g}",
                    met=bool(err < ERROR_GOAL)))
    t = median_time(lambda: closed_form_reference(v, u), repeats=5)
    ref = closed_form_reference(v, u)
    rows.append(Row(f"inverse/{name}/closed_form", t * 1e6, "us",
                    note=f"{t / n * 1e9:.0f} ns/point (reference only)"))
    finite = np.isfinite(ref[0]) & np.isfinite(ref[1])
    with np.errstate(invalid="ignore"):
        ref_err = np.maximum(np.abs(ref[0] - lam), np.abs(ref[1] - alpha))
    if closed_metric == "error":
        rows.append(Row(f"inverse/{name}/closed_form_max_error", float(np.nanmax(ref_err)), "",
                        note=f"non-finite {100 * (1 - finite.mean()):.3g} %"))
    else:
        failed = ~finite | (ref_err > 1e-6)
        rows.append(Row(f"inverse/{name}/closed_form_failed", 100 * failed.mean(), "%",
                        note=f"non-finite {100 * (1 - finite.mean()):.3g} %, "
                             f"the rest off by > 1e-6"))
    return rows


def bench_inverse() -> list[Row]:
    """Robust inverse vs closed form on 1e5 points per quad family."""
    rng = np.random.default_rng(20240601)
    rows = []
    rows += _family_rows("rectangles", _pose(rng, _rectangles(rng, N_POINTS)), rng, "nonfinite")
    rows += _family_rows("trapezoids", _pose(rng, _trapezoids(rng, N_POINTS)), rng, "nonfinite")
    rows += _family_rows("generic", _pose(rng, _generic(rng, N_POINTS)), rng, "error")
    rows += _family_rows("near_degenerate_F1e-9", _pose(rng, _trapezoids(rng, N_POINTS, 1e-9)),
                         rng, "error")
    # The per-tick part only: quads precomputed once.
    v = _pose(rng, _generic(rng, N_POINTS))
    u = bilinear(v, *rng.uniform(0, 1, (2, N_POINTS)))
    inv = QuadInverse(v)
    t = median_time(lambda: inv.locate(u), repeats=5)
    rows.append(Row("inverse/generic/precomputed_locate", t * 1e6, "us",
                    note=f"{t / N_POINTS * 1e9:.0f} ns/point, QuadInverse.locate"))
    return rows


def bench_outside_policy() -> list[Row]:
    """Status shares of noisy readings (σ = 1 % and 5 % of the quad's size)."""
    rng = np.random.default_rng(7)
    v = _generic(rng, N_POINTS)
    size = np.sqrt(np.max(np.sum((v[:, :, None] - v[:, None]) ** 2, -1), axis=(1, 2)))
    u = bilinear(v, *rng.uniform(0, 1, (2, N_POINTS)))
    rows = []
    for sigma in (0.01, 0.05):
        noisy = u + rng.normal(size=u.shape) * (sigma * size)[:, None]
        _, _, status = locate(v, noisy)
        share = np.bincount(status, minlength=4) / len(status) * 100
        for s in ReadingStatus:
            rows.append(Row(f"locate/noise_{sigma:.0%}/{s.name.lower()}", share[s], "%",
                            note="generic quads, tol 0.05"))
    return rows


def _layout(rng: np.random.Generator, n: int):
    """n cylinder-sector segments (90°, r = 6 cm) with generic voltage quads."""
    r, theta, length = 0.06, np.pi / 2, 0.05
    phi = np.array([-theta / 2, theta / 2, theta / 2, -theta / 2])
    x = np.array([0.0, 0.0, length, length])
    corners = np.stack([x, r * np.sin(phi), r * np.cos(phi)], axis=-1)
    normals = np.stack([0 * x, np.sin(phi), np.cos(phi)], axis=-1)
    shift = np.zeros((n, 1, 3))
    shift[:, 0, 0] = np.arange(n) * length
    corners = corners + shift
    normals = np.broadcast_to(normals, (n, 4, 3)).copy()
    bulge = np.tile([0.0, r * (1 - np.cos(theta / 2))], (n, 1))
    return corners, normals, bulge, _pose(rng, _generic(rng, n))


def bench_tick() -> list[Row]:
    """All 45 segments in one call: precomputed QuadInverse.locate + contact_points."""
    rng = np.random.default_rng(45)
    corners, normals, bulge, v = _layout(rng, N_SEGMENTS)
    inv = QuadInverse(v)
    u = bilinear(v, *rng.uniform(0, 1, (2, N_SEGMENTS)))

    def tick(bulge=bulge):
        lam, alpha, _ = inv.locate(u)
        return contact_points(corners, normals, lam, alpha, bulge)

    rows = []
    t = median_time(tick, repeats=21, number=20)
    rows.append(Row("tick/45_segments/locate+contact_points", t * 1e6, "us",
                    note="curved (bulged) patches"))
    t = median_time(lambda: tick(None), repeats=21, number=20)
    rows.append(Row("tick/45_segments/locate+contact_points_flat", t * 1e6, "us",
                    note="bulge=None"))
    t = median_time(lambda: inv.locate(u), repeats=21, number=20)
    rows.append(Row("tick/45_segments/locate", t * 1e6, "us"))
    # The compiled kernels (the segment mapper's per-tick path): the same numbers.
    geometry = ContactGeometry(corners, normals, bulge)
    q, g, index = inv.table, geometry.table, np.arange(N_SEGMENTS)
    ux, uy = u[:, 0].copy(), u[:, 1].copy()
    lam, alpha, status = np.empty(N_SEGMENTS), np.empty(N_SEGMENTS), np.empty(N_SEGMENTS, np.int64)
    c, n_hat = np.empty((N_SEGMENTS, 3)), np.empty((N_SEGMENTS, 3))

    def compiled():
        locate_rows(q, index, ux, uy, 0.05, True, lam, alpha, status)
        contact_rows(g, index, lam, alpha, True, c, n_hat)

    compiled()
    ref = tick()
    err = max(float(np.max(np.abs(c - ref[0]))), float(np.max(np.abs(n_hat - ref[1]))))
    t = median_time(compiled, repeats=21, number=200)
    rows.append(Row("tick/45_segments/compiled_locate+contact", t * 1e6, "us",
                    note=f"locate_rows + contact_rows, curved; max |diff| to numpy {err:.1g}"))
    return rows


def bench_locate_on_patch() -> list[Row]:
    """3-D inverse on 1e4 points within 1 cm of bulged (cylinder) patches."""
    rng = np.random.default_rng(3)
    n = 10_000
    corners, normals, bulge, _ = _layout(rng, N_SEGMENTS)
    seg = rng.integers(0, N_SEGMENTS, n)
    lam, alpha = rng.uniform(0, 1, (2, n))
    height = rng.uniform(-0.01, 0.01, n)
    S, nh = contact_points(corners[seg], normals[seg], lam, alpha, bulge[seg])
    x = S + height[:, None] * nh

    def run():
        return locate_on_patch(corners[seg], normals[seg], bulge[seg], x)

    t = median_time(run, repeats=5)
    got = run()
    err = max(np.max(np.abs(got[0] - lam)), np.max(np.abs(got[1] - alpha)))
    rows = [Row("locate_on_patch/cylinder_1e4", t * 1e6, "us", note=f"{t / n * 1e9:.0f} ns/point"),
            Row("locate_on_patch/cylinder_max_error", err, "", goal="< 1e-06",
                met=bool(err < 1e-6), note="points within 1 cm of 90° sectors, r = 6 cm")]
    # Per-tick sizes (the simulated skin): call overhead dominates.
    for m in (1, N_SEGMENTS):
        i = slice(0, m)
        t = median_time(lambda i=i: locate_on_patch(corners[seg[i]], normals[seg[i]],
                                                    bulge[seg[i]], x[i]), repeats=21, number=10)
        rows.append(Row(f"locate_on_patch/{m}_points", t * 1e6, "us"))
    return rows
