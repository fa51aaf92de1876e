"""The self-collision repulsion in numpy: the oracle of its compiled wrench kernel.

The force law, the two forces of a link pair and their per-link wrenches, as
plain numpy formulas of :mod:`drake_skin.controller.self_collision.repulsion`'s
docstring; the tests check their properties and that the package's kernel
(:func:`~drake_skin.controller.self_collision.repulsion.self_collision_wrench_numbers`)
gives the same numbers.
"""

from __future__ import annotations

import numpy as np

from drake_skin.controller.self_collision.config import SelfCollisionConfig
from drake_skin.controller.self_collision.model import LinkPairDistances
from drake_skin.signals import LinkWrenches


def repulsion_magnitude(distance, d_influence: float, gain: float,
                        force_max: float) -> np.ndarray:
    """The repulsive force [N] of a link pair at signed distance ``distance`` [m].

    ``min(gain (1/d - 1/d_influence), force_max)`` inside the influence zone,
    0 at and beyond ``d_influence``, ``force_max`` at contact or penetration
    (d <= 0; 0 if ``gain`` is 0); NaN distances give 0.  Vectorised over ``distance``.
    """
    d = np.asarray(distance, dtype=float)
    ramp = gain * (1.0 / np.maximum(d, 1e-12) - 1.0 / d_influence)
    contact = force_max if gain > 0.0 else 0.0  # the limit d -> 0+
    f = np.where(d <= 0.0, contact, np.minimum(ramp, force_max))
    return np.where((d < d_influence) & ~np.isnan(d), f, 0.0)


def pair_point_forces(magnitude: np.ndarray, nhat_BA_W: np.ndarray, R_WA: np.ndarray,
                      R_WB: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two forces of each pair, in their links' frames: ``(F_A (P, 3), F_B (P, 3))``.

    ``nhat_BA_W`` is the unit separating direction (from B toward A, world);
    A is pushed along it, B against it: ``F_A = f R_WA^T n``, ``F_B = -f R_WB^T n``.
    """
    f_W = magnitude[:, None] * nhat_BA_W
    return np.einsum("pji,pj->pi", R_WA, f_W), -np.einsum("pji,pj->pi", R_WB, f_W)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` of (..., 3) arrays, component by component."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def link_wrenches_from_point_forces(num_links: int, link: np.ndarray, point: np.ndarray,
                                    force: np.ndarray
                                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point forces on links to per-link ``(p (L, 3), [M; F] (L, 6), active (L,))``.

    ``link`` (K,) the link index of each force, ``point`` / ``force`` (K, 3) in
    that link's frame.  Control point = mean of the link's points (0 for a link
    without any), moment about it (eqs. 10-13 of the paper, as for the skin),
    by ``sum (c - p) x F = sum c x F - p x sum F``: the sums are one matrix
    product.
    """
    point = np.asarray(point, float).reshape(-1, 3)
    force = np.asarray(force, float).reshape(-1, 3)
    incidence = np.zeros((num_links, len(link)))
    incidence[link, np.arange(len(link))] = 1.0
    columns = np.zeros((len(link), 10))  # [1, c, c x F, F] of each force
    columns[:, 0] = 1.0
    columns[:, 1:4] = point
    columns[:, 7:10] = force
    columns[:, 4:7] = _cross(point, force)
    sums = incidence @ columns  # (L, 10)
    counts = sums[:, 0]
    p = sums[:, 1:4] / np.maximum(counts, 1.0)[:, None]
    wrench = sums[:, 4:]
    wrench[:, :3] -= _cross(p, wrench[:, 3:])
    return p, wrench, counts > 0.0


def self_collision_wrenches(pairs: LinkPairDistances, body_names: tuple[str, ...],
                            config: SelfCollisionConfig) -> LinkWrenches:
    """The repulsive :class:`LinkWrenches` of the link pairs (the repulsion's module
    docstring).  Pairs with an undefined separating direction contribute nothing."""
    n = len(body_names)
    ok = np.isfinite(pairs.normal).all(axis=1)
    magnitude = repulsion_magnitude(pairs.distance[ok], config.d_influence, config.gain,
                                    config.force_max)
    live = magnitude > 0.0
    if not live.any():
        return LinkWrenches.zeros(body_names)
    sel = np.flatnonzero(ok)[live]
    f_A, f_B = pair_point_forces(magnitude[live], pairs.normal[sel], pairs.rotation_a[sel],
                                 pairs.rotation_b[sel])
    link = np.concatenate([pairs.link_a[sel], pairs.link_b[sel]])
    point = np.concatenate([pairs.point_a[sel], pairs.point_b[sel]])
    force = np.concatenate([f_A, f_B])
    p, wrench, active = link_wrenches_from_point_forces(n, link, point, force)
    return LinkWrenches(tuple(body_names), p, wrench, active)


__all__ = ["link_wrenches_from_point_forces", "pair_point_forces", "repulsion_magnitude",
           "self_collision_wrenches"]
