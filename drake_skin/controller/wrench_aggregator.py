"""Link wrench aggregator: per-segment mode force laws, summed per link (eqs. 10-14).

Each skin segment that is in a motion mode turns its touch into a *motion force*
by its mode's force law (``docs/errata.md``, "Push and Pull"):

- **Push** (evade the touch): ``F_cmd = -g_push * w(tau) * p * n_out``; it points
  into the link, so with ``q_dot = K J^T F_cmd`` the touched surface moves away
  from the finger.
- **Pull** (follow a retracting touch): ``F_cmd = g_pull * w(tau) * (p_ref - p) *
  n_out`` while the segment is in contact (``p > p_min``).  Below ``p_ref`` the surface
  moves toward the finger, above it away, at ``p_ref`` it rests.  Once contact is
  lost the segment is *latched silent* until a new touch starts (the latch:
  only a touch that starts in Pull arms a segment; it engages once ``p > p_min``
  and goes silent when contact is lost, until the next touch), so a finger
  that retracts faster than the robot can follow makes the robot stop rather
  than hunt.  The naive sign flip
  ``+g p n_out`` is positive feedback and is deliberately not offered.
- ``w(tau)`` is the *onset* (:func:`onset_weight`): 1 by default; with
  ``onset_time`` T > 0 it grows from ``onset_gain`` to 1 as ``(tau / T) **
  onset_power`` over the first T seconds of the law's touch (``tau``: Push
  since the touch began, Pull since it engaged), so a brief knock moves the
  robot much less than a steady lean.
- Every other mode (Off, Obstacle, Explore, Grasp, Calibrate) contributes nothing
  here; stale, faulted, inactive or non-finite segments contribute nothing.

Per link the contributing segments are combined (eqs. 10-13): control point
``p = mean(c_n)``, ``F_link = sum F_n``, ``M_link = sum (c_n - p) x F_n``, and the
wrench is stored in Drake order ``[M_link; F_link]``, in the link frame.  The
choice of ``p`` does not change the joint torques (``J_p^T [M; F] = sum
J_v(c_n)^T F_n``); see :func:`shift_wrench`.

One compiled kernel carries the math (:func:`aggregator_tick_kernel`, with
:func:`add_point_force` and :func:`link_wrenches_from_sums`, which the
self-collision repulsion uses too); :class:`LinkWrenchAggregator` is the stage.
Its numpy oracle is ``tests/oracles/wrench_aggregator_reference.py``.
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
    onset_time: np.ndarray
    onset_gain: np.ndarray
    onset_power: np.ndarray


_LAW_FIELDS = ("g_push", "g_pull", "p_ref", "p_min", "onset_time", "onset_gain",
               "onset_power")


def resolve_force_laws(config: ForceLawConfig, layout: SkinLayout) -> ForceLawArrays:
    """Resolve global, per-link and per-segment gains into per-segment arrays.

    Raises :class:`ConfigError` for an unknown link or segment id, a negative or
    non-finite value, ``onset_gain > 1`` or ``p_ref <= p_min``.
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
    bad = np.flatnonzero(values["onset_gain"] > 1.0)
    if len(bad):
        raise ConfigError(f"must be <= 1 (got {values['onset_gain'][bad[0]]})",
                          where=layout.source, item=f"segment {layout.ids[bad[0]]}",
                          field="onset_gain")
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
_PUSH, _PULL = int(Mode.PUSH), int(Mode.PULL)
#: ... as the floats the kernel stores and compares.
_SILENT_F, _ARMED_F, _ENGAGED_F = (float(PullPhase.SILENT), float(PullPhase.ARMED),
                                   float(PullPhase.ENGAGED))
_OFF_F = float(Mode.OFF)


def link_incidence(segment_links: tuple[str, ...], link_names: tuple[str, ...]) -> np.ndarray:
    """(L, N) 0/1 matrix: entry (l, n) is 1 when segment n sits on link l."""
    index = {name: i for i, name in enumerate(link_names)}
    incidence = np.zeros((len(link_names), len(segment_links)))
    incidence[[index[name] for name in segment_links], np.arange(len(segment_links))] = 1.0
    return incidence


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
                           segment_link, t, next_latch, forces, mask, link_point, link_wrench,
                           link_active):
    """One tick of the whole aggregator, allocation-free, over N segments and L links.

    A segment contributes when it is usable (active, not stale or faulted,
    finite point, normal and pressure) and its mode's force law gives a force
    (Push; Pull when its latch is engaged).  ``modes`` (N,) float (rounded;
    non-finite counts as Off); ``latch`` (3N,) the stored ``[phase;
    touching_prev; start]`` (start: when the segment's Push touch began or its
    Pull engaged [s], -1 while neither law acts); ``laws`` (7, N) the rows
    ``[g_push, g_pull, p_ref, p_min, onset_time, onset_gain, onset_power]``; ``segment_link``
    (N,) each segment's link row; ``t`` the tick's time [s].
    Writes ``next_latch`` (3N,), ``forces`` (N, 3), ``mask`` (N,) and the per-link
    ``link_point`` (L, 3), ``link_wrench`` (L, 6) ``[M; F]`` about the control
    point and ``link_active`` (L,).  Returns the number of contributing segments.
    """
    n = pressure.shape[0]
    sums = np.zeros((link_point.shape[0], 10))  # per link, see add_point_force
    contributing = 0
    for i in range(n):
        m = modes[i]
        mode = np.rint(m) if np.isfinite(m) else _OFF_F
        p = pressure[i]
        c0, c1, c2 = point[i, 0], point[i, 1], point[i, 2]
        n0, n1, n2 = normal[i, 0], normal[i, 1], normal[i, 2]
        touching = (active[i] and not stale[i] and not fault[i] and np.isfinite(p)
                    and np.isfinite(c0) and np.isfinite(c1) and np.isfinite(c2)
                    and np.isfinite(n0) and np.isfinite(n1) and np.isfinite(n2))
        # The Pull latch.
        in_contact = touching and p > laws[3, i]
        phase = latch[i]
        keep = mode == _PULL and touching
        armed = keep and (phase == _ARMED or not latch[n + i] > 0.5)
        engaged = keep and in_contact and (phase == _ENGAGED or armed)
        next_latch[i] = (_ENGAGED_F if engaged
                         else (_ARMED_F if armed and not in_contact else _SILENT_F))
        next_latch[n + i] = 1.0 if touching else 0.0
        # The force law of the mode, and since when it has acted (the onset).
        pushing = touching and mode == _PUSH
        start = latch[2 * n + i]
        if (pushing or engaged) and not start >= 0.0:
            start = t  # the law starts acting now
        next_latch[2 * n + i] = start if pushing or engaged else -1.0
        weight = onset_weight(t - start, laws[4, i], laws[5, i], laws[6, i])
        scale = 0.0
        contributes = False
        if pushing:
            scale = -laws[0, i] * weight * p
            contributes = True
        elif engaged:
            scale = laws[1, i] * weight * (laws[2, i] - p)
            contributes = True
        forces[i, 0], forces[i, 1], forces[i, 2] = scale * n0, scale * n1, scale * n2
        mask[i] = contributes
        if not contributes:
            continue
        contributing += 1
        add_point_force(sums, segment_link[i], c0, c1, c2, forces[i, 0], forces[i, 1],
                        forces[i, 2])
    link_wrenches_from_sums(sums, link_point, link_wrench, link_active)
    return contributing


@kernel
def onset_weight(elapsed: float, onset_time: float, gain: float, power: float) -> float:
    """The share of its force law a touch gets ``elapsed`` seconds after the law
    began to act: ``gain + (1 - gain) * (elapsed / onset_time) ** power`` up to 1
    at ``onset_time``; always 1 when ``onset_time`` is 0 (no onset)."""
    if not onset_time > 0.0 or elapsed >= onset_time:
        return 1.0
    return gain + (1.0 - gain) * (max(elapsed, 0.0) / onset_time) ** power


@kernel
def add_point_force(sums, link, c0, c1, c2, f0, f1, f2) -> None:
    """Adds the force ``f`` at the point ``c`` to ``sums[link]`` = ``[count, Σc (3),
    Σc×F (3), ΣF (3)]`` (eqs. 10-13: the sums a link's control point and wrench
    are made of; :func:`link_wrenches_from_sums` finishes them)."""
    sums[link, 0] += 1.0
    sums[link, 1] += c0
    sums[link, 2] += c1
    sums[link, 3] += c2
    sums[link, 4] += c1 * f2 - c2 * f1
    sums[link, 5] += c2 * f0 - c0 * f2
    sums[link, 6] += c0 * f1 - c1 * f0
    sums[link, 7] += f0
    sums[link, 8] += f1
    sums[link, 9] += f2


@kernel
def link_wrenches_from_sums(sums, link_point, link_wrench, link_active) -> None:
    """Each link's control point ``p = Σc / count`` (L, 3), wrench ``[M; F]`` about it
    (L, 6), with ``M = Σ(c − p)×F = Σc×F − p×ΣF``, and whether it has a force
    (L,), from the sums of :func:`add_point_force`; a link without one gets zeros."""
    for k in range(sums.shape[0]):
        count = sums[k, 0]
        scale = count if count > 1.0 else 1.0
        p0, p1, p2 = sums[k, 1] / scale, sums[k, 2] / scale, sums[k, 3] / scale
        f0, f1, f2 = sums[k, 7], sums[k, 8], sums[k, 9]
        link_point[k, 0], link_point[k, 1], link_point[k, 2] = p0, p1, p2
        link_wrench[k, 0] = sums[k, 4] - (p1 * f2 - p2 * f1)
        link_wrench[k, 1] = sums[k, 5] - (p2 * f0 - p0 * f2)
        link_wrench[k, 2] = sums[k, 6] - (p0 * f1 - p1 * f0)
        link_wrench[k, 3], link_wrench[k, 4], link_wrench[k, 5] = f0, f1, f2
        link_active[k] = count > 0.0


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

    State: the Pull latch and since when each segment's law has acted, ``latch =
    [phase (N); touching_prev (N); start (N)]`` (-1: no law acting), advanced every
    ``period`` seconds.  The output applies the same latch step to the current
    inputs and time without storing it (the step is idempotent), so it is
    consistent with the inputs it is computed from.  Both are the one compiled
    kernel :func:`aggregator_tick_kernel` (the update keeps its latch, the
    output its wrenches).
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
            [getattr(self.laws, name) for name in _LAW_FIELDS], float)

        # Work arrays for the kernel's results a callback does not keep (reused).
        self._scratch_latch = np.zeros(3 * n)

        self._scratch_forces = np.zeros((n, 3))
        self._scratch_mask = np.zeros(n, bool)
        self._scratch_links = LinkWrenches.zeros(self.link_names)
        self.period = period
        self.inputs = (Input(PORT_SKIN_CONTACTS, model=SkinContacts.zeros(n)),
                       Input(PORT_SKIN_MODES, size=n))
        self.state = (Var("latch", np.concatenate([np.zeros(2 * n), np.full(n, -1.0)])),)
        self.outputs = (Output(PORT_LINK_WRENCHES,
                               model=lambda: LinkWrenches.zeros(self.link_names),
                               calc=self._calc_link_wrenches,
                               reads=(PORT_SKIN_CONTACTS, PORT_SKIN_MODES)),)

    def update(self, t, state, inputs) -> None:
        # The latch starts as a copy of the pre-tick one: the tick's step is written over it.
        self.advance_latch(inputs[PORT_SKIN_CONTACTS], inputs[PORT_SKIN_MODES],
                           state["latch"], t)

    def _calc_link_wrenches(self, state, inputs, out: LinkWrenches) -> None:
        self.link_wrenches(inputs[PORT_SKIN_CONTACTS], inputs[PORT_SKIN_MODES],
                           state["latch"], out, t=inputs.time)

    def advance_latch(self, contacts: SkinContacts, modes: np.ndarray,
                      latch: np.ndarray, t: float = 0.0) -> None:
        """The tick at time ``t`` of the latch ``[phase (N); touching_prev (N);
        start (N)]``, in place."""
        self.link_wrenches(contacts, modes, latch.copy(), self._scratch_links, next_latch=latch,
                           t=t)

    def link_wrenches(self, contacts: SkinContacts, modes: np.ndarray, latch: np.ndarray,
                      links: LinkWrenches, next_latch: np.ndarray | None = None,
                      t: float = 0.0) -> None:
        """Writes the per-link wrenches of these contacts, modes and latch into ``links``
        (the output calculation without a context; ``latch`` is not changed).
        ``next_latch`` (not ``latch`` itself): also receives the latch after this tick,
        what :meth:`advance_latch` would give."""
        aggregator_tick_kernel(contacts.active, contacts.stale, contacts.fault, contacts.point,
                               contacts.normal, contacts.pressure, modes, latch,
                               self._law_rows, self._segment_link, float(t),
                               self._scratch_latch if next_latch is None else next_latch,
                               self._scratch_forces, self._scratch_mask, links.point,
                               links.wrench, links.active)


__all__ = [
    "PORT_LINK_WRENCHES", "PORT_SKIN_CONTACTS", "PORT_SKIN_MODES", "ForceLawArrays",
    "ForceLawConfig", "ForceLawOverride", "LinkWrenchAggregator", "PullPhase",
    "add_point_force", "aggregator_tick_kernel", "cross3", "link_incidence",
    "onset_weight", "resolve_force_laws",
    "shift_wrench",
]
