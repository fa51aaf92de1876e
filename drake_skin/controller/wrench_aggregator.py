"""Link wrench aggregator: per-segment mode force laws, summed per link (eqs. 10-14).

Each skin segment that is in a motion mode turns its touch into a *motion force*
by its mode's force law (``docs/errata.md``, "Push and Pull"):

- **Push** (evade the touch): ``F_cmd = -g_push * p * n_out``; it points into the
  link, so with ``q_dot = K J^T F_cmd`` the touched surface moves away from the
  finger.
- **Pull** (follow a retracting touch): ``F_cmd = g_pull * (p_ref - p) * n_out``
  while the segment is in contact (``p > p_min``).  Below ``p_ref`` the surface
  moves toward the finger, above it away, at ``p_ref`` it rests.  Once contact is
  lost the segment is *latched silent* until a new touch starts (see
  :func:`pull_latch_step`), so a finger that retracts faster than the robot can
  follow makes the robot stop rather than hunt.  The naive sign flip
  ``+g p n_out`` is positive feedback and is deliberately not offered.
- Every other mode (Off, Obstacle, Explore, Grasp, Calibrate) contributes nothing
  here; stale, faulted, inactive or non-finite segments contribute nothing.

Per link the contributing segments are combined (eqs. 10-13): control point
``p = mean(c_n)``, ``F_link = sum F_n``, ``M_link = sum (c_n - p) x F_n``, and the
wrench is stored in Drake order ``[M_link; F_link]``, in the link frame.  The
choice of ``p`` does not change the joint torques (``J_p^T [M; F] = sum
J_v(c_n)^T F_n``); see :func:`shift_wrench`.

Pure functions carry the math; :class:`LinkWrenchAggregator` is the LeafSystem.
"""

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from drake_skin.controller.config import ForceLawConfig, ForceLawOverride
from drake_skin.controller.stage import Input, Output, Stage, Var
from drake_skin.errors import ConfigError
from drake_skin.jit import kernel
from drake_skin.signals import (
    PORT_LINK_WRENCHES,
    PORT_SKIN_CONTACTS,
    PORT_SKIN_MODES,
    LinkWrenches,
    Mode,
    SkinContacts,
)
from drake_skin.skin.layout import SkinLayout

# --------------------------------------------------------------------------- config


@dataclass(frozen=True, eq=False)
class ForceLawArrays:
    """:class:`ForceLawConfig` resolved into per-segment arrays (N,) in layout order."""

    g_push: np.ndarray
    g_pull: np.ndarray
    p_ref: np.ndarray
    p_min: np.ndarray


_LAW_FIELDS = ("g_push", "g_pull", "p_ref", "p_min")


def resolve_force_laws(config: ForceLawConfig, layout: SkinLayout) -> ForceLawArrays:
    """Resolve global, per-link and per-segment gains into per-segment arrays.

    Raises :class:`ConfigError` for an unknown link or segment id, a negative or
    non-finite value, or ``p_ref <= p_min``.
    """
    n = layout.num_segments
    values = {name: np.full(n, float(getattr(config, name))) for name in _LAW_FIELDS}
    links = np.asarray(layout.links, dtype=object)
    for link, override in config.per_link.items():
        rows = links == link
        if not np.any(rows):
            raise ConfigError(f"no segment sits on link {link!r}", where=layout.source,
                              item=f"force law per_link {link!r}")
        _apply_override(values, rows, override)
    for key, override in config.per_segment.items():
        try:
            index = layout.index_of_id(int(key))
        except ValueError:
            raise ConfigError(f"no segment with id {key!r}", where=layout.source,
                              item=f"force law per_segment {key!r}") from None
        _apply_override(values, index, override)
    for name, array in values.items():
        bad = np.flatnonzero(~np.isfinite(array) | (array < 0.0))
        if len(bad):
            raise ConfigError(f"must be finite and >= 0 (got {array[bad[0]]})",
                              where=layout.source,
                              item=f"segment {layout.ids[bad[0]]}", field=name)
    bad = np.flatnonzero(values["p_ref"] <= values["p_min"])
    if len(bad):
        i = bad[0]
        raise ConfigError(f"p_ref ({values['p_ref'][i]}) must exceed p_min "
                          f"({values['p_min'][i]})", where=layout.source,
                          item=f"segment {layout.ids[i]}", field="p_ref")
    return ForceLawArrays(**values)


def _apply_override(values: dict[str, np.ndarray], rows, override: ForceLawOverride) -> None:
    for name in _LAW_FIELDS:
        value = getattr(override, name)
        if value is not None:
            values[name][rows] = float(value)


# --------------------------------------------------------------------------- math


class PullPhase(IntEnum):
    """Per-segment state of the Pull latch."""

    SILENT = 0  # no touch, or contact lost: waits for a new touch
    ARMED = 1  # a new touch started in Pull mode, pressure not yet above p_min
    ENGAGED = 2  # in contact (p > p_min) since the touch started: the law acts


# Plain ints for the per-tick array code (numpy converts enum members slowly).
_ARMED, _ENGAGED = int(PullPhase.ARMED), int(PullPhase.ENGAGED)
_OFF, _PUSH, _PULL = int(Mode.OFF), int(Mode.PUSH), int(Mode.PULL)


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


def motion_forces(pressure: np.ndarray, normal: np.ndarray, modes: np.ndarray,
                  touching: np.ndarray, pull_engaged: np.ndarray,
                  laws: ForceLawArrays) -> tuple[np.ndarray, np.ndarray]:
    """Per-segment motion force (N, 3) by mode, and the mask of contributing segments.

    ``normal`` is the outward unit normal; ``pull_engaged`` the Pull latch
    (already advanced for this tick, and implying ``p > p_min``).
    """
    push = touching & (modes == _PUSH)
    pull = touching & (modes == _PULL) & pull_engaged
    scale = np.where(push, -laws.g_push * pressure, 0.0)
    if np.count_nonzero(pull):
        scale = np.where(pull, laws.g_pull * (laws.p_ref - pressure), scale)
        push = push | pull
    return scale[:, None] * normal, push


def link_incidence(segment_links: tuple[str, ...], link_names: tuple[str, ...]) -> np.ndarray:
    """(L, N) 0/1 matrix: entry (l, n) is 1 when segment n sits on link l."""
    index = {name: i for i, name in enumerate(link_names)}
    incidence = np.zeros((len(link_names), len(segment_links)))
    incidence[[index[name] for name in segment_links], np.arange(len(segment_links))] = 1.0
    return incidence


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


_NEXT, _PREV = np.array([1, 2, 0]), np.array([2, 0, 1])


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of (..., 3) arrays; several times faster than ``np.cross`` for
    the small arrays of a control tick (``a_{i+1} b_{i+2} - a_{i+2} b_{i+1}`` as
    four takes and three array operations)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return (a.take(_NEXT, axis=-1) * b.take(_PREV, axis=-1)
            - a.take(_PREV, axis=-1) * b.take(_NEXT, axis=-1))


def shift_wrench(wrench: np.ndarray, p_from: np.ndarray, p_to: np.ndarray) -> np.ndarray:
    """Re-express wrenches ``[M; F]`` (..., 6) about ``p_from`` as about ``p_to``.

    ``M_to = M_from + (p_from - p_to) x F``; all in one frame.  The joint torques
    ``J(p_to)^T W_to`` equal ``J(p_from)^T W_from`` for any rigidly attached points.
    """
    wrench = np.asarray(wrench, float)
    force = wrench[..., 3:]
    moment = wrench[..., :3] + cross3(np.asarray(p_from) - np.asarray(p_to), force)
    return np.concatenate([moment, force], axis=-1)


@kernel
def aggregator_tick_kernel(active, stale, fault, point, normal, pressure, modes, latch, laws,
                           segment_link, next_latch, forces, mask, link_point, link_wrench,
                           link_active):
    """One tick of the whole aggregator, allocation-free, over N segments and L links.

    The compiled form of :func:`usable_segments`, :func:`pull_latch_step`,
    :func:`motion_forces` and :func:`aggregate_link_wrenches` (which stay the
    reference): ``modes`` (N,) float (rounded; non-finite counts as Off),
    ``latch`` (2N,) the stored ``[phase; touching_prev]``, ``laws`` (4, N) the rows
    ``[g_push, g_pull, p_ref, p_min]``, ``segment_link`` (N,) each segment's link
    row.  Writes ``next_latch`` (2N,), ``forces`` (N, 3), ``mask`` (N,) and the
    per-link ``link_point`` (L, 3), ``link_wrench`` (L, 6) ``[M; F]`` about the
    control point and ``link_active`` (L,).  Returns the number of contributing
    segments.
    """
    n = pressure.shape[0]
    link_point[:] = 0.0
    link_wrench[:] = 0.0  # first [c x F, F] sums, then [M; F] about p
    link_active[:] = False
    count = np.zeros(link_point.shape[0])
    contributing = 0
    for i in range(n):
        m = modes[i]
        mode = np.rint(m) if np.isfinite(m) else 0.0
        p = pressure[i]
        c0, c1, c2 = point[i, 0], point[i, 1], point[i, 2]
        n0, n1, n2 = normal[i, 0], normal[i, 1], normal[i, 2]
        touching = (active[i] and not stale[i] and not fault[i] and np.isfinite(p)
                    and np.isfinite(c0) and np.isfinite(c1) and np.isfinite(c2)
                    and np.isfinite(n0) and np.isfinite(n1) and np.isfinite(n2))
        # The Pull latch (pull_latch_step).
        in_contact = touching and p > laws[3, i]
        phase = latch[i]
        keep = mode == 2.0 and touching
        armed = keep and (phase == 1.0 or not latch[n + i] > 0.5)
        engaged = keep and in_contact and (phase == 2.0 or armed)
        next_latch[i] = 2.0 if engaged else (1.0 if armed and not in_contact else 0.0)
        next_latch[n + i] = 1.0 if touching else 0.0
        # The force law (motion_forces).
        scale = 0.0
        contributes = False
        if touching and mode == 1.0:
            scale = -laws[0, i] * p
            contributes = True
        elif engaged:
            scale = laws[1, i] * (laws[2, i] - p)
            contributes = True
        forces[i, 0], forces[i, 1], forces[i, 2] = scale * n0, scale * n1, scale * n2
        mask[i] = contributes
        if not contributes:
            continue
        contributing += 1
        f0, f1, f2 = forces[i, 0], forces[i, 1], forces[i, 2]
        k = segment_link[i]
        count[k] += 1.0
        link_point[k, 0] += c0
        link_point[k, 1] += c1
        link_point[k, 2] += c2
        link_wrench[k, 0] += c1 * f2 - c2 * f1
        link_wrench[k, 1] += c2 * f0 - c0 * f2
        link_wrench[k, 2] += c0 * f1 - c1 * f0
        link_wrench[k, 3] += f0
        link_wrench[k, 4] += f1
        link_wrench[k, 5] += f2
    for k in range(link_point.shape[0]):  # sum (c - p) x F = sum c x F - p x sum F
        if count[k] == 0.0:
            continue
        link_active[k] = True
        p0 = link_point[k, 0] / count[k]
        p1 = link_point[k, 1] / count[k]
        p2 = link_point[k, 2] / count[k]
        link_point[k, 0], link_point[k, 1], link_point[k, 2] = p0, p1, p2
        f0, f1, f2 = link_wrench[k, 3], link_wrench[k, 4], link_wrench[k, 5]
        link_wrench[k, 0] -= p1 * f2 - p2 * f1
        link_wrench[k, 1] -= p2 * f0 - p0 * f2
        link_wrench[k, 2] -= p0 * f1 - p1 * f0
    return contributing


@kernel
def pull_latch_kernel(active, stale, fault, point, normal, pressure, modes, latch, p_min):
    """The latch part of :func:`aggregator_tick_kernel` alone, in place on ``latch``
    (2N,) ``[phase; touching_prev]``: what the periodic update stores."""
    n = pressure.shape[0]
    for i in range(n):
        m = modes[i]
        mode = np.rint(m) if np.isfinite(m) else 0.0
        p = pressure[i]
        touching = (active[i] and not stale[i] and not fault[i] and np.isfinite(p)
                    and np.isfinite(point[i, 0]) and np.isfinite(point[i, 1])
                    and np.isfinite(point[i, 2]) and np.isfinite(normal[i, 0])
                    and np.isfinite(normal[i, 1]) and np.isfinite(normal[i, 2]))
        in_contact = touching and p > p_min[i]
        phase = latch[i]
        keep = mode == 2.0 and touching
        armed = keep and (phase == 1.0 or not latch[n + i] > 0.5)
        engaged = keep and in_contact and (phase == 2.0 or armed)
        latch[i] = 2.0 if engaged else (1.0 if armed and not in_contact else 0.0)
        latch[n + i] = 1.0 if touching else 0.0


# --------------------------------------------------------------------------- system


class LinkWrenchAggregator(Stage):
    """Per-segment force laws by mode, summed into one wrench per skin link.

    .. code-block:: text

                     ┌──────────────────────┐
      skin.contacts ─┤                      ├─ skin.link_wrenches
         skin.modes ─┤ LinkWrenchAggregator │
                     └──────────────────────┘

    - ``skin.contacts``: abstract :class:`SkinContacts` over the N layout segments.
    - ``skin.modes``: vector (N,), the segments' :class:`Mode` values as floats
      (non-finite or unknown values count as Off).
    - ``skin.link_wrenches``: abstract :class:`LinkWrenches` over
      ``layout.link_names`` (link frame, ``[M; F]`` about the control point).

    State: the Pull latch ``latch = [phase (N); touching_prev (N)]``, advanced
    every ``period`` seconds.  The output applies the same latch step to the
    current inputs without storing it (the step is idempotent), so it is
    consistent with the inputs it is computed from.  Each is one compiled
    kernel (:func:`aggregator_tick_kernel` for the output,
    :func:`pull_latch_kernel` in place for the update).
    """

    name = "wrench_aggregator"

    def __init__(self, layout: SkinLayout, config: ForceLawConfig | None = None, *,
                 period: float = 1e-3):
        if not period > 0.0:
            raise ValueError(f"period must be > 0 (got {period})")
        self.layout = layout
        self.laws = resolve_force_laws(config or ForceLawConfig(), layout)
        self.link_names = layout.link_names
        self.num_segments = n = layout.num_segments
        self._incidence = link_incidence(layout.links, self.link_names)
        self._segment_link = np.ascontiguousarray(np.argmax(self._incidence, axis=0),
                                                  dtype=np.int64)
        self._law_rows = np.ascontiguousarray(
            [self.laws.g_push, self.laws.g_pull, self.laws.p_ref, self.laws.p_min], float)

        # Work arrays for the kernel's results a callback does not keep (reused).
        self._scratch_latch = np.zeros(2 * n)
        self._scratch_forces = np.zeros((n, 3))
        self._scratch_mask = np.zeros(n, bool)
        self.period = period
        self.inputs = (Input(PORT_SKIN_CONTACTS, model=SkinContacts.zeros(n)),
                       Input(PORT_SKIN_MODES, size=n))
        self.state = (Var("latch", np.zeros(2 * n)),)
        self.outputs = (Output(PORT_LINK_WRENCHES,
                               model=lambda: LinkWrenches.zeros(self.link_names),
                               calc=self._calc_link_wrenches,
                               reads=(PORT_SKIN_CONTACTS, PORT_SKIN_MODES)),)

    def update(self, t, state, inputs) -> None:
        # The latch starts as a copy of the pre-tick one: advanced in place.
        self.advance_latch(inputs[PORT_SKIN_CONTACTS], inputs[PORT_SKIN_MODES],
                           state["latch"])

    def _calc_link_wrenches(self, state, inputs, out: LinkWrenches) -> None:
        self.link_wrenches(inputs[PORT_SKIN_CONTACTS], inputs[PORT_SKIN_MODES],
                           state["latch"], out)

    def advance_latch(self, contacts: SkinContacts, modes: np.ndarray,
                      latch: np.ndarray) -> None:
        """One tick of the Pull latch ``[phase (N); touching_prev (N)]``, in place."""
        pull_latch_kernel(contacts.active, contacts.stale, contacts.fault, contacts.point,
                          contacts.normal, contacts.pressure, modes, latch, self.laws.p_min)

    def kernel_constants(self) -> tuple[np.ndarray, ...]:
        """``(laws, segment_link, forces, mask)``: the arguments of
        :func:`aggregator_tick_kernel` that do not change from tick to tick (the
        last two its scratch arrays), for a caller that runs the kernel itself."""
        return (self._law_rows, self._segment_link, self._scratch_forces, self._scratch_mask)

    def link_wrenches(self, contacts: SkinContacts, modes: np.ndarray, latch: np.ndarray,
                      links: LinkWrenches, next_latch: np.ndarray | None = None) -> None:
        """Writes the per-link wrenches of these contacts, modes and latch into ``links``
        (the output calculation without a context; ``latch`` is not changed).
        ``next_latch`` (not ``latch`` itself): also receives the latch after this tick,
        what :meth:`advance_latch` would give."""
        aggregator_tick_kernel(contacts.active, contacts.stale, contacts.fault, contacts.point,
                               contacts.normal, contacts.pressure, modes, latch,
                               self._law_rows, self._segment_link,
                               self._scratch_latch if next_latch is None else next_latch,
                               self._scratch_forces, self._scratch_mask, links.point,
                               links.wrench, links.active)


__all__ = [
    "PORT_LINK_WRENCHES", "PORT_SKIN_CONTACTS", "PORT_SKIN_MODES", "ForceLawArrays",
    "ForceLawConfig", "ForceLawOverride", "LinkWrenchAggregator", "PullPhase",
    "aggregate_link_wrenches", "aggregator_tick_kernel", "cross3", "link_incidence",
    "motion_forces", "pull_latch_kernel", "pull_latch_step", "resolve_force_laws",
    "shift_wrench", "usable_segments",
]
