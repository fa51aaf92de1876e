"""Segment geometry: voltage quad -> patch parameters -> contact point and force.

The paper's eqs. 1–9 in the consistent forms of ``docs/errata.md``, as pure,
vectorised numpy functions over any number of segments or points.

Corner map (everywhere: voltages v, link corners s, normals n)::

    (λ, α) = (0, 0) -> corner 1     (0, 1) -> corner 2
             (1, 1) -> corner 3     (1, 0) -> corner 4
    weights  (1−λ)(1−α), (1−λ)α, λα, λ(1−α)   for corners 1..4

With ``a = v4−v1``, ``b = v2−v1``, ``e = v3−v2−a`` and ``d = u−v1``, eq. (1)
reads ``d = λa + αb + λαe``.  Eliminating one parameter gives
``Fλ² + Dλ + G = 0`` and ``Aα² + Cα + B = 0`` with ``A = e×b``, ``F = e×a``,
``B = d×a``, ``G = d×b``, ``C = d×e + a×b``, ``D = d×e − a×b`` and the common
discriminant ``Δ = D² − 4FG = C² − 4AB``.  The Jacobian of eq. (1) is
``J = a×b − Fλ + Aα``; at the solution ``√Δ = |J|``.

The inverse (:class:`QuadInverse`, :func:`inverse_bilinear`)
    uses the orientation sign ``s = sign(a×b + (A−F)/2)`` (the sign of J, so
    clockwise and counter-clockwise quads both work), ``√max(Δ, 0)`` and the
    cancellation-free root: ``λ = t/(2F)`` with ``t = −D − s√Δ`` when
    ``|t| ≥ |t′|``, else ``λ = 2G/t′`` with ``t′ = −D + s√Δ`` (``t·t′ = 4FG``),
    the same for α with ``(−C + s√Δ)/(2A) = 2B/(−C − s√Δ)``.  It is exact for
    rectangles, parallelograms and trapezoids (F or A = 0) with no branch, and
    one Newton step on the 2×2 system polishes it.  Measured
    (``benchmarks/bench_segments.py``, 1e5 points per family): max parameter
    error ≤ 5e-15 on rectangles, trapezoids, generic and near-degenerate
    (F ~ 1e-9) quads.  The paper's closed form (``closed_form_reference`` in
    ``tests/oracles/segments_reference.py``)
    fails on every rectangle and trapezoid (inf/nan, or garbage when round-off
    makes F or A ~ 1e-17), is off by 1.6e-3 on the near-degenerate ones and by
    1.3e-10 on generic ones.

Policy for readings outside the quad (:func:`locate`, :class:`ReadingStatus`)
    The inverse extrapolates: a reading outside the quad gets λ or α outside
    [0, 1] (the bilinear map is one-to-one on the side of its fold ``J = 0``
    that holds the quad, and the root choice stays on that side).  The excess
    ``ε = max(−λ, λ−1, −α, α−1, 0)`` (parameter units, i.e. fractions of the
    patch's side) then decides:

    - ``ε ≤ 1e-10`` (round-off): ``INSIDE``;
    - ``ε ≤ tol`` (default :data:`~drake_skin.signals.DEFAULT_OUTSIDE_TOL` = 0.05,
      i.e. 5 % of the patch side, about 2.5 mm on a 5 cm patch): ``CLAMPED`` — a
      noisy reading of a touch at the edge; use it with (λ, α) clamped to [0, 1]²;
    - ``ε > tol``: ``OUTSIDE`` — a bad reading; (λ, α) are still returned,
      clamped, but the caller rejects it (and counts it);
    - ``Δ < 0`` beyond round-off (``Δ < −1e-12·(D² + 4|FG|)``): ``NO_PREIMAGE``
      — the reading lies beyond the fold of the bilinear map, no (λ, α) at all
      maps to it.  The returned (λ, α) are those of the fold point (√Δ := 0, no
      Newton step), clamped to [0, 1]²; a non-finite reading is also
      ``NO_PREIMAGE`` and returns the patch centre (0.5, 0.5).  Reject it.

    Returned (λ, α) are always finite and inside [0, 1]², so they are always
    safe to feed to :func:`contact_points`.  Measured (benchmark
    ``segments.outside_policy``) on 1e5 well-shaped random convex quads, uniform
    points in the quad plus Gaussian noise of σ = 1 % of the quad's size
    (longest side or diagonal): 96.5 % INSIDE, 3.2 % CLAMPED, 0.32 % OUTSIDE,
    0.001 % NO_PREIMAGE; at σ = 5 %: 83.0 / 6.9 / 9.9 / 0.30 %.  (NO_PREIMAGE
    needs a reading beyond the fold, which lies well outside a well-shaped quad;
    an earlier check saw 0.25 % at 1 % noise on a random set with strongly
    distorted quads.)

Contact point and force (eqs. 5–9)
    The contact point is bilinear in the link-frame corners ``s_i`` directly
    (eq. 8 in ``docs/errata.md``: bilinear interpolation commutes with the
    affine map ``M``),
    ``n̂ = normalize(bilinear(n_i))`` with outward unit corner normals, and the
    physical force of the touch on the link is ``F = −p·n̂`` (p ≥ 0).

Curved patches (``bulge``)
    ``bulge[..., 0] = h_λ`` and ``bulge[..., 1] = h_α`` are the heights of the
    surface above the bilinear chord surface at mid-span along λ and along α
    (0 = flat; negative = concave).  For a cylinder sector of angle θ and radius
    r curved along α, ``h_α = r(1 − cos(θ/2))`` and ``h_λ = 0`` (the inside of
    such a sector, with normals towards the axis: ``h_α = −r(1 − cos(θ/2))``).
    The surface is
    ``S(λ,α) = P(λ,α) + (δ(h_λ, w_λ, 2λ−1) + δ(h_α, w_α, 2α−1))·n̂(λ,α)``
    with ``P = bilinear(s; λ,α)`` the chord surface, ``w_λ = |∂P/∂λ|/2`` and
    ``w_α = |∂P/∂α|/2`` the half chords, and
    ``δ(h, w, t) = 2hw²(1−t²) / (w² + h² + √((w²−h²)² + 4h²t²w²))`` is the
    sagitta profile of the circular arc of height h over the chord 2w (δ = h at
    mid-span, 0 at the edges).  With radial corner normals this is *exact* for
    a cylinder sector (the interpolated n̂ is radial through the chord point),
    and for ``h ≪ w`` it is the parabola ``4hα(1−α)`` to first order.  (The
    plain parabola ``S = P + (4h_λλ(1−λ) + 4h_αα(1−α))·n̂`` misses a 90° sector
    of r = 6 cm by 0.75 mm; this profile by < 1e-16 m.)  With bulge 0 it is
    exactly the flat form of ``docs/errata.md``.  It needs ``|h| ≤ w`` (sector angle ≤ 180°).

Compiled forms
    :func:`locate_rows` / :meth:`QuadInverse.locate_compiled` and
    :func:`contact_rows` / :meth:`ContactGeometry.compiled` (numba kernels over
    the packed tables :attr:`QuadInverse.table`, :attr:`ContactGeometry.table`)
    do the same operations point by point: the same numbers (tested against the
    numpy forms, which stay the reference), without numpy's per-call overhead on a
    tick's 45 readings.  :func:`locate_point` and :func:`contact_point` are the
    per-point helpers for other kernels (the segment mapper's tick).

The 3-D inverse (a point near the patch -> λ, α) runs compiled in the
simulated skin (``drake_skin/station/sim_skin.py``); its numpy form and the
paper's closed form are test oracles (``tests/oracles/segments_reference.py``).
Bad *data* never raises here (see
``drake_skin.errors``); :func:`check_quads` raises :class:`CalibrationError`
for an unusable calibration at load time.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from drake_skin.errors import CalibrationError
from drake_skin.jit import kernel
from drake_skin.signals import DEFAULT_OUTSIDE_TOL

__all__ = [
    "QUAD_RTOL",
    "ContactGeometry",
    "QuadInverse",
    "ReadingStatus",
    "bilinear",
    "bilinear_weights",
    "check_quads",
    "contact_forces",
    "contact_point",
    "contact_points",
    "contact_rows",
    "corner_jacobians",
    "inverse_bilinear",
    "locate",
    "locate_point",
    "locate_rows",
    "quad_is_valid",
]

#: Default relative tolerance of :func:`quad_is_valid`: a corner Jacobian with
#: ``|J_i| <= QUAD_RTOL * L**2`` (L the quad's longest side or diagonal) counts as 0.
QUAD_RTOL = 1e-6

#: Excess [parameter units] below which a reading counts as INSIDE (round-off).
INSIDE_EPS = 1e-10

#: Relative round-off allowance on the discriminant before NO_PREIMAGE.
DELTA_RTOL = 1e-12


class ReadingStatus(IntEnum):
    """How a voltage reading relates to its segment's quad (see module docstring)."""

    INSIDE = 0  # (λ, α) in [0, 1]² up to round-off
    CLAMPED = 1  # outside by at most tol; (λ, α) clamped to [0, 1]²; usable
    OUTSIDE = 2  # outside by more than tol; (λ, α) clamped; reject the reading
    NO_PREIMAGE = 3  # beyond the fold (Δ < 0) or non-finite; reject the reading


# --------------------------------------------------------------------------- helpers


def _cross2(px, py, qx, qy):
    return px * qy - py * qx


def _dot(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", p, q)


def _normalize(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(m/|m|, |m|)`` over the last axis; a zero vector stays zero."""
    norm = np.sqrt(_dot(m, m))
    safe = np.where(norm > 0.0, norm, 1.0)
    return m / safe[..., None], norm


# --------------------------------------------------------------------------- eq. (1)


def bilinear_weights(lam, alpha) -> np.ndarray:
    """The weights ``(1−λ)(1−α), (1−λ)α, λα, λ(1−α)`` of corners 1..4, shape ``(..., 4)``."""
    lam = np.asarray(lam, dtype=float)
    alpha = np.asarray(alpha, dtype=float)
    lam1 = 1.0 - lam
    alpha1 = 1.0 - alpha
    if lam.shape != alpha.shape:
        return np.stack(np.broadcast_arrays(lam1 * alpha1, lam1 * alpha, lam * alpha,
                                            lam * alpha1), axis=-1)
    w = np.empty(lam.shape + (4,))  # the same products, written in place (no stack)
    np.multiply(lam1, alpha1, out=w[..., 0])
    np.multiply(lam1, alpha, out=w[..., 1])
    np.multiply(lam, alpha, out=w[..., 2])
    np.multiply(lam, alpha1, out=w[..., 3])
    return w


def _apply_weights(w: np.ndarray, corners: np.ndarray) -> np.ndarray:
    return np.einsum("...k,...kd->...d", w, corners)


def bilinear(corners: np.ndarray, lam, alpha) -> np.ndarray:
    """Eq. (1): bilinear interpolation of ``corners (..., 4, D)`` at (λ, α).

    ``lam`` and ``alpha`` broadcast against the leading shape ``(...)``;
    returns ``(..., D)``.  Corner i is reproduced exactly at its parameters.
    """
    return _apply_weights(bilinear_weights(lam, alpha), np.asarray(corners, dtype=float))


# --------------------------------------------------------------------------- validation


def corner_jacobians(v: np.ndarray) -> np.ndarray:
    """The Jacobian ``J = a×b − Fλ + Aα`` of eq. (1) at the four corners.

    ``v`` has shape ``(..., 4, 2)``; returns ``(..., 4)`` in corner order 1..4,
    i.e. at (λ,α) = (0,0), (0,1), (1,1), (1,0).  J is affine in (λ, α), so it
    keeps one sign over the whole quad iff these four share it.
    """
    v = np.asarray(v, dtype=float)
    a = v[..., 3, :] - v[..., 0, :]
    b = v[..., 1, :] - v[..., 0, :]
    e = v[..., 2, :] - v[..., 1, :] - a
    ab = _cross2(a[..., 0], a[..., 1], b[..., 0], b[..., 1])
    A = _cross2(e[..., 0], e[..., 1], b[..., 0], b[..., 1])
    F = _cross2(e[..., 0], e[..., 1], a[..., 0], a[..., 1])
    return np.stack([ab, ab + A, ab - F + A, ab - F], axis=-1)


def _quad_scale2(v: np.ndarray) -> np.ndarray:
    """Squared longest side or diagonal of each quad, shape ``(...)``."""
    diff = v[..., :, None, :] - v[..., None, :, :]
    return np.max(np.sum(diff * diff, axis=-1), axis=(-2, -1))


def quad_is_valid(v: np.ndarray, *, rtol: float = QUAD_RTOL) -> np.ndarray:
    """Whether each quad ``v (..., 4, 2)`` is finite and strictly convex.

    A quad is valid when its four corner Jacobians (:func:`corner_jacobians`)
    have one strict sign and each exceeds ``rtol * L**2`` in magnitude, ``L``
    being the quad's longest side or diagonal.  This rejects non-convex (dart),
    self-intersecting (bow-tie), degenerate (zero area, repeated or collinear
    corners) and non-finite quads.  Either orientation (clockwise or
    counter-clockwise) is valid.  Returns a bool array of the leading shape.
    """
    v = np.asarray(v, dtype=float)
    if v.shape[-2:] != (4, 2):
        raise ValueError(f"quads must have shape (..., 4, 2), got {v.shape}")
    finite = np.all(np.isfinite(v), axis=(-2, -1))
    with np.errstate(invalid="ignore", over="ignore"):
        jac = corner_jacobians(v)
        lim = rtol * _quad_scale2(v)[..., None]
        pos = np.all(jac > lim, axis=-1)
        neg = np.all(jac < -lim, axis=-1)
    return finite & (pos | neg)


def _quad_problem(v: np.ndarray, rtol: float) -> str:
    """Human-readable reason why one quad ``v (4, 2)`` is invalid."""
    if not np.all(np.isfinite(v)):
        return f"quad has non-finite corner values {v.tolist()}"
    J = corner_jacobians(v)
    floor = rtol * _quad_scale2(v)
    js = ", ".join(f"{x:.3g}" for x in J)
    if np.any(np.abs(J) <= floor):
        kind = "degenerate (zero area or collinear corners)"
    else:
        n_neg = int(np.sum(J < 0))
        kind = "self-intersecting (bow-tie)" if n_neg == 2 else "non-convex (reflex corner)"
    return (f"quad is {kind}: corner Jacobians J1..J4 = [{js}] must share one sign "
            f"with |J| > {floor:.3g}")


def check_quads(v: np.ndarray, *, where: str | None = None, ids=None,
                field: str = "voltages", rtol: float = QUAD_RTOL) -> None:
    """Raise :class:`CalibrationError` if any quad in ``v (N, 4, 2)`` is invalid.

    ``where`` names the file, ``ids`` the segment ids in order (default: the
    index); the message names the first bad segment and the reason, and counts
    any others, e.g. ``layout.yaml: segment 12: voltages: quad is non-convex
    (reflex corner): corner Jacobians ...``.  See :func:`quad_is_valid`.
    """
    v = np.asarray(v, dtype=float)
    if v.ndim == 2:
        v = v[None]
    if v.ndim != 3:
        raise ValueError(f"quads must have shape (N, 4, 2), got {v.shape}")
    ok = quad_is_valid(v, rtol=rtol)
    if np.all(ok):
        return
    bad = np.flatnonzero(~ok)
    ids = np.arange(len(v)) if ids is None else np.asarray(ids)
    first = int(bad[0])
    message = _quad_problem(v[first], rtol)
    if len(bad) > 1:
        others = ", ".join(str(ids[i]) for i in bad[1:])
        message += f" (also invalid: segments {others})"
    raise CalibrationError(message, where=where, item=f"segment {ids[first]}", field=field)


# --------------------------------------------------------------------------- inverse of eq. (1)

# Row blocks of QuadInverse's packed constants.
_V1, _CROSS_Y, _CROSS_X, _AB = slice(0, 2), slice(2, 5), slice(5, 8), slice(8, 10)
_F4, _NEG_DEN, _S = 10, slice(11, 13), 13
_A, _B, _E = slice(14, 16), slice(16, 18), slice(18, 20)
_PLUS_MINUS = np.array([[1.0], [-1.0]])


class QuadInverse:
    """The robust inverse of eq. (1) for fixed quads, precomputed once.

    ``QuadInverse(v)`` with ``v (..., 4, 2)`` stores per quad ``v1, a, b, e,
    a×b, A, F`` and the orientation sign ``s``, so a call costs only the
    per-point part (about 60 elementwise numpy operations)::

        inv = QuadInverse(layout.voltages)          # at load time, (N, 4, 2)
        lam, alpha = inv(u)                         # u (N, 2): one reading each
        lam, alpha, status = inv.locate(u_k, index=k)   # only segments k

    The quads should have passed :func:`check_quads`; an invalid quad gives
    meaningless (but never raising) results.  See the module docstring for the
    method and for the policy on readings outside the quad.
    """

    def __init__(self, v: np.ndarray):
        v = np.asarray(v, dtype=float)
        if v.shape[-2:] != (4, 2):
            raise ValueError(f"quads must have shape (..., 4, 2), got {v.shape}")
        v1 = v[..., 0, :]
        a = v[..., 3, :] - v1
        b = v[..., 1, :] - v1
        e = v[..., 2, :] - v[..., 1, :] - a
        ab = _cross2(a[..., 0], a[..., 1], b[..., 0], b[..., 1])
        A = _cross2(e[..., 0], e[..., 1], b[..., 0], b[..., 1])
        F = _cross2(e[..., 0], e[..., 1], a[..., 0], a[..., 1])
        s = np.where(ab + 0.5 * (A - F) >= 0.0, 1.0, -1.0)
        # Packed as rows (leading axis first) so that one fancy index selects segments;
        # grouped so that the per-point code works on 2- and 3-row blocks at once.
        self._p = np.stack([
            v1[..., 0], v1[..., 1],  # _V1
            b[..., 1], a[..., 1], e[..., 1], b[..., 0], a[..., 0], e[..., 0],  # _CROSS_Y, _X
            -ab, ab,  # _AB: [D, C] = d×e + [−a×b, a×b]
            4.0 * F,  # _F4
            -2.0 * F, -2.0 * A,  # _NEG_DEN: minus the denominators of λ and α
            s,  # _S
            a[..., 0], a[..., 1], b[..., 0], b[..., 1], e[..., 0], e[..., 1]])  # _A, _B, _E

    @property
    def shape(self) -> tuple[int, ...]:
        """Leading shape of the quads (``(N,)`` for a layout)."""
        return self._p.shape[1:]

    @property
    def table(self) -> np.ndarray:
        """The packed constants as rows, ``(M, 20)`` float64 (M quads, the leading shape
        flattened): the quad table of the compiled :func:`locate_rows`."""
        table = self.__dict__.get("_table")
        if table is None:
            table = self._table = np.ascontiguousarray(self._p.reshape(len(self._p), -1).T)
            table.setflags(write=False)
        return table

    def locate_compiled(self, u, *, index=None, tol: float = DEFAULT_OUTSIDE_TOL
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`locate` (with the Newton step) by the compiled :func:`locate_rows`.

        The same numbers as :meth:`locate` (the same operations per point); for
        readings ``u (n, 2)``, one per quad of the flattened leading shape, or one
        per selected quad ``index (n,)``.  Status is int8 as from :meth:`locate`.
        """
        u = np.asarray(u, dtype=float)
        table = self.table
        index = (np.arange(len(table)) if index is None
                 else np.asarray(index, dtype=np.int64).reshape(-1))
        n = len(index)
        if u.shape != (n, 2):
            raise ValueError(f"locate_compiled takes readings of shape ({n}, 2), got {u.shape}")
        lam, alpha, status = np.empty(n), np.empty(n), np.empty(n, np.int64)
        locate_rows(table, index, np.ascontiguousarray(u[:, 0]), np.ascontiguousarray(u[:, 1]),
                    float(tol), True, lam, alpha, status)
        return lam, alpha, status.astype(np.int8)

    def _solve(self, u, index, polish: bool):
        """``(λα, no_preimage)``: λ and α stacked as ``(2, ...)``.  Call inside
        ``np.errstate(divide="ignore", invalid="ignore")``.

        The arithmetic is the module docstring's, operation for operation; the λ
        and α halves (and the three cross products) run as 2- and 3-row blocks
        to halve the number of numpy calls (this runs every control tick).
        """
        p = self._p if index is None else self._p[:, index]
        u = np.asarray(u, dtype=float)
        u = u.T if u.ndim == 2 else np.moveaxis(u, -1, 0)  # (2, ...): u_x, u_y
        if u.ndim != p.ndim:  # align the leading shapes for broadcasting
            nd = max(u.ndim, p.ndim)
            u = u.reshape(u.shape[:1] + (1,) * (nd - u.ndim) + u.shape[1:])
            p = p.reshape(p.shape[:1] + (1,) * (nd - p.ndim) + p.shape[1:])
        d = u - p[_V1]  # dx, dy
        dx, dy = d[0], d[1]
        cross = dx * p[_CROSS_Y] - dy * p[_CROSS_X]  # d×b = G, d×a = B, d×e
        DC = cross[2] + p[_AB]  # [D, C]
        D = DC[0]
        FG4 = p[_F4] * cross[0]
        DD = D * D
        delta = DD - FG4
        no_preimage = delta < -DELTA_RTOL * (DD + np.abs(FG4))
        r = p[_S] * np.sqrt(np.maximum(delta, 0.0))
        # λ: t = −D − r, t' = r − D;  α: t = r − C, t' = −C − r: the exact negations
        # of DC ± [r, −r].  The cancellation-free root t/den or 2G/t' (2B/t') is
        # computed as (−t)/(−den) or (−2G)/(−t'): the same numbers.
        R = r * (_PLUS_MINUS if r.ndim == 1 else _PLUS_MINUS.reshape((2,) + (1,) * r.ndim))
        t, t2 = DC + R, DC - R
        first = np.abs(t) >= np.abs(t2)
        la = np.where(first, t, -2.0 * cross[:2]) / np.where(first, p[_NEG_DEN], t2)
        if polish:
            # One Newton step on d = λa + αb + λαe (2×2, Cramer's rule); none at
            # the fold (no preimage, J = 0), where it would diverge.
            lam, alpha = la[0], la[1]
            j1 = p[_A] + alpha * p[_E]
            j2 = p[_B] + lam * p[_E]
            res = lam * p[_A] + alpha * j2 - d
            rx, ry = res[0], res[1]
            det = j1[0] * j2[1] - j1[1] * j2[0]
            det = np.where(no_preimage | (det == 0.0), np.inf, det)
            step = np.multiply(rx, j2[1], out=np.empty_like(la))
            step[0] -= ry * j2[0]  # r × j2
            np.multiply(j1[0], ry, out=step[1, ...])
            step[1] -= j1[1] * rx  # j1 × r
            step /= det
            la -= step
        return la, no_preimage

    def __call__(self, u, *, index=None, polish: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(λ, α) of readings ``u (..., 2)`` (broadcast against the quads).

        Extrapolates for readings outside the quad; where Δ < 0 (no preimage)
        it returns the fold point's parameters (√Δ := 0).  ``index`` (an index
        into the first leading axis) selects quads first, e.g. the segments
        that reported, and ``u`` then broadcasts against the selection.
        """
        with np.errstate(divide="ignore", invalid="ignore"):
            la, _ = self._solve(u, index, polish)
        return la[0], la[1]

    def locate(self, u, *, index=None, tol: float = DEFAULT_OUTSIDE_TOL,
               polish: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(λ, α, status)`` of readings ``u``: the documented outside policy.

        λ and α are clamped to [0, 1]² (the patch centre for a non-finite
        reading); ``status`` is an int8 array of :class:`ReadingStatus`.
        """
        with np.errstate(divide="ignore", invalid="ignore"):
            la, no_preimage = self._solve(u, index, polish)
            la_c = np.minimum(np.maximum(la, 0.0), 1.0)  # np.clip, without its overhead
            dev = np.abs(la - la_c)
            excess = np.maximum(dev[0], dev[1])
            status = np.array(excess > INSIDE_EPS, dtype=np.int8)  # INSIDE 0 or CLAMPED 1
            status += excess > tol  # OUTSIDE 2
        nan = np.isnan(excess)  # a non-finite reading: the patch centre
        rejected = no_preimage | nan
        if np.count_nonzero(rejected):
            status[rejected] = ReadingStatus.NO_PREIMAGE
            if np.count_nonzero(nan):
                la_c = np.where(nan, 0.5, la_c)
        return la_c[0], la_c[1], status


def inverse_bilinear(v: np.ndarray, u, *, polish: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Robust inverse of eq. (1): (λ, α) with ``bilinear(v, λ, α) == u``.

    ``v (..., 4, 2)``, ``u (..., 2)``; returns two arrays of the broadcast
    leading shape.  Extrapolates outside the quad (λ, α outside [0, 1]).  For
    repeated calls on the same quads build a :class:`QuadInverse` once.
    """
    return QuadInverse(v)(u, polish=polish)


def locate(quads, u, *, index=None, tol: float = DEFAULT_OUTSIDE_TOL,
           polish: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(λ, α, status)`` of readings ``u``: the policy of the module docstring.

    ``quads`` is a voltage-quad array ``(..., 4, 2)`` or a :class:`QuadInverse`.
    ``tol`` [parameter units, default 0.05] separates CLAMPED from OUTSIDE.
    """
    inv = quads if isinstance(quads, QuadInverse) else QuadInverse(quads)
    return inv.locate(u, index=index, tol=tol, polish=polish)


# --------------------------------------------------------------------------- eqs. (5)–(9)


def _arc_profile(h: np.ndarray, W: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Circular-arc sagitta ``δ(h, w, t)`` of the module docstring, with ``W = w²``."""
    h2 = h * h
    Q = np.sqrt((W - h2) ** 2 + 4.0 * h2 * t * t * W)
    den = W + h2 + Q
    den = np.where(den > 0.0, den, 1.0)  # only for h = w = 0, where δ = 0
    return 2.0 * h * W * (1.0 - t * t) / den


def contact_points(corners: np.ndarray, normals: np.ndarray, lam, alpha,
                   bulge: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. (5)–(8): contact point ``c`` and outward unit normal ``n̂``, link frame.

    ``corners``/``normals`` ``(..., 4, 3)`` (link-frame s_i and outward n_i),
    ``lam``/``alpha`` ``(...)``, ``bulge`` ``(..., 2)`` or None (flat).  All
    segments at once, or one with leading shape ().  Flat: ``c =
    bilinear(s; λ, α)``; curved: the surface S of the module docstring.
    """
    s = np.asarray(corners, dtype=float)
    lam = np.asarray(lam, dtype=float)
    alpha = np.asarray(alpha, dtype=float)
    w = bilinear_weights(lam, alpha)
    n_hat, _ = _normalize(_apply_weights(w, np.asarray(normals, dtype=float)))
    c = _apply_weights(w, s)
    if bulge is None or not np.any(bulge):
        return c, n_hat
    edges = np.stack([s[..., 3, :], s[..., 1, :]], axis=-2) - s[..., 0:1, :]  # (..., 2, 3)
    e3 = s[..., 2, :] - s[..., 3, :] - s[..., 1, :] + s[..., 0, :]
    return c + _sagitta(edges, e3, bulge, lam, alpha)[..., None] * n_hat, n_hat


def _sagitta(edges: np.ndarray, e3: np.ndarray, bulge, lam, alpha) -> np.ndarray:
    """Displacement ``δ_λ + δ_α`` of the curved surface along n̂ at (λ, α).

    ``edges = [s4 − s1, s2 − s1]`` ``(..., 2, 3)``, ``e3 = s3 − s4 − s2 + s1``;
    the half chords are ``|∂P/∂λ|/2 = |s4 − s1 + α e3|/2`` and
    ``|∂P/∂α|/2 = |s2 − s1 + λ e3|/2``.
    """
    la = np.stack(np.broadcast_arrays(lam, alpha), axis=-1)  # (..., 2)
    P_d = edges + la[..., ::-1, None] * e3[..., None, :]
    delta = _arc_profile(np.asarray(bulge, dtype=float), 0.25 * _dot(P_d, P_d), 2.0 * la - 1.0)
    return delta[..., 0] + delta[..., 1]


def contact_forces(n_hat: np.ndarray, pressure) -> np.ndarray:
    """Eq. (9): the force of the touch on the link, ``−p·n̂`` (p ≥ 0, n̂ outward)."""
    return -np.asarray(pressure, dtype=float)[..., None] * np.asarray(n_hat, dtype=float)


class ContactGeometry:
    """:func:`contact_points` for fixed patches, precomputed once (like :class:`QuadInverse`).

    ``ContactGeometry(corners, normals, bulge)`` with ``(N, 4, 3)``, ``(N, 4, 3)``
    and ``(N, 2)`` (or None) stores the corners and normals packed side by side
    and the edge vectors of the sagitta, so a call costs only the per-point
    part::

        geometry = ContactGeometry(layout.corners, layout.normals, layout.bulge)
        c, n_hat = geometry(lam, alpha, index=k)   # the segments k, lam/alpha (len(k),)

    gives the same numbers as ``contact_points(corners[k], normals[k], lam,
    alpha, bulge[k])``, operation for operation (a flat patch of a partly curved
    layout adds its sagitta 0, which can only turn a -0.0 into 0.0).
    """

    def __init__(self, corners: np.ndarray, normals: np.ndarray, bulge: np.ndarray | None):
        s = np.asarray(corners, dtype=float)
        if s.ndim != 3 or s.shape[1:] != (4, 3):
            raise ValueError(f"corners must have shape (N, 4, 3), got {s.shape}")
        packed = np.concatenate([s, np.broadcast_to(np.asarray(normals, float), s.shape)],
                                axis=-1).reshape(len(s), 24)  # [corners | normals] per corner
        self._curved = bulge is not None and bool(np.count_nonzero(bulge))
        if self._curved:
            h = np.broadcast_to(np.asarray(bulge, dtype=float), (len(s), 2))
            edges = np.stack([s[:, 3, :], s[:, 1, :]], axis=-2) - s[:, 0:1, :]  # (N, 2, 3)
            e3 = s[:, 2, :] - s[:, 3, :] - s[:, 1, :] + s[:, 0, :]
            h2 = h * h
            # The sagitta's constants: edges, e3, and h², 4h², 2h of the arc profile.
            packed = np.concatenate([packed, edges.reshape(-1, 6), e3, h2, 4.0 * h2, 2.0 * h],
                                    axis=1)
        self._table = packed  # one row per segment: one fancy index selects everything
        packed.setflags(write=False)

    @property
    def table(self) -> np.ndarray:
        """The packed constants, one row per patch, ``(N, 24)`` flat or ``(N, 39)``
        curved (float64): the patch table of the compiled :func:`contact_rows`."""
        return self._table

    @property
    def curved(self) -> bool:
        """Whether any patch has a bulge (then every row carries the sagitta's constants)."""
        return self._curved

    def compiled(self, lam: np.ndarray, alpha: np.ndarray, *, index=None
                 ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`__call__` by the compiled :func:`contact_rows` (the same operations)."""
        lam = np.ascontiguousarray(lam, dtype=float)
        alpha = np.ascontiguousarray(alpha, dtype=float)
        index = (np.arange(len(self._table)) if index is None
                 else np.asarray(index, dtype=np.int64).reshape(-1))
        if lam.shape != index.shape or alpha.shape != index.shape:
            raise ValueError(f"compiled takes lam and alpha of shape {index.shape}, got "
                             f"{lam.shape} and {alpha.shape}")
        c, n_hat = np.empty((len(index), 3)), np.empty((len(index), 3))
        contact_rows(self._table, index, lam, alpha, self._curved, c, n_hat)
        return c, n_hat

    def __call__(self, lam: np.ndarray, alpha: np.ndarray, *, index=None
                 ) -> tuple[np.ndarray, np.ndarray]:
        """``(c, n_hat)`` ``(n, 3)`` of the segments ``index`` (all if None) at
        ``lam``, ``alpha`` ``(n,)``."""
        lam = np.asarray(lam, dtype=float)
        alpha = np.asarray(alpha, dtype=float)
        table = self._table if index is None else self._table[index]
        n = len(table)
        cm = np.einsum("nk,nkd->nd", bilinear_weights(lam, alpha), table[:, :24].reshape(n, 4, 6))
        c, m = cm[:, :3], cm[:, 3:]
        norm = np.sqrt(_dot(m, m))
        n_hat = m / np.where(norm > 0.0, norm, 1.0)[:, None]
        if not self._curved:
            return c, n_hat
        delta = self._sagitta(table[:, 24:30].reshape(n, 2, 3), table[:, 30:33],
                              (table[:, 33:35], table[:, 35:37], table[:, 37:39]), lam, alpha)
        return c + delta[:, None] * n_hat, n_hat

    @staticmethod
    def _sagitta(edges, e3, profile, lam, alpha) -> np.ndarray:
        """:func:`_sagitta` with the profile's constants precomputed (same arithmetic)."""
        la = np.empty(lam.shape + (2,))
        la[..., 0] = lam
        la[..., 1] = alpha
        P_d = edges + la[..., ::-1, None] * e3[..., None, :]
        W = 0.25 * _dot(P_d, P_d)
        t = 2.0 * la - 1.0
        h2, four_h2, two_h = profile
        Q = np.sqrt((W - h2) ** 2 + four_h2 * t * t * W)
        den = W + h2 + Q
        den = np.where(den > 0.0, den, 1.0)  # only for h = w = 0, where δ = 0
        delta = two_h * W * (1.0 - t * t) / den
        return delta[..., 0] + delta[..., 1]


# ----------------------------------------------------------------------- compiled per-tick forms
#
# The same arithmetic as QuadInverse.locate and ContactGeometry.__call__, one point at a
# time (numba; no numpy call overhead on a tick's 45 readings).  The scalar helpers are
# inlined into any kernel that calls them (the segment mapper's tick kernel does).


@kernel(_nrt=False)  # no refcounting: a scalar helper, inlined
def _clamp01(x):
    """``np.minimum(np.maximum(x, 0.0), 1.0)``: NaN stays NaN, −0.0 becomes 0.0."""
    x = x if (x > 0.0 or x != x) else 0.0
    return x if (x < 1.0 or x != x) else 1.0


@kernel(_nrt=False)  # no refcounting: a scalar helper, inlined
def _arc_term(g, d, a, b, c, s, t_of):
    """One direction's arc bulge of :func:`contact_point`: side ``g[d:d+3] + s e3``
    (e3 = ``g[30:33]``), constants ``g[a]``, ``g[b]``, ``g[c]``, t = 2 t_of − 1."""
    px = g[d] + s * g[30]
    py = g[d + 1] + s * g[31]
    pz = g[d + 2] + s * g[32]
    W = 0.25 * _dot3(px, py, pz, px, py, pz)
    t = 2.0 * t_of - 1.0
    Wh = W - g[a]
    Q = np.sqrt(Wh * Wh + g[b] * t * t * W)
    den = W + g[a] + Q
    if not den > 0.0:
        den = 1.0
    return g[c] * W * (1.0 - t * t) / den


@kernel(_nrt=False)  # no refcounting: a scalar helper, inlined
def _dot3(px, py, pz, qx, qy, qz):
    """``p·q`` summed as numpy's ``einsum("...i,...i")`` sums three terms (x, z, then y)."""
    return (px * qx + pz * qz) + py * qy


@kernel(_nrt=False)  # no refcounting: a scalar helper, inlined
def locate_point(q, i, ux, uy, tol, polish):
    """``(λ, α, status)`` of the reading ``(ux, uy)`` in quad row ``i`` of ``q``
    (:attr:`QuadInverse.table`): :meth:`QuadInverse.locate` for one point, the
    same operations in the same order (see ``QuadInverse._solve``)."""
    dx = ux - q[i, 0]
    dy = uy - q[i, 1]
    G = dx * q[i, 2] - dy * q[i, 5]  # d×b
    B = dx * q[i, 3] - dy * q[i, 6]  # d×a
    de = dx * q[i, 4] - dy * q[i, 7]  # d×e
    D = de + q[i, 8]
    C = de + q[i, 9]
    FG4 = q[i, 10] * G
    DD = D * D
    delta = DD - FG4
    no_preimage = delta < -DELTA_RTOL * (DD + abs(FG4))
    r = q[i, 13] * np.sqrt(delta if (delta > 0.0 or delta != delta) else 0.0)
    minus_r = r * -1.0
    t, t2 = D + r, D - r  # λ (negated, as in _solve)
    lam = t / q[i, 11] if abs(t) >= abs(t2) else (-2.0 * G) / t2
    t, t2 = C + minus_r, C - minus_r  # α
    alpha = t / q[i, 12] if abs(t) >= abs(t2) else (-2.0 * B) / t2
    if polish:
        ax, ay, bx, by, ex, ey = q[i, 14], q[i, 15], q[i, 16], q[i, 17], q[i, 18], q[i, 19]
        j1x = ax + alpha * ex
        j1y = ay + alpha * ey
        j2x = bx + lam * ex
        j2y = by + lam * ey
        rx = lam * ax + alpha * j2x - dx
        ry = lam * ay + alpha * j2y - dy
        det = j1x * j2y - j1y * j2x
        if no_preimage or det == 0.0:
            det = np.inf
        step_lam = (rx * j2y - ry * j2x) / det
        step_alpha = (j1x * ry - j1y * rx) / det
        lam = lam - step_lam
        alpha = alpha - step_alpha
    lam_c = _clamp01(lam)
    alpha_c = _clamp01(alpha)
    dev_lam = abs(lam - lam_c)
    dev_alpha = abs(alpha - alpha_c)
    if dev_lam != dev_lam or dev_alpha != dev_alpha:  # a non-finite reading: the centre
        return 0.5, 0.5, 3
    excess = dev_lam if dev_lam > dev_alpha else dev_alpha
    if no_preimage:
        return lam_c, alpha_c, 3
    return lam_c, alpha_c, (1 if excess > INSIDE_EPS else 0) + (1 if excess > tol else 0)


@kernel
def locate_rows(q, index, ux, uy, tol, polish, lam, alpha, status):
    """:func:`locate_point` for readings ``k``: quad row ``index[k]``, written to
    ``lam[k]``, ``alpha[k]``, ``status[k]`` (float64, float64, int64)."""
    for k in range(len(index)):
        lam[k], alpha[k], status[k] = locate_point(q, index[k], ux[k], uy[k], tol, polish)


@kernel(_nrt=False)  # no refcounting: a scalar helper, inlined
def contact_point(g, i, lam, alpha, curved):
    """``(c_x, c_y, c_z, n_x, n_y, n_z)`` at ``(λ, α)`` on patch row ``i`` of ``g``
    (:attr:`ContactGeometry.table`): :class:`ContactGeometry` for one point, the
    same operations (the weighted sums in corner order)."""
    lam1 = 1.0 - lam
    alpha1 = 1.0 - alpha
    w0 = lam1 * alpha1
    w1 = lam1 * alpha
    w2 = lam * alpha
    w3 = lam * alpha1
    cx = w0 * g[i, 0] + w1 * g[i, 6] + w2 * g[i, 12] + w3 * g[i, 18]
    cy = w0 * g[i, 1] + w1 * g[i, 7] + w2 * g[i, 13] + w3 * g[i, 19]
    cz = w0 * g[i, 2] + w1 * g[i, 8] + w2 * g[i, 14] + w3 * g[i, 20]
    mx = w0 * g[i, 3] + w1 * g[i, 9] + w2 * g[i, 15] + w3 * g[i, 21]
    my = w0 * g[i, 4] + w1 * g[i, 10] + w2 * g[i, 16] + w3 * g[i, 22]
    mz = w0 * g[i, 5] + w1 * g[i, 11] + w2 * g[i, 17] + w3 * g[i, 23]
    norm = np.sqrt(_dot3(mx, my, mz, mx, my, mz))
    if not norm > 0.0:
        norm = 1.0
    nx = mx / norm
    ny = my / norm
    nz = mz / norm
    if curved:
        # P_d = [s4 − s1 + α e3, s2 − s1 + λ e3]; W = |P_d|²/4; t = 2[λ, α] − 1.
        delta = _arc_term(g[i], 24, 33, 35, 37, alpha, lam)
        delta = delta + _arc_term(g[i], 27, 34, 36, 38, lam, alpha)
        cx = cx + delta * nx
        cy = cy + delta * ny
        cz = cz + delta * nz
    return cx, cy, cz, nx, ny, nz


@kernel
def contact_rows(g, index, lam, alpha, curved, c, n_hat):
    """:func:`contact_point` for points ``k`` on patch row ``index[k]``, written to
    ``c[k]`` and ``n_hat[k]`` ``(n, 3)``."""
    for k in range(len(index)):
        c[k, 0], c[k, 1], c[k, 2], n_hat[k, 0], n_hat[k, 1], n_hat[k, 2] = contact_point(
            g, index[k], lam[k], alpha[k], curved)


# --------------------------------------------------------------------------- 3-D inverse
