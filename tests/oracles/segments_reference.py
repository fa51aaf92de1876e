"""The skin's segment geometry in plain numpy: oracles of the package's forms.

- :func:`closed_form_reference`: the paper's closed form of the 2-D inverse
  (eqs. 3-4, signs as corrected in ``docs/errata.md``), against which
  :class:`drake_skin.skin.segments.QuadInverse` is compared (and benchmarked).
- :func:`locate_on_patch`: the 3-D inverse (a point near a patch -> λ, α and the
  height along n̂), the oracle of the simulated skin's compiled
  ``_locate_on_patch`` (``drake_skin/station/sim_skin.py``).
"""

from __future__ import annotations

import numpy as np

from drake_skin.skin.segments import (
    QuadInverse,
    _apply_weights,
    _dot,
    _normalize,
    _sagitta,
    bilinear_weights,
)


def closed_form_reference(v: np.ndarray, u) -> tuple[np.ndarray, np.ndarray]:
    """The paper's closed form (eqs. 3–4, signs corrected as in ``docs/errata.md``).

    REFERENCE ONLY, for tests and the benchmark comparison — never use it on the
    control path: it divides by ``F`` and ``A``, which are exactly 0 for
    rectangles and parallelograms (one of them for trapezoids), giving inf/nan
    (numpy warnings suppressed), and it loses accuracy by cancellation on
    near-degenerate quads.  ``λ = (−D − s√Δ)/(2F)``, ``α = (E + s√Δ)/(2A)``
    with ``E = −C``, ``G = d×b``, ``s = sign(a×b + (A−F)/2)``.
    """
    v = np.asarray(v, dtype=float)
    u = np.asarray(u, dtype=float)
    a = v[..., 3, :] - v[..., 0, :]
    b = v[..., 1, :] - v[..., 0, :]
    c = v[..., 2, :] - v[..., 1, :]
    d = u - v[..., 0, :]
    ax, ay, bx, by, cx, cy = a[..., 0], a[..., 1], b[..., 0], b[..., 1], c[..., 0], c[..., 1]
    dx, dy = d[..., 0], d[..., 1]
    # The paper's coefficients, written with d = u − v1 (B is not needed).
    A = ay * bx - ax * by + by * cx - bx * cy
    C = cy * dx - cx * dy - ay * (bx + dx) + ax * (by + dy)
    D = cy * dx - cx * dy + ay * (bx - dx) - ax * (by - dy)
    E = -C
    F = ay * cx - ax * cy
    G = dx * by - dy * bx
    ab = ax * by - ay * bx
    s = np.where(ab + 0.5 * (A - F) >= 0.0, 1.0, -1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        root = np.sqrt(D * D - 4.0 * F * G)
        lam = (-D - s * root) / (2.0 * F)
        alpha = (E + s * root) / (2.0 * A)
    return lam, alpha


def _cross3(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (faster than np.cross on small arrays)."""
    p0, p1, p2 = p[..., 0], p[..., 1], p[..., 2]
    q0, q1, q2 = q[..., 0], q[..., 1], q[..., 2]
    return np.stack([p1 * q2 - p2 * q1, p2 * q0 - p0 * q2, p0 * q1 - p1 * q0], axis=-1)


def _initial_guess(corners: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(λ, α) of x projected onto the corners' best-fit plane (2-D inverse there)."""
    s = corners
    centre = np.mean(s, axis=-2)
    nrm, _ = _normalize(_cross3(s[..., 2, :] - s[..., 0, :], s[..., 1, :] - s[..., 3, :]))
    e1 = (s[..., 3, :] + s[..., 2, :]) - (s[..., 0, :] + s[..., 1, :])  # along λ
    e1, _ = _normalize(e1 - nrm * _dot(e1, nrm)[..., None])
    basis = np.stack([e1, _cross3(nrm, e1)], axis=-2)  # (..., 2, 3)
    q = (s - centre[..., None, :]) @ np.swapaxes(basis, -1, -2)  # (..., 4, 2)
    xq = np.einsum("...d,...jd->...j", x - centre, basis)
    lam, alpha = QuadInverse(q)(xq)
    lam = np.where(np.isfinite(lam), np.clip(lam, -0.5, 1.5), 0.5)
    alpha = np.where(np.isfinite(alpha), np.clip(alpha, -0.5, 1.5), 0.5)
    return lam, alpha


def locate_on_patch(corners: np.ndarray, normals: np.ndarray, bulge: np.ndarray | None,
                    x: np.ndarray, *, iterations: int = 10,
                    rtol: float = 1e-12) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 3-D inverse: ``(λ, α, height)`` with ``S(λ,α) + height·n̂(λ,α) = x``.

    ``corners``/``normals`` ``(..., 4, 3)``, ``bulge`` ``(..., 2)`` or None,
    ``x (..., 3)`` in the link frame (broadcast).  ``height`` is the signed
    distance along the outward n̂ (> 0 outside).  λ, α are not clamped: a point
    beside the patch extrapolates.

    Method: S is the chord surface P plus a displacement δ along n̂, so ``x = P +
    g·n̂`` with ``g = δ + height``, whatever the bulge: solve the polynomial
    system ``P(λ,α) + k·m(λ,α) = x`` (m the un-normalised bilinear normal,
    ``k = g/|m|``) by Newton steps (3×3, Cramer's rule) from the 2-D inverse in
    the corners' best-fit plane, then ``height = (x − P)·n̂ − δ``.  It stops
    once every residual is below ``rtol`` times the patch size (or after
    ``iterations`` steps); 2–3 steps within 1 cm of the patch.  Measured:
    parameter error ~1e-14 for points within 1 cm of flat and bulged patches.
    """
    corners = np.asarray(corners, dtype=float)
    normals = np.asarray(normals, dtype=float)
    x = np.asarray(x, dtype=float)
    shape = np.broadcast_shapes(corners.shape[:-2], normals.shape[:-2], x.shape[:-1])
    corners = np.broadcast_to(corners, (*shape, 4, 3))
    x = np.broadcast_to(x, (*shape, 3))
    sn = np.concatenate([corners, np.broadcast_to(normals, (*shape, 4, 3))], axis=-1)
    edges = np.stack([sn[..., 3, :], sn[..., 1, :]], axis=-2) - sn[..., 0:1, :]  # (..., 2, 6)
    e6 = sn[..., 2, :] - sn[..., 3, :] - sn[..., 1, :] + sn[..., 0, :]
    tol2 = rtol * rtol * np.sum(edges[..., :3] ** 2, axis=(-2, -1))
    lam, alpha = _initial_guess(corners, x)
    k = None
    with np.errstate(divide="ignore", invalid="ignore"):
        for i in range(iterations + 1):
            Pm = _apply_weights(bilinear_weights(lam, alpha), sn)
            P, m = Pm[..., :3], Pm[..., 3:]
            if k is None:
                k = _dot(x - P, m) / _dot(m, m)
            r = P + k[..., None] * m - x
            if i == iterations or not np.any(_dot(r, r) > tol2):
                break
            # [∂(P, m)/∂λ, ∂(P, m)/∂α] = [e(4−1) + α e6, e(2−1) + λ e6]
            d = edges + np.stack([alpha, lam], axis=-1)[..., None] * e6[..., None, :]
            c = d[..., :3] + k[..., None, None] * d[..., 3:]  # Jacobian columns 1, 2; 3 is m
            c1, c2 = c[..., 0, :], c[..., 1, :]
            adj = _cross3(np.stack([c2, m, c1], axis=-2), np.stack([m, c1, c2], axis=-2))
            step = np.einsum("...ij,...j->...i", adj, r) / _dot(c1, adj[..., 0, :])[..., None]
            step = np.where(np.isfinite(step), step, 0.0)
            lam = lam - step[..., 0]
            alpha = alpha - step[..., 1]
            k = k - step[..., 2]
    n_hat, _ = _normalize(m)
    height = _dot(x - P, n_hat)
    if bulge is not None and np.any(bulge):
        height = height - _sagitta(edges[..., :3], e6[..., :3], bulge, lam, alpha)
    return lam, alpha, height
