"""Link wrench aggregator: per-segment mode force laws, summed per link (eqs. 10-14).

Each skin segment that is in a motion mode turns its touch into a *motion force*
by its mode's force law (``shared/ERRATA.md``, "Push and Pull"):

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

# No ``from __future__ import annotations``: yaml_load_typed needs real field types.

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem, ValueProducer

from drake_skin.errors import ConfigError
from drake_skin.signals import (
    PORT_LINK_WRENCHES,
    PORT_SKIN_CONTACTS,
    PORT_SKIN_MODES,
    LinkWrenches,
    Mode,
    SkinContacts,
)
from drake_skin.skin_layout import SkinLayout

# --------------------------------------------------------------------------- config


@dataclass
class ForceLawOverride:
    """Per-link or per-segment override of :class:`ForceLawConfig`; ``None`` inherits."""

    g_push: float | None = None
    g_pull: float | None = None
    p_ref: float | None = None
    p_min: float | None = None


@dataclass
class ForceLawConfig:
    """Gains of the Push and Pull force laws (YAML-loadable with ``yaml_load_typed``).

    Resolution order: ``per_segment`` (keyed by segment id) over ``per_link``
    (keyed by body name) over the global values.
    """

    g_push: float = 1.0  # [-] Push: motion force per newton of pressure
    g_pull: float = 0.5  # [-] Pull: motion force per newton of pressure error (1.0 oscillates
    # in closed loop on the upper arm: its surface moves ~6 cm/s per newton)
    p_ref: float = 2.0  # [N] Pull: the pressure at which the surface rests
    p_min: float = 0.5  # [N] Pull: below this pressure the contact counts as lost
    per_link: dict[str, ForceLawOverride] = field(default_factory=dict)
    per_segment: dict[str, ForceLawOverride] = field(default_factory=dict)  # key: segment id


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


# --------------------------------------------------------------------------- system


@dataclass
class _TickValues:
    """Per-tick intermediate results shared by the output and the latch update."""

    latch: np.ndarray  # (2N,) the next latch state [phase; touching]
    forces: np.ndarray  # (N, 3) motion forces
    mask: np.ndarray  # (N,) contributing segments


class LinkWrenchAggregator(LeafSystem):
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

    State: the Pull latch, discrete ``[phase (N); touching_prev (N)]``, advanced by
    a periodic discrete update every ``period`` seconds.  The output applies the
    same latch step to the current inputs without storing it (the step is
    idempotent), so it is consistent with the inputs it is computed from; one
    cache entry computes the step and the forces once per tick for both.
    """

    def __init__(self, layout: SkinLayout, config: ForceLawConfig | None = None, *,
                 period: float = 1e-3):
        super().__init__()
        if not period > 0.0:
            raise ValueError(f"period must be > 0 (got {period})")
        self.layout = layout
        self.laws = resolve_force_laws(config or ForceLawConfig(), layout)
        self.link_names = layout.link_names
        self.num_segments = n = layout.num_segments
        self._incidence = link_incidence(layout.links, self.link_names)
        self._silent = np.zeros(n, np.int64)  # every Pull latch silent
        self._silent.setflags(write=False)

        self.contacts_input = self.DeclareAbstractInputPort(
            PORT_SKIN_CONTACTS, AbstractValue.Make(SkinContacts.zeros(n)))
        self.modes_input = self.DeclareVectorInputPort(PORT_SKIN_MODES, n)
        self._latch_index = self.DeclareDiscreteState(2 * n)
        prerequisites = {self.all_input_ports_ticket(),
                         self.discrete_state_ticket(self._latch_index)}
        self._tick_cache = self.DeclareCacheEntry(
            "force laws and Pull latch step",
            ValueProducer(allocate=lambda: AbstractValue.Make(
                _TickValues(np.zeros(2 * n), np.zeros((n, 3)), np.zeros(n, bool))),
                calc=self._calc_tick_values),
            prerequisites_of_calc=prerequisites)
        self.link_wrenches_output = self.DeclareAbstractOutputPort(
            PORT_LINK_WRENCHES,
            lambda: AbstractValue.Make(LinkWrenches.zeros(self.link_names)),
            self._calc_link_wrenches,
            prerequisites_of_calc={self._tick_cache.ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._on_tick)

    def _calc_tick_values(self, context: Context, value: AbstractValue) -> None:
        n = self.num_segments
        contacts: SkinContacts = self.contacts_input.Eval(context)
        modes = np.asarray(self.modes_input.Eval(context))
        modes = (np.rint(modes) if _all_finite(modes)
                 else np.where(np.isfinite(modes), np.rint(modes), _OFF))
        latch = context.get_discrete_state(self._latch_index).value()
        touching = usable_segments(contacts)
        is_pull = modes == _PULL
        if np.count_nonzero(is_pull) or np.count_nonzero(latch[:n]):
            in_contact = touching & (contacts.pressure > self.laws.p_min)
            phase = pull_latch_step(latch[:n], latch[n:] > 0.5, touching, in_contact, is_pull)
        else:  # no Pull segment and every latch silent: the step keeps them silent
            phase = self._silent
        forces, mask = motion_forces(contacts.pressure, contacts.normal, modes, touching,
                                     phase == _ENGAGED, self.laws)
        next_latch = np.empty(2 * n)
        next_latch[:n] = phase
        next_latch[n:] = touching
        value.set_value(_TickValues(next_latch, forces, mask))

    def _on_tick(self, context: Context, discrete_state: DiscreteValues) -> None:
        tick: _TickValues = self._tick_cache.Eval(context)
        discrete_state.get_mutable_vector(self._latch_index).SetFromVector(tick.latch)

    def _calc_link_wrenches(self, context: Context, output: AbstractValue) -> None:
        tick: _TickValues = self._tick_cache.Eval(context)
        value: LinkWrenches = output.get_mutable_value()
        if not np.count_nonzero(tick.mask):  # nothing contributes: all zero
            value.point.fill(0.0)
            value.wrench.fill(0.0)
            value.active.fill(False)
            return
        contacts: SkinContacts = self.contacts_input.Eval(context)
        p, wrench, active = aggregate_link_wrenches(self._incidence, contacts.point,
                                                    tick.forces, tick.mask)
        value.point[:] = p
        value.wrench[:] = wrench
        value.active[:] = active


__all__ = [
    "PORT_LINK_WRENCHES", "PORT_SKIN_CONTACTS", "PORT_SKIN_MODES", "ForceLawArrays",
    "ForceLawConfig", "ForceLawOverride", "LinkWrenchAggregator", "PullPhase",
    "aggregate_link_wrenches", "cross3", "link_incidence", "motion_forces", "pull_latch_step",
    "resolve_force_laws", "shift_wrench", "usable_segments",
]
