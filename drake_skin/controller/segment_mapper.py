"""The segment geometry mapper: skin CAN frames -> per-segment contacts (eqs. 1–9).

Each control tick the :class:`SegmentMapper` ingests the frames on its
``skin.frames`` input (decoded and validated by
:class:`~drake_skin.skin.frames.SkinFrameCodec`) into abstract state; its outputs
``skin.contacts`` (:class:`~drake_skin.signals.SkinContacts`) and
``skin.diagnostics`` (:class:`SkinDiagnostics`) are computed from that state.

Per tick, all segments at once (the common tick compiled, see below):

1. decode and validate every frame (:class:`~drake_skin.skin.frames.FaultKind`);
   frames of ids not in the layout are ``UNKNOWN_ID``;
2. check each segment's rolling counter over the frames in arrival order:
   a repeated counter is a ``DUPLICATE`` (ignored), a jump counts
   ``COUNTER_GAP`` by the number of frames missed;
3. a set fault bit is a ``SENSOR_FAULT``; a reading ``(u_x, u_y)`` is located
   in its segment's voltage quad (:class:`~drake_skin.skin.segments.QuadInverse`,
   precomputed): within ``outside_tol`` it is clamped and used, beyond it is
   ``OUTSIDE_QUAD``, beyond the fold ``NO_PREIMAGE``;
4. the latest non-duplicate frame of each segment wins: a good one sets the
   segment's reading (an idle keep-alive means "not pressed"), a bad one marks
   the segment ``fault`` and takes its contact away until the next good frame;
5. pressure ``p = k_press·max(0, u_p − tare)``; contact with hysteresis
   (``p >= on_threshold`` starts it, ``p > off_threshold`` keeps it); the point
   and normal from :func:`~drake_skin.skin.segments.contact_points` and the force
   ``−p·n̂`` from :func:`~drake_skin.skin.segments.contact_forces`;
6. a segment without a good frame for longer than ``stale_timeout`` is
   ``stale``: inactive, zero force.

The common tick — every frame good (or an idle keep-alive), one per segment,
nothing to count — runs as one compiled kernel (:func:`ingest_plain_frames`,
about 4 µs for 45 pressed segments) after one Python pass over the frames
(:meth:`~drake_skin.skin.frames.SkinFrameCodec.frame_data`); its state arrays
are views of two blocks kept in :class:`MapperState`.  Any other batch takes the
general numpy path, which counts and records (its per-reading math runs through
the same compiled kernels: the numbers are the same either way, and equal to the
numpy references of :mod:`drake_skin.skin.segments`).

Times are the mapper's tick times (the sim clock), not the frames' own
timestamps (a live bus stamps with the wall clock).  Inactive, stale and
faulted segments have zero point, normal, force, pressure and (λ, α).

Bad input never raises and never touches other segments' outputs: every bad
frame is counted by kind and segment on ``skin.diagnostics``, and the first
occurrence of each kind is kept there and logged (module logger, with the frame).
"""

import logging
from dataclasses import dataclass, field

import numpy as np

from drake_skin.controller.config import MapperConfig
from drake_skin.controller.stage import Input, Output, Stage, Var
from drake_skin.errors import ConfigError
from drake_skin.jit import kernel
from drake_skin.signals import (
    PORT_SKIN_CONTACTS,
    PORT_SKIN_DIAGNOSTICS,
    PORT_SKIN_FRAMES,
    SkinContacts,
)
from drake_skin.skin.frames import (
    DBC_PATH,
    FaultKind,
    FrameList,
    SkinFrameCodec,
    Status,
    decode_word,
    frame_index,
    frame_word,
)
from drake_skin.skin.layout import SkinLayout
from drake_skin.skin.segments import (
    ContactGeometry,
    QuadInverse,
    ReadingStatus,
    check_quads,
    contact_forces,
    contact_point,
    locate_point,
)

__all__ = [
    "PORT_SKIN_CONTACTS",
    "FaultRecord",
    "MapperState",
    "SegmentMapper",
    "SkinDiagnostics",
    "counter_sequence",
    "hysteresis",
    "ingest_plain_frames",
    "latest_per_segment",
    "pressure_from_voltage",
]

_logger = logging.getLogger(__name__)


NUM_KINDS = len(FaultKind)

# Plain ints for the per-tick path (IntEnum attribute access is slow).
_OK = int(FaultKind.OK)
_NON_FINITE = int(FaultKind.NON_FINITE)
_OUT_OF_RANGE = int(FaultKind.OUT_OF_RANGE)
_SENSOR_FAULT = int(FaultKind.SENSOR_FAULT)
_OUTSIDE_QUAD = int(FaultKind.OUTSIDE_QUAD)
_NO_PREIMAGE = int(FaultKind.NO_PREIMAGE)
_COUNTER_GAP = int(FaultKind.COUNTER_GAP)
_DUPLICATE = int(FaultKind.DUPLICATE)
_SATURATED = int(FaultKind.SATURATED)
_STALE = int(FaultKind.STALE)
_FAULT_BIT = int(Status.FAULT)
_SATURATED_BIT = int(Status.SATURATED)
_IDLE_BIT = int(Status.IDLE)
_R_OUTSIDE = int(ReadingStatus.OUTSIDE)
_R_NO_PREIMAGE = int(ReadingStatus.NO_PREIMAGE)
_INFO_KINDS = (FaultKind.SATURATED,)  # logged at INFO, the others at WARNING

# Codec kinds whose frames carry a valid counter (payload decoded).
_CARRIES_COUNTER = np.zeros(NUM_KINDS, bool)
_CARRIES_COUNTER[[_OK, _NON_FINITE, _OUT_OF_RANGE]] = True
# FaultKind of a reading by its ReadingStatus (INSIDE, CLAMPED: usable).
_READING_KIND = np.zeros(len(ReadingStatus), np.int64)
_READING_KIND[_R_OUTSIDE] = _OUTSIDE_QUAD
_READING_KIND[_R_NO_PREIMAGE] = _NO_PREIMAGE


@dataclass(frozen=True)
class FaultRecord:
    """The first occurrence of one fault kind."""

    kind: FaultKind
    time: float  # tick time [s]
    segment: int  # layout index, -1 if the frame belongs to no segment
    can_id: int  # the frame's arbitration id (-1 if unreadable)
    frame: str  # repr of the frame
    detail: str = ""


@dataclass
class SkinDiagnostics:
    """Fault counts of the mapper: the value on ``skin.diagnostics``.

    ``counts[kind, i]`` counts kind ``kind`` (:class:`FaultKind`) for layout
    index ``i``; the last column (``i = N``) counts frames that belong to no
    segment (unknown ids, error frames, extended ids).  ``COUNTER_GAP`` counts
    frames missed, ``STALE`` the times a segment went silent.
    """

    counts: np.ndarray  # (len(FaultKind), N + 1) int64
    first: dict[FaultKind, FaultRecord] = field(default_factory=dict)
    frames: int = 0  # frames ingested
    readings: int = 0  # good frames used (pressed readings and idle keep-alives)

    @classmethod
    def zeros(cls, n: int) -> "SkinDiagnostics":
        return cls(np.zeros((NUM_KINDS, n + 1), np.int64))

    def copy(self) -> "SkinDiagnostics":
        return SkinDiagnostics(self.counts.copy(), dict(self.first), self.frames, self.readings)

    def count(self, kind: FaultKind, segment: int | None = None) -> int:
        """Count of ``kind`` in total, or for layout index ``segment`` (-1: no segment)."""
        row = self.counts[int(kind)]
        return int(row.sum() if segment is None else row[segment])

    def by_kind(self) -> dict[str, int]:
        """Non-zero totals by kind name."""
        totals = self.counts.sum(axis=1)
        return {FaultKind(k).name: int(v) for k, v in enumerate(totals) if v}

    def by_segment(self, kind: FaultKind) -> np.ndarray:
        """Counts of ``kind`` per layout index (N,), without the no-segment column."""
        return self.counts[int(kind), :-1].copy()


@dataclass
class MapperState:
    """The mapper's abstract state.  Never mutated once stored in a context, so
    copying it (Drake copies abstract state often) shares it.  The arrays of
    the contacts that :meth:`SegmentMapper.ingest` returns are read-only: the
    ``skin.contacts`` output hands out this very object (no copy per tick)."""

    contacts: SkinContacts
    diagnostics: SkinDiagnostics
    last_counter: np.ndarray  # (N,) int16 counter of each segment's last frame (-1 none)
    # (contacts, F, B): the blocks that the arrays of ``contacts`` are views of (see
    # ingest_plain_frames), for the compiled tick; None: contacts not made from blocks.
    blocks: tuple | None = field(default=None, repr=False, compare=False)

    def __copy__(self) -> "MapperState":
        return self

    def __deepcopy__(self, memo) -> "MapperState":
        return self


# --------------------------------------------------------------------------- pure math


def pressure_from_voltage(up: np.ndarray, k_press: np.ndarray, tare: np.ndarray) -> np.ndarray:
    """``p = k_press · max(0, u_p − tare)`` [N] (elementwise)."""
    return k_press * np.maximum(0.0, up - tare)


def hysteresis(active: np.ndarray, pressure: np.ndarray, on: float, off: float) -> np.ndarray:
    """Contact state after a reading: start at ``p >= on``, keep while ``p > off``."""
    return np.where(active, pressure > off, pressure >= on)


def counter_sequence(seg: np.ndarray, counter: np.ndarray, last_counter: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check rolling counters (mod 16) of frames in arrival order.

    ``seg`` (n,) segment index per frame (>= 0), ``counter`` (n,) their
    counters, ``last_counter`` (N,) each segment's previous counter (-1: none).
    Returns ``(duplicate (n,) bool, missed (n,) int, new last_counter (N,))``:
    a frame repeating its predecessor's counter is a duplicate; otherwise it
    missed ``(counter − previous − 1) mod 16`` frames.
    """
    n = len(seg)
    c = counter.astype(np.int64)
    new_last = last_counter.copy()
    if n == 0:
        return np.zeros(0, bool), np.zeros(0, np.int64), new_last
    if np.bincount(seg).max() == 1:  # the common case: one frame per segment
        prev = last_counter[seg].astype(np.int64)
        known = prev >= 0
        diff = (c - prev) % 16
        new_last[seg] = c
        return known & (diff == 0), np.where(known & (diff != 0), diff - 1, 0), new_last
    order = np.argsort(seg, kind="stable")
    s = seg[order]
    c = c[order]
    first = np.ones(n, bool)
    first[1:] = s[1:] != s[:-1]
    prev = np.empty(n, np.int64)
    prev[0] = 0
    prev[1:] = c[:-1]
    prev = np.where(first, last_counter[s], prev)
    known = prev >= 0
    diff = (c - prev) % 16
    duplicate = np.empty(n, bool)
    missed = np.empty(n, np.int64)
    duplicate[order] = known & (diff == 0)
    missed[order] = np.where(known & (diff != 0), diff - 1, 0)
    last = np.ones(n, bool)
    last[:-1] = s[:-1] != s[1:]
    new_last[s[last]] = c[last]
    return duplicate, missed, new_last


def latest_per_segment(seg: np.ndarray, mask: np.ndarray, num_segments: int
                       ) -> tuple[np.ndarray, np.ndarray]:
    """``(segments, positions)``: for each segment with a frame in ``mask``, the
    segment index and the position of its last such frame."""
    pos = np.flatnonzero(mask)
    segments = seg[pos]
    if len(pos) == 0 or np.bincount(segments, minlength=num_segments).max() == 1:
        return segments, pos  # the common case: at most one frame per segment
    latest = np.full(num_segments, -1, np.int64)
    np.maximum.at(latest, segments, pos)
    segments = np.flatnonzero(latest >= 0)
    return segments, latest[segments]


# Layout of the compiled tick's float state block F (13 N,): the contacts' float arrays
# end to end, each C-contiguous: point, normal, force (N, 3), lam_alpha (N, 2), pressure,
# stamp (N,).  Offsets in units of N.  The bool block B (3 N,) holds active, stale, fault.
_F_POINT, _F_NORMAL, _F_FORCE, _F_LAM_ALPHA, _F_PRESSURE, _F_STAMP, _F_SIZE = (
    0, 3, 6, 9, 11, 12, 13)
# Columns of the compiled tick's per-segment table: QuadInverse.table, k_press, tare,
# ContactGeometry.table.
_T_QUADS, _T_PRESS, _T_GEOMETRY = 0, 20, 22


@kernel
def ingest_plain_frames(ids, data, codes, table, settings, t, old_f, old_b, old_counter,
                        f, b, counter) -> int:
    """Steps 1–6 of one tick, compiled, for a batch of plain frames.

    ``ids``, ``data``: :meth:`SkinFrameCodec.frame_data`.  Constants:
    ``codes`` (int64) the codec's ``fields`` (7×2, flattened) then its
    ``index_table`` (:attr:`SkinFrameCodec.kernel_tables`); ``table (N, K)`` per
    segment :attr:`QuadInverse.table`, k_press, tare,
    :attr:`ContactGeometry.table`; ``settings`` on, off, outside tol, stale
    timeout, curved (1.0/0.0), then the codec's ``scaling`` (4×3, flattened).
    State: ``f (13 N,)`` the contacts' floats (see ``_F_POINT`` ...), ``b (3 N,)``
    active, stale, fault, ``counter (N,)`` the last counters; writes the new
    blocks from the old ones and returns 1 (2 if ``b`` differs from ``old_b``).

    It does what :meth:`SegmentMapper.ingest` does for such a batch when nothing
    is counted: every frame good (a segment's id, voltages in range, no fault or
    saturated bit, the counter one up from the last or the first one, one frame
    per segment, a reading INSIDE or CLAMPED) or an idle keep-alive, and no
    segment going stale.  Otherwise it returns 0 (the new blocks are then
    incomplete): the general path counts and records whatever happened.
    """
    n_seg = len(counter)
    n = len(data) // 8
    if n > n_seg:
        return 0
    fields = codes[0:14].reshape((7, 2))
    index_table = codes[14:]
    quads = table[:, _T_QUADS:_T_PRESS]
    geometry = table[:, _T_GEOMETRY:]
    scaling = settings[5:17].reshape((4, 3))
    on, off, tol, timeout = settings[0], settings[1], settings[2], settings[3]
    curved = settings[4] != 0.0
    for j in range(len(f)):  # the old state (explicit loops: faster than slice copies)
        f[j] = old_f[j]
    for j in range(len(b)):
        b[j] = old_b[j]
    for i in range(n_seg):
        counter[i] = old_counter[i]
    point, normal, force = f[0:3 * n_seg], f[3 * n_seg:6 * n_seg], f[6 * n_seg:9 * n_seg]
    lam_alpha = f[9 * n_seg:11 * n_seg]
    pressure, stamp = f[11 * n_seg:12 * n_seg], f[12 * n_seg:13 * n_seg]
    seen = np.zeros(n_seg, np.bool_)
    for k in range(n):
        i = frame_index(frame_word(ids, k), index_table)
        ok, ux, uy, up, c, flags = decode_word(frame_word(data, k), fields, scaling)
        if i < 0 or not ok or (flags & 3) != 0 or seen[i]:  # fault or saturated bit
            return 0
        seen[i] = True
        prev = old_counter[i]
        if prev >= 0 and c != ((prev + 1) & 15):  # a gap or a duplicate
            return 0
        counter[i] = c
        b[2 * n_seg + i] = False  # fault
        stamp[i] = t
        active = False
        if (flags & 4) == 0:  # pressed (not an idle keep-alive)
            lam, alpha, status = locate_point(quads, i, ux, uy, tol, True)
            if status >= 2:  # OUTSIDE or NO_PREIMAGE
                return 0
            p = up - table[i, _T_PRESS + 1]
            p = table[i, _T_PRESS] * (p if p > 0.0 else 0.0)  # k_press · max(0, u_p − tare)
            active = p > off if old_b[i] else p >= on
            if active:
                cx, cy, cz, nx, ny, nz = contact_point(geometry, i, lam, alpha, curved)
                minus_p = -p
                point[3 * i], point[3 * i + 1], point[3 * i + 2] = cx, cy, cz
                normal[3 * i], normal[3 * i + 1], normal[3 * i + 2] = nx, ny, nz
                force[3 * i], force[3 * i + 1], force[3 * i + 2] = (minus_p * nx, minus_p * ny,
                                                                   minus_p * nz)
                pressure[i] = p
                lam_alpha[2 * i], lam_alpha[2 * i + 1] = lam, alpha
        b[i] = active
        if not active:
            _zero_contact(point, normal, force, lam_alpha, pressure, i)
    changed = False
    for i in range(n_seg):  # 6. staleness
        stale = (t - stamp[i]) > timeout
        if stale and not old_b[n_seg + i]:  # going stale now: counted by the general path
            return 0
        b[n_seg + i] = stale
        if stale:
            b[i] = False
            _zero_contact(point, normal, force, lam_alpha, pressure, i)
        changed = (changed or b[i] != old_b[i] or b[n_seg + i] != old_b[n_seg + i]
                   or b[2 * n_seg + i] != old_b[2 * n_seg + i])
    return 2 if changed else 1


@kernel
def stale_unchanged(t: float, stamp: np.ndarray, timeout: float, stale: np.ndarray) -> bool:
    """Whether ``(t - stamp) > timeout`` equals ``stale`` element for element (the
    quiet tick's check: no frame and no segment going stale), one compiled loop."""
    for i in range(stamp.shape[0]):  # noqa: SIM110 (a compiled loop, not all())
        if ((t - stamp[i]) > timeout) != stale[i]:
            return False
    return True


@kernel(_nrt=False)  # no refcounting: a scalar helper, inlined
def _zero_contact(point, normal, force, lam_alpha, pressure, i):
    for d in range(3):
        point[3 * i + d] = normal[3 * i + d] = force[3 * i + d] = 0.0
    lam_alpha[2 * i] = lam_alpha[2 * i + 1] = 0.0
    pressure[i] = 0.0


def _contacts_of_blocks(f: np.ndarray, b: np.ndarray | None, old: SkinContacts
                        ) -> SkinContacts:
    """The contacts whose arrays are views of the blocks (``b`` None: active, stale
    and fault are those of ``old``)."""
    n = len(old.stamp)
    n3 = 3 * n
    point = f[:n3].reshape(n, 3)
    normal = f[n3:2 * n3].reshape(n, 3)
    force = f[2 * n3:3 * n3].reshape(n, 3)
    lam_alpha = f[3 * n3:11 * n].reshape(n, 2)
    if b is None:
        return SkinContacts(old.active, point, normal, force, f[11 * n:12 * n], lam_alpha,
                            old.stale, old.fault, f[12 * n:])
    return SkinContacts(b[:n], point, normal, force, f[11 * n:12 * n], lam_alpha, b[n:2 * n],
                        b[2 * n:], f[12 * n:])


def _blocks_of_contacts(c: SkinContacts) -> tuple:
    """``(c, F, B)``: the state blocks of ``ingest_plain_frames`` with the values of
    ``c`` (read-only), for contacts not made from blocks."""
    f = np.concatenate([c.point.ravel(), c.normal.ravel(), c.force.ravel(),
                        c.lam_alpha.ravel(), c.pressure, c.stamp]).astype(float, copy=False)
    b = np.concatenate([c.active, c.stale, c.fault]).astype(bool, copy=False)
    f.setflags(write=False)
    b.setflags(write=False)
    return c, f, b


def _copy_contacts(c: SkinContacts) -> SkinContacts:
    """``c.copy()`` (writable arrays), without the generic copy's overhead."""
    return SkinContacts(c.active.copy(), c.point.copy(), c.normal.copy(), c.force.copy(),
                        c.pressure.copy(), c.lam_alpha.copy(), c.stale.copy(), c.fault.copy(),
                        c.stamp.copy())


# --------------------------------------------------------------------------- the stage


class SegmentMapper(Stage):
    """Skin frames to per-segment contact points and forces.

    .. code-block:: text

                     ┌───────────────┐
        skin.frames  │ SegmentMapper ├─► skin.contacts (SkinContacts)
        ────────────►│ (abstract     ├─► skin.diagnostics (SkinDiagnostics)
                     │  state)       │
                     └───────────────┘

    ``SegmentMapper(layout, config)``.  State: ``mapper_state``, one
    :class:`MapperState` (an object, so the step is a periodic unrestricted
    update), replaced every ``config.period`` by :meth:`update`, which ingests
    the tick's frames (:meth:`ingest`).  The outputs are computed from the
    state only (no direct feedthrough).  See the module docstring.
    """

    name = "segment_mapper"

    def __init__(self, layout: SkinLayout, config: MapperConfig | None = None):
        self.layout = layout
        self.config = config or MapperConfig()
        self.config.validate()
        n = layout.num_segments
        if n < 1:
            raise ConfigError("the skin layout has no segments", where=layout.source)
        check_quads(layout.voltages, where=layout.source, ids=layout.ids)
        dbc = self.config.dbc_path or str(DBC_PATH)
        for i, can_id in zip(layout.ids, layout.can_ids, strict=True):
            if not 0 <= int(can_id) <= 0x7FF:
                raise ConfigError(f"CAN id {int(can_id)} is not an 11-bit id",
                                  where=layout.source, item=f"segment {i}", field="can_ids")
        if len(set(np.asarray(layout.can_ids).tolist())) != n:
            raise ConfigError(f"CAN ids are not unique: {np.asarray(layout.can_ids).tolist()}",
                              where=layout.source, field="can_ids")
        try:
            self.codec = SkinFrameCodec(dbc, can_ids=[int(i) for i in layout.can_ids])
        except ConfigError as exc:
            raise ConfigError(f"does not match the DBC: {exc}", where=layout.source,
                              field="can_ids") from exc
        self._inverse = QuadInverse(layout.voltages)
        self._geometry = ContactGeometry(layout.corners, layout.normals, layout.bulge)
        self._k_press = np.asarray(layout.k_press, float)
        self._tare = np.asarray(layout.tare, float)
        self._n = n
        # Constants of the compiled tick (ingest_plain_frames), read-only.
        index_table, fields, scaling = self.codec.kernel_tables
        self._codes = np.concatenate([fields.ravel(), index_table])
        self._table = np.concatenate([self._inverse.table, self._k_press[:, None],
                                      self._tare[:, None], self._geometry.table], axis=1)
        self._settings = np.concatenate([
            [self.config.on_threshold, self.config.off_threshold, self.config.outside_tol,
             self.config.stale_timeout, float(self._geometry.curved)], scaling.ravel()])
        for table in (self._codes, self._table, self._settings):
            table.setflags(write=False)

        self.period = self.config.period
        self.inputs = (Input(PORT_SKIN_FRAMES, model=FrameList()),)
        self.state = (Var("mapper_state", self.initial_state()),)
        self.outputs = (
            # The state's contacts themselves: replaced every tick, never mutated.
            Output(PORT_SKIN_CONTACTS, model=lambda: SkinContacts.zeros(n),
                   calc=lambda state, inputs, out: state["mapper_state"].contacts),
            Output(PORT_SKIN_DIAGNOSTICS, model=lambda: SkinDiagnostics.zeros(n),
                   calc=lambda state, inputs, out: state["mapper_state"].diagnostics.copy()),
        )

    def update(self, t, state, inputs) -> None:
        old = state["mapper_state"]
        frames = inputs[PORT_SKIN_FRAMES]
        # The common tick straight to the compiled path (ingest() would do the same).
        state["mapper_state"] = (len(frames) and self._ingest_compiled(old, frames, t)
                                 ) or self.ingest(old, frames, t)

    # ------------------------------------------------------------------ the per-tick step

    def initial_state(self) -> MapperState:
        """The state before any frame: every segment stale, nothing counted."""
        n = self._n
        contacts = SkinContacts.zeros(n)
        for array in contacts.__dict__.values():
            array.setflags(write=False)  # like every state's contacts (see MapperState)
        return MapperState(contacts, SkinDiagnostics.zeros(n), np.full(n, -1, np.int16))

    def ingest(self, state: MapperState, frames, t: float) -> MapperState:
        """The state after ingesting ``frames`` at tick time ``t`` (``state`` is not changed)."""
        old = state.contacts
        if len(frames) == 0:
            if stale_unchanged(t, old.stamp, self.config.stale_timeout, old.stale):
                return state  # nothing happened
        else:
            new_state = self._ingest_compiled(state, frames, t)
            if new_state is not None:
                return new_state
        d = self.codec.decode_batch(frames)
        new = _copy_contacts(old)
        counts = state.diagnostics.counts
        records: list[tuple[int, int, str]] = []  # first occurrences: (kind, position, detail)
        last_counter = state.last_counter
        readings = 0
        if len(d):
            last_counter, readings, counts = self._ingest(d, old, new, t, state, records)
        # 6. staleness.
        new.stale = stale = (t - new.stamp) > self.config.stale_timeout
        if np.count_nonzero(stale):
            went_stale = np.flatnonzero(stale & ~old.stale)
            if len(went_stale):
                counts = counts.copy() if counts is state.diagnostics.counts else counts
                counts[_STALE, went_stale] += 1
                # After a silence the counter says nothing about frames missed.
                last_counter = last_counter.copy()
                last_counter[went_stale] = -1
                gone = int(went_stale[0])
                records.append((_STALE, -1 - gone,
                                f"no good frame for {t - old.stamp[gone]:.4g} s"))
            new.active[stale] = False
            new.pressure[stale] = 0.0
            new.point[stale] = new.normal[stale] = new.force[stale] = new.lam_alpha[stale] = 0.0
        first = state.diagnostics.first
        if records:
            records = [r for r in records if FaultKind(r[0]) not in first]
        if records:  # kinds seen for the first time (each at most once per tick)
            first = dict(first)
            for k, pos, detail in records:
                first[FaultKind(k)] = self._record(FaultKind(k), pos, frames, d, t, detail)
        diagnostics = SkinDiagnostics(counts, first, state.diagnostics.frames + len(d),
                                      state.diagnostics.readings + readings)
        for array in new.__dict__.values():
            array.setflags(write=False)
        return MapperState(new, diagnostics, last_counter)

    def _ingest_compiled(self, state: MapperState, frames, t: float) -> MapperState | None:
        """:meth:`ingest` by the compiled :func:`ingest_plain_frames` (the common tick:
        nothing to count); None if the batch needs the general path."""
        plain = self.codec.frame_data(frames)
        if plain is None:
            return None
        old = state.contacts
        blocks = state.blocks
        if blocks is None or blocks[0] is not old:
            blocks = _blocks_of_contacts(old)
        n = self._n
        f = np.empty(_F_SIZE * n)
        b = np.empty(3 * n, bool)
        counter = np.empty(n, np.int16)
        done = ingest_plain_frames(plain[0], plain[1], self._codes, self._table, self._settings,
                                   t, blocks[1], blocks[2], state.last_counter, f, b, counter)
        if not done:
            return None
        f.setflags(write=False)  # and so every view of it (the contacts' arrays)
        if done == 1:  # active, stale, fault as they were: share them (immutable)
            contacts = _contacts_of_blocks(f, None, old)
            b = blocks[2]
        else:
            b.setflags(write=False)
            contacts = _contacts_of_blocks(f, b, old)
        diagnostics = state.diagnostics
        nf = len(plain[1]) // 8
        return MapperState(contacts, SkinDiagnostics(diagnostics.counts, diagnostics.first,
                                                     diagnostics.frames + nf,
                                                     diagnostics.readings + nf),
                           counter, (contacts, f, b))

    def _ingest(self, d, old: SkinContacts, new: SkinContacts, t: float, state: MapperState,
                records: list) -> tuple[np.ndarray, int, np.ndarray]:
        """Steps 1–5 for a non-empty batch; writes ``new``; returns
        ``(last_counter, good frames, counts)``.  (Cheap scalar checks skip the
        steps that cannot apply: this runs every tick.)"""
        n = self._n
        nf = len(d)
        kind = d.error.astype(np.int64)
        seg = d.index
        flags = d.flags
        codec_ok = not kind.any()
        flagged = bool(flags.any())
        # 2. rolling counters of the frames that carry one.
        if codec_ok:
            seq_idx = None  # every frame carries a counter and belongs to a segment
            dup, missed, last_counter = counter_sequence(seg, d.counter, state.last_counter)
        else:
            attributed = seg >= 0
            seq_idx = np.flatnonzero(_CARRIES_COUNTER[kind] & attributed)
            dup = np.zeros(nf, bool)
            missed = np.zeros(nf, np.int64)
            dup[seq_idx], missed[seq_idx], last_counter = counter_sequence(
                seg[seq_idx], d.counter[seq_idx], state.last_counter)
        any_dup = bool(dup.any())
        if any_dup:
            kind[dup] = _DUPLICATE
        # 3. sensor fault bit, then the reading's place in its quad.
        if flagged:
            kind[(kind == _OK) & ((flags & _FAULT_BIT) != 0)] = _SENSOR_FAULT
            idle = (flags & _IDLE_BIT) != 0
        else:
            idle = np.zeros(nf, bool)
        if codec_ok and not any_dup and not flagged:
            reading = np.arange(nf)
        else:
            reading = np.flatnonzero((kind == _OK) & ~idle)
        lam = np.zeros(nf)
        alpha = np.zeros(nf)
        if len(reading):
            u = np.empty((len(reading), 2))
            u[:, 0] = d.ux[reading]
            u[:, 1] = d.uy[reading]
            lam[reading], alpha[reading], status = self._inverse.locate_compiled(
                u, index=seg[reading], tol=self.config.outside_tol)
            if status.max() >= _R_OUTSIDE:
                kind[reading] = _READING_KIND[status]
        ok = kind == _OK
        saturated = ok & ((flags & _SATURATED_BIT) != 0) if flagged else None
        counts = self._count(kind, ok, seg, missed, saturated, state.diagnostics.counts, records)
        # 4. the latest non-duplicate frame of each segment wins.
        usable = (seg >= 0) if not any_dup else (seg >= 0) & ~dup
        segs, pos = latest_per_segment(seg, usable, n)
        good = ok[pos]
        new.fault[segs] = ~good
        new.stamp[segs[good]] = t
        pressed = good & ~idle[pos]
        rs, rp = segs[pressed], pos[pressed]
        off = segs[~pressed]
        if len(off):
            new.active[off] = False
            new.pressure[off] = 0.0
            new.point[off] = new.normal[off] = new.force[off] = new.lam_alpha[off] = 0.0
        if len(rs):
            self._press(old, new, rs, d.up[rp], lam[rp], alpha[rp])
        return last_counter, int(np.count_nonzero(ok)), counts

    def _press(self, old: SkinContacts, new: SkinContacts, rs: np.ndarray, up: np.ndarray,
               lam: np.ndarray, alpha: np.ndarray) -> None:
        """Step 5 for the segments ``rs`` with a pressed reading: writes ``new``."""
        p = pressure_from_voltage(up, self._k_press[rs], self._tare[rs])
        act = hysteresis(old.active[rs], p, self.config.on_threshold, self.config.off_threshold)
        c, n_hat = self._geometry.compiled(lam, alpha, index=rs)
        la = np.empty((len(rs), 2))
        la[:, 0] = lam
        la[:, 1] = alpha
        force = contact_forces(n_hat, p)
        if np.count_nonzero(act) < len(act):
            p = np.where(act, p, 0.0)
            keep = act[:, None]
            c, n_hat, force, la = (np.where(keep, x, 0.0) for x in (c, n_hat, force, la))
        new.active[rs] = act
        new.pressure[rs] = p
        new.point[rs] = c
        new.normal[rs] = n_hat
        new.force[rs] = force
        new.lam_alpha[rs] = la

    def _count(self, kind, ok, seg, missed, saturated, counts, records) -> np.ndarray:
        """``counts`` plus this batch's faults (a new array if any); notes first occurrences."""
        bad = np.flatnonzero(~ok)
        any_missed = np.count_nonzero(missed)
        any_saturated = saturated is not None and np.count_nonzero(saturated)
        if not (len(bad) or any_missed or any_saturated):
            return counts
        n = self._n
        width = n + 1
        col = np.where(seg >= 0, seg, n)
        tally = np.bincount(kind[bad] * width + col[bad], minlength=NUM_KINDS * width)
        tally = tally.reshape(NUM_KINDS, width)
        if any_missed:
            tally[_COUNTER_GAP] += np.bincount(col, weights=missed, minlength=width).astype(
                np.int64)
            at = int(np.flatnonzero(missed)[0])
            records.append((_COUNTER_GAP, at, f"{int(missed[at])} frame(s) missed"))
        if any_saturated:
            tally[_SATURATED] += np.bincount(col[saturated], minlength=width)
            records.append((_SATURATED, int(np.flatnonzero(saturated)[0]), ""))
        kinds_bad = kind[bad]
        for k in np.unique(kinds_bad):
            records.append((int(k), int(bad[np.argmax(kinds_bad == k)]), ""))
        return counts + tally

    def _record(self, kind: FaultKind, p: int, frames, d, t: float, detail: str) -> FaultRecord:
        """First-occurrence record (``p < 0``: segment ``-1 - p``, no frame); logs it."""
        if p < 0:
            record = FaultRecord(kind, t, -1 - p, int(self.layout.can_ids[-1 - p]), "", detail)
        else:
            try:
                text = repr(frames[p])
            except Exception:  # a malformed object may not even print
                text = f"<unprintable {type(frames[p]).__name__}>"
            record = FaultRecord(kind, t, int(d.index[p]), int(d.can_id[p]), text, detail)
        level = logging.INFO if kind in _INFO_KINDS else logging.WARNING
        seg = (f"segment {int(self.layout.ids[record.segment])}" if record.segment >= 0
               else "no segment")
        _logger.log(level, "skin: first %s at t=%.4f s (%s, CAN id 0x%03X)%s%s", kind.name,
                    t, seg, max(record.can_id, 0), f": {detail}" if detail else "",
                    f": {record.frame}" if record.frame else "")
        return record
