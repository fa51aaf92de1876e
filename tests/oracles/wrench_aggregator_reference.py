"""The link wrench aggregator in numpy: the oracle of its compiled kernel.

The per-segment Pull latch, force laws and the per-link sums of eqs. 10-13 as
array functions; ``tests/controller/test_wrench_aggregator.py`` checks their properties
and that :func:`drake_skin.controller.wrench_aggregator.aggregator_tick_kernel`
gives the same numbers.
"""

from __future__ import annotations

import numpy as np

from drake_skin.controller.wrench_aggregator import (
    _ARMED,
    _ENGAGED,
    _PULL,
    _PUSH,
    ForceLawArrays,
    cross3,
)
from drake_skin.signals import SkinContacts


def pull_latch_step(phase: np.ndarray, touching_prev: np.ndarray, touching: np.ndarray,
                    in_contact: np.ndarray, is_pull: np.ndarray) -> np.ndarray:
    """Advance the Pull latch of every segment by one tick; return the new phase.

    ``touching``: the segment reports a usable touch (active, not stale/faulted);
    ``in_contact``: touching with ``p > p_min``; ``is_pull``: the mode is Pull.
    A touch *starts* when ``touching`` rises.  Only a touch that starts while the
    segment is in Pull mode arms it (a mode change never starts motion by
    itself); it engages once ``p > p_min`` and goes silent when contact is lost,
    and stays silent -- even if the pressure rises again -- until the next touch.
    The step is idempotent for unchanged inputs once ``touching_prev`` has been
    updated to ``touching``.
    """
    keep = is_pull & touching  # leaving Pull or ending the touch silences
    armed = keep & ((phase == _ARMED) | ~touching_prev)  # ~prev & touching: a new touch
    engaged = keep & in_contact & ((phase == _ENGAGED) | armed)
    return _ENGAGED * engaged + _ARMED * (armed & ~in_contact)


def _all_finite(x: np.ndarray) -> bool:
    return np.count_nonzero(np.isfinite(x)) == x.size


def usable_segments(contacts: SkinContacts) -> np.ndarray:
    """(N,) bool: active, not stale, not faulted, and finite point/normal/pressure."""
    usable = contacts.active & ~contacts.stale & ~contacts.fault
    if _all_finite(contacts.point) and _all_finite(contacts.normal) and _all_finite(
            contacts.pressure):
        return usable  # the common case: no per-row check needed
    return (usable & np.isfinite(contacts.pressure)
            & np.isfinite(contacts.point).all(axis=1)
            & np.isfinite(contacts.normal).all(axis=1))


def onset_weights(elapsed: np.ndarray, laws: ForceLawArrays) -> np.ndarray:
    """(N,) each segment's share of its force law ``elapsed`` seconds after the law
    began to act (the onset: from ``onset_gain`` up to 1 over ``onset_time``)."""
    ramp = np.divide(np.maximum(np.asarray(elapsed, float), 0.0), laws.onset_time,
                     out=np.ones(len(laws.onset_time)), where=laws.onset_time > 0.0)
    return np.minimum(1.0, laws.onset_gain + (1.0 - laws.onset_gain) * ramp)


def motion_forces(pressure: np.ndarray, normal: np.ndarray, modes: np.ndarray,
                  touching: np.ndarray, pull_engaged: np.ndarray,
                  laws: ForceLawArrays, weight: np.ndarray | float = 1.0
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per-segment motion force (N, 3) by mode, and the mask of contributing segments.

    ``normal`` is the outward unit normal; ``pull_engaged`` the Pull latch
    (already advanced for this tick, and implying ``p > p_min``); ``weight`` the
    onset's (:func:`onset_weights`).
    """
    push = touching & (modes == _PUSH)
    pull = touching & (modes == _PULL) & pull_engaged
    scale = np.where(push, -laws.g_push * weight * pressure, 0.0)
    if np.count_nonzero(pull):
        scale = np.where(pull, laws.g_pull * weight * (laws.p_ref - pressure), scale)
        push = push | pull
    return scale[:, None] * normal, push


def aggregate_link_wrenches(incidence: np.ndarray, points: np.ndarray, forces: np.ndarray,
                            mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Combine per-segment contacts into per-link wrenches (eqs. 10-13).

    Returns the control points ``p`` (L, 3) (mean of the link's contributing
    contact points; 0 for a link without any), the wrenches ``[M; F]`` (L, 6)
    about ``p`` and the ``active`` mask (L,).  Uses ``sum (c - p) x F = sum c x F
    - p x sum F``, so the segment sums are one matrix product.
    """
    columns = np.zeros((len(mask), 10))  # [mask, c, c x F, F] of the contributing segments
    columns[:, 0] = mask
    rows = mask[:, None]
    np.copyto(columns[:, 1:4], points, where=rows)
    np.copyto(columns[:, 7:10], forces, where=rows)
    columns[:, 4:7] = cross3(columns[:, 1:4], columns[:, 7:10])
    sums = incidence @ columns  # (L, 10)
    counts = sums[:, 0]
    p = sums[:, 1:4] / np.maximum(counts, 1.0)[:, None]
    wrench = sums[:, 4:]
    wrench[:, :3] -= cross3(p, wrench[:, 3:])
    return p, wrench, counts > 0.0
