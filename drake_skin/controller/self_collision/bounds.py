"""Lower bounds of the link-pair distances, proved without asking Drake.

The Lipschitz bound of a pair's distance since its reference query
(:func:`pair_approach_bound`, compiled in :func:`_pairs_possibly_within`), the
bound on the distance change between two arm configurations
(:func:`distance_slack`) and the compiled separating-axis bound on the link
hulls at q (:func:`_separation_bound`, the links' poses by
:func:`~drake_skin.controller.jacobian_torque.forward_kinematics`), with the
tolerances that keep them lower bounds of Drake's answers.
"""

import math

import numpy as np

from drake_skin.controller.jacobian_torque import forward_kinematics
from drake_skin.jit import kernel

#: [m] a pair whose distance bound clears a query's range by less than this is
#: queried all the same (covers the narrow phase's own tolerance, ~1e-6 m, twice).
BOUND_TOLERANCE = 1e-5
#: Drake's convex-convex distances drift with the distance itself (measured up
#: to 0.43 mm at 5-10 cm, 3 mm at 10-30 cm, none measurable below 5 cm; far
#: pairs of the straight arm several cm): a reference distance d counts as only
#: ``min(d, reference_range) - DISTANCE_RELATIVE_TOLERANCE |d|``.  Rarely one
#: comes out far too large (6.51 cm for 5.26 cm, upper arm / forearm): the
#: cache caps each reference by the exact separation bound along Drake's own
#: normal (:func:`_store_references`).
DISTANCE_RELATIVE_TOLERANCE = 0.02


def pair_approach_bound(levers: np.ndarray, q_ref: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(P,) how much each pair's distance can have shrunk since its reference query.

    ``levers`` (P, n): per position, a bound of how fast the pair's distance can
    change per unit of that position (over every configuration, see
    :meth:`RobotCollisionModel.pair_levers`); ``q_ref`` (P, n) the positions each
    pair was last queried at, ``q`` (n,) the positions now.  The distance moves
    by at most ``sum_j levers[p, j] |q_j - q_ref[p, j]|`` along the straight
    joint-space path, so ``d_now >= d_ref - bound`` (the Lipschitz bound).
    """
    return (levers * np.abs(np.asarray(q, dtype=float)[None, :] - q_ref)).sum(axis=1)


def distance_slack(joint_reach: np.ndarray, q_error: np.ndarray) -> float:
    """Bound on how much any link-pair distance can differ between two arm
    configurations ``q_error`` apart (the guard's measured vs. set-point checks).

    Joint i moves only the bodies outboard of it, each point at most
    ``joint_reach[i] |dq_i|`` (its distance from the joint, bounded over every
    configuration), so a point moves at most ``sum_i joint_reach[i] |dq_i|``
    along the straight joint-space path and a distance between two links
    changes by at most twice that.
    """
    return 2.0 * float(np.abs(q_error) @ joint_reach)


def no_pair_shapes() -> tuple:
    """:attr:`RobotCollisionModel.pair_shapes` of no links and no pairs (no
    separation bound; a stand-in of the right types for the kernels)."""
    return (np.zeros((0, 4), np.int64), np.zeros((0, 27)), np.zeros((0, 18)),
            np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(1, np.int64), np.zeros((0, 3)),
            np.zeros((0, 2), np.int64))


@kernel
def _copy(out, a):
    """``out[:] = a`` for 1-D arrays of one size, as a loop: numba compiles a slice
    assignment's shape check with its error message, seconds of a first run."""
    for i in range(a.shape[0]):
        out[i] = a[i]


@kernel
def _pairs_possibly_within(d_ref, q_ref, levers, q, limit, out, shapes, n_ref):
    """:func:`pair_approach_bound` as a mask: ``out[p]`` when ``d_ref[p] - bound[p]``
    (less Drake's relative error on ``d_ref``) is not above ``limit`` (NaN counts
    as within) and neither is the pair's :func:`_separation_bound` at ``q`` (with
    ``shapes``, :attr:`RobotCollisionModel.pair_shapes`, not empty; ``n_ref`` the
    pairs' last normals).  A separation bound that clears the pair becomes its
    reference (``d_ref``, ``q_ref``: a lower bound at q, as a query's distance is).
    Returns the count."""
    ints, floats, pose, link_node, vertices, start, centroid, pair_links = shapes
    count = 0
    posed = False
    for p in range(d_ref.shape[0]):
        b = d_ref[p] - DISTANCE_RELATIVE_TOLERANCE * abs(d_ref[p])
        for j in range(q.shape[0]):
            b -= levers[p, j] * abs(q[j] - q_ref[p, j])
        hit = not (b > limit)
        if hit and link_node.shape[0] > 0:
            if not posed:  # the links' poses at q, once a call
                forward_kinematics(q, ints, floats, pose)
                posed = True
            bound = _separation_bound(pose, link_node, vertices, start, centroid,
                                      pair_links[p, 0], pair_links[p, 1], n_ref[p])
            if bound > limit:
                hit = False
                d_ref[p] = bound
                _copy(q_ref[p], q)
        out[p] = hit
        count += hit
    return count


@kernel
def _projection_range(row, n0, n1, n2, vertices, begin, end):
    """``(min, max)`` of ``n . p_W`` over the vertices ``[begin, end)`` (body frame)
    of the body at pose ``row`` (:func:`forward_kinematics`'s layout)."""
    # n . (R p + t) = (R^T n) . p + n . t
    m0 = row[0] * n0 + row[3] * n1 + row[6] * n2
    m1 = row[1] * n0 + row[4] * n1 + row[7] * n2
    m2 = row[2] * n0 + row[5] * n1 + row[8] * n2
    offset = row[9] * n0 + row[10] * n1 + row[11] * n2
    lo, hi = math.inf, -math.inf
    for k in range(begin, end):
        v = m0 * vertices[k, 0] + m1 * vertices[k, 1] + m2 * vertices[k, 2]
        lo = min(lo, v)
        hi = max(hi, v)
    return lo + offset, hi + offset


@kernel
def _gap_along(pose, link_node, vertices, start, a, b, n0, n1, n2):
    """The gap between the hulls of links a and b along the world direction n
    (unit; either sign): a lower bound of their distance (separating axis)."""
    lo_a, hi_a = _projection_range(pose[link_node[a]], n0, n1, n2, vertices, start[a],
                                   start[a + 1])
    lo_b, hi_b = _projection_range(pose[link_node[b]], n0, n1, n2, vertices, start[b],
                                   start[b + 1])
    return max(lo_a - hi_b, lo_b - hi_a)


@kernel
def _separation_bound(pose, link_node, vertices, start, centroid, a, b, normal_a):
    """A lower bound [m] of the distance between the hulls of links a and b (every
    geometry of a link lies in its hull) at the poses ``pose``: the larger gap of
    their vertices along two directions, the line between their centroids and
    ``normal_a`` (the pair's last closest-point normal, in a's frame; NaN: none).
    Any direction gives a bound; these two are tight for far and for near pairs."""
    ra, rb = pose[link_node[a]], pose[link_node[b]]
    ca, cb = centroid[a], centroid[b]
    c0 = (ra[9] + ra[0] * ca[0] + ra[1] * ca[1] + ra[2] * ca[2]) - (
        rb[9] + rb[0] * cb[0] + rb[1] * cb[1] + rb[2] * cb[2])
    c1 = (ra[10] + ra[3] * ca[0] + ra[4] * ca[1] + ra[5] * ca[2]) - (
        rb[10] + rb[3] * cb[0] + rb[4] * cb[1] + rb[5] * cb[2])
    c2 = (ra[11] + ra[6] * ca[0] + ra[7] * ca[1] + ra[8] * ca[2]) - (
        rb[11] + rb[6] * cb[0] + rb[7] * cb[1] + rb[8] * cb[2])
    norm = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    best = -math.inf
    if norm > 1e-9:
        best = _gap_along(pose, link_node, vertices, start, a, b, c0 / norm, c1 / norm,
                          c2 / norm)
    if math.isfinite(normal_a[0]):  # R_WA n_A
        n0 = ra[0] * normal_a[0] + ra[1] * normal_a[1] + ra[2] * normal_a[2]
        n1 = ra[3] * normal_a[0] + ra[4] * normal_a[1] + ra[5] * normal_a[2]
        n2 = ra[6] * normal_a[0] + ra[7] * normal_a[1] + ra[8] * normal_a[2]
        best = max(best, _gap_along(pose, link_node, vertices, start, a, b, n0, n1, n2))
    return best


@kernel
def _store_references(q, shapes, pairs, normals, d_ref, n_ref):
    """After Drake's answers at q for ``pairs``: ``n_ref[pairs[i]]`` = ``normals[i]``
    (world, unit) in the frame of the pair's first link (NaN when not finite or
    not unit), and ``d_ref[pairs[i]]`` (Drake's distance, already stored) no
    larger than the pair's :func:`_separation_bound` at q along that normal and
    the centroid line.  Drake's distance of a convex pair can come out too large
    (by 12 mm at 5 cm once, its normal then not separating the hulls by it); the
    separation bound is exact, so the reference stays a lower bound."""
    ints, floats, pose, link_node, vertices, start, centroid, pair_links = shapes
    if link_node.shape[0] == 0:
        return
    forward_kinematics(q, ints, floats, pose)
    for i in range(pairs.shape[0]):
        p = pairs[i]
        n = normals[i]
        a, b = pair_links[p, 0], pair_links[p, 1]
        r = pose[link_node[a]]
        ok = abs(n[0] * n[0] + n[1] * n[1] + n[2] * n[2] - 1.0) <= 1e-6  # NaN: not ok
        for j in range(3):  # R_WA^T n_W
            n_ref[p, j] = (r[j] * n[0] + r[3 + j] * n[1] + r[6 + j] * n[2]) if ok else math.nan
        bound = _separation_bound(pose, link_node, vertices, start, centroid, a, b, n_ref[p])
        if ok and bound < d_ref[p]:
            d_ref[p] = bound


__all__ = ["BOUND_TOLERANCE", "DISTANCE_RELATIVE_TOLERANCE", "distance_slack",
           "no_pair_shapes", "pair_approach_bound"]
