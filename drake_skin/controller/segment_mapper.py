"""The segment geometry mapper: skin CAN frames -> per-segment contacts (eqs. 1–9).

Each control tick the :class:`SegmentMapper` ingests the frames on its
``skin.frames`` input (decoded and validated by
:class:`~drake_skin.skin.frames.SkinFrameCodec`) into abstract state; its outputs
``skin.contacts`` (:class:`~drake_skin.signals.SkinContacts`) and
``skin.diagnostics`` (:class:`SkinDiagnostics`) are computed from that state.

Per tick, all segments at once (the common tick compiled, see below):

1. decode and validate every frame (:class:`~drake_skin.skin.frames.FaultKind`);
   frames of ids not in the layout are ``UNKNOWN_ID``;
2. follow each segment's frames in arrival order
   (:mod:`~drake_skin.controller.frame_sequence`):
   a frame repeating the last counter is a ``DUPLICATE`` (ignored) up to
   ``max_repeats`` in a row and ``STUCK`` beyond; a jump counts ``COUNTER_GAP``
   by the number of frames missed (not for the first frame after the segment
   went stale); a pressed frame whose data (the voltage codes and status bits)
   arrived unchanged more than ``stuck_timeout`` ago is ``STUCK``;
3. a set fault bit is a ``SENSOR_FAULT``; a reading ``(u_x, u_y)`` is located
   in its segment's voltage quad (:class:`~drake_skin.skin.segments.QuadInverse`,
   precomputed): within ``outside_tol`` it is clamped and used, beyond it is
   ``OUTSIDE_QUAD``, beyond the fold ``NO_PREIMAGE``;
4. the latest non-duplicate frame of each segment wins: a good one sets the
   segment's reading (an idle keep-alive means "not pressed"), a bad one (a
   stuck one too) marks the segment ``fault`` and takes its contact away until
   the next good frame;
5. pressure ``p = k_press·max(0, u_p − tare)``; contact with hysteresis
   (``p >= on_threshold`` starts it, ``p > off_threshold`` keeps it); the point
   and normal from :func:`~drake_skin.skin.segments.contact_points` and the force
   ``−p·n̂`` from :func:`~drake_skin.skin.segments.contact_forces`;
6. a segment without a good frame for longer than ``stale_timeout`` is
   ``stale``: inactive, zero force.  Its counter and data are kept, so a repeat
   of its last frame stays a repeat: a stuck segment is re-armed only by a frame
   that advances its counter (and, stuck by its data, changes them).

Each frame gets one kind, the first that applies in the order of steps 1–3
(``frames = readings +`` the counts of all kinds but ``COUNTER_GAP``,
``SATURATED``, ``STALE``).  A tick at a non-finite time ingests nothing: every
segment goes stale, its frames count as ``NON_FINITE`` (no segment).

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
import math
from dataclasses import dataclass, field

import numpy as np

from drake_skin.controller.config import MapperConfig
from drake_skin.controller.frame_sequence import (
    Q_RESYNC,
    frame_kinds,
    latest_per_segment,
    new_sequence,
    sequence_batch,
    sequence_step,
)
from drake_skin.controller.skin_diagnostics import NUM_KINDS, FaultRecord, SkinDiagnostics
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
    "MapperState",
    "SegmentMapper",
    "hysteresis",
    "ingest_plain_frames",
    "pressure_from_voltage",
]

_logger = logging.getLogger(__name__)



# Plain ints for the per-tick path (IntEnum attribute access is slow).
_OK = int(FaultKind.OK)
_NON_FINITE = int(FaultKind.NON_FINITE)
_OUT_OF_RANGE = int(FaultKind.OUT_OF_RANGE)
_OUTSIDE_QUAD = int(FaultKind.OUTSIDE_QUAD)
_NO_PREIMAGE = int(FaultKind.NO_PREIMAGE)
_COUNTER_GAP = int(FaultKind.COUNTER_GAP)
_DUPLICATE = int(FaultKind.DUPLICATE)
_SATURATED = int(FaultKind.SATURATED)
_STALE = int(FaultKind.STALE)
_SATURATED_BIT = int(Status.SATURATED)
_IDLE_BIT = int(Status.IDLE)
_R_OUTSIDE = int(ReadingStatus.OUTSIDE)
_R_NO_PREIMAGE = int(ReadingStatus.NO_PREIMAGE)
_INFO_KINDS = (FaultKind.SATURATED,)  # logged at INFO, the others at WARNING

# FaultKind of a reading by its ReadingStatus (INSIDE, CLAMPED: usable).
_READING_KIND = np.zeros(len(ReadingStatus), np.int64)
_READING_KIND[_R_OUTSIDE] = _OUTSIDE_QUAD
_READING_KIND[_R_NO_PREIMAGE] = _NO_PREIMAGE


@dataclass
class MapperState:
    """The mapper's abstract state.  Never mutated once stored in a context, so
    copying it (Drake copies abstract state often) shares it.  The arrays of
    the contacts that :meth:`SegmentMapper.ingest` returns are read-only: the
    ``skin.contacts`` output hands out this very object (no copy per tick)."""

    contacts: SkinContacts
    diagnostics: SkinDiagnostics
    # (4, N) int64 per segment (rows frame_sequence.Q_COUNTER ...): its last counter,
    # its repeats in a row, no gap next, the data bits of the last advancing frame.
    sequence: np.ndarray
    since: np.ndarray  # (N,) float64 tick time at which those data bits arrived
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


# Layout of the compiled tick's float state block F (13 N,): the contacts' float arrays
# end to end, each C-contiguous: point, normal, force (N, 3), lam_alpha (N, 2), pressure,
# stamp (N,).  Offsets in units of N.  The bool block B (3 N,) holds active, stale, fault.
_F_POINT, _F_NORMAL, _F_FORCE, _F_LAM_ALPHA, _F_PRESSURE, _F_STAMP, _F_SIZE = (
    0, 3, 6, 9, 11, 12, 13)
# Columns of the compiled tick's per-segment table: QuadInverse.table, k_press, tare,
# ContactGeometry.table.
_T_QUADS, _T_PRESS, _T_GEOMETRY = 0, 20, 22


@kernel
def ingest_plain_frames(ids, data, codes, table, settings, t, old_f, old_b, old_seq, old_since,
                        f, b, seq, since) -> int:
    """Steps 1–6 of one tick, compiled, for a batch of plain frames.

    ``ids``, ``data``: :meth:`SkinFrameCodec.frame_data`.  Constants:
    ``codes`` (int64) the codec's ``fields`` (7×2, flattened), its ``data_mask``,
    then its ``index_table`` (:attr:`SkinFrameCodec.kernel_tables`); ``table (N, K)``
    per segment :attr:`QuadInverse.table`, k_press, tare,
    :attr:`ContactGeometry.table`; ``settings`` on, off, outside tol, stale
    timeout, curved (1.0/0.0), stuck timeout, then the codec's ``scaling`` (4×3,
    flattened).  State: ``f (13 N,)`` the contacts' floats (see ``_F_POINT``
    ...), ``b (3 N,)`` active, stale, fault, ``seq (4, N)`` and ``since (N,)``
    (:class:`MapperState`); writes the new state from the old one and returns 1
    (2 if ``b`` differs from ``old_b``).

    It does what :meth:`SegmentMapper.ingest` does for such a batch when nothing
    is counted: every frame good (a segment's id, voltages in range, no fault or
    saturated bit, the counter advanced without a gap, not stuck, one frame per
    segment, a reading INSIDE or CLAMPED) or an idle keep-alive, and no segment
    going stale.  Otherwise it returns 0 (the new state is then incomplete): the
    general path counts and records whatever happened.
    """
    n_seg = len(since)
    n = len(data) // 8
    if n > n_seg:
        return 0
    fields = codes[0:14].reshape((7, 2))
    data_mask = codes[14]
    index_table = codes[15:]
    quads = table[:, _T_QUADS:_T_PRESS]
    geometry = table[:, _T_GEOMETRY:]
    scaling = settings[6:18].reshape((4, 3))
    on, off, tol, timeout = settings[0], settings[1], settings[2], settings[3]
    curved = settings[4] != 0.0
    stuck_timeout = settings[5]
    for j in range(len(f)):  # the old state (explicit loops: faster than slice copies)
        f[j] = old_f[j]
    for j in range(len(b)):
        b[j] = old_b[j]
    for i in range(n_seg):
        since[i] = old_since[i]
        for r in range(4):
            seq[r, i] = old_seq[r, i]
    point, normal, force = f[0:3 * n_seg], f[3 * n_seg:6 * n_seg], f[6 * n_seg:9 * n_seg]
    lam_alpha = f[9 * n_seg:11 * n_seg]
    pressure, stamp = f[11 * n_seg:12 * n_seg], f[12 * n_seg:13 * n_seg]
    seen = np.zeros(n_seg, np.bool_)
    for k in range(n):
        i = frame_index(frame_word(ids, k), index_table)
        word = frame_word(data, k)
        ok, ux, uy, up, c, flags = decode_word(word, fields, scaling)
        if i < 0 or not ok or (flags & 3) != 0 or seen[i]:  # fault or saturated bit
            return 0
        seen[i] = True
        repeats, missed, age = sequence_step(seq, since, i, c, word & data_mask, t)
        if repeats or missed or ((flags & 4) == 0 and age > stuck_timeout):
            return 0  # a repeat, a gap, or stuck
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


def _drop(c: SkinContacts, which) -> None:
    """Segments ``which`` of ``c`` inactive, with zero pressure, point, normal, force, (λ, α)."""
    c.active[which] = False
    c.pressure[which] = 0.0
    c.point[which] = c.normal[which] = c.force[which] = c.lam_alpha[which] = 0.0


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
        self._codes = np.concatenate([fields.ravel(), [self.codec.data_mask], index_table])
        self._table = np.concatenate([self._inverse.table, self._k_press[:, None],
                                      self._tare[:, None], self._geometry.table], axis=1)
        self._settings = np.concatenate([
            [self.config.on_threshold, self.config.off_threshold, self.config.outside_tol,
             self.config.stale_timeout, float(self._geometry.curved),
             self.config.stuck_timeout], scaling.ravel()])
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
        state["mapper_state"] = (isinstance(frames, list) and len(frames) and math.isfinite(t)
                                 and self._ingest_compiled(old, frames, t)
                                 ) or self.ingest(old, frames, t)

    # ------------------------------------------------------------------ the per-tick step

    def initial_state(self) -> MapperState:
        """The state before any frame: every segment stale, nothing counted."""
        n = self._n
        contacts = SkinContacts.zeros(n)
        for array in contacts.__dict__.values():
            array.setflags(write=False)  # like every state's contacts (see MapperState)
        return MapperState(contacts, SkinDiagnostics.zeros(n), *new_sequence(n))

    def ingest(self, state: MapperState, frames, t: float) -> MapperState:
        """The state after ingesting ``frames`` at tick time ``t`` (``state`` is not changed).

        ``frames``: a list of frames, any other iterable of them (materialised), or
        None (no frames).  A non-finite ``t`` ingests nothing (see the module docstring).
        """
        if frames is None:
            frames = []
        elif not isinstance(frames, list | tuple):
            try:
                frames = list(frames)
            except TypeError:
                raise TypeError(f"frames must be an iterable of can.Message or None, got "
                                f"{type(frames).__name__}") from None
        if not math.isfinite(t):
            return self._ingest_nothing(state, frames, t)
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
        seq, since = state.sequence, state.since
        readings = 0
        if len(d):
            seq, since, readings, counts = self._ingest(d, old, new, t, state, records)
        # 6. staleness.
        new.stale = stale = (t - new.stamp) > self.config.stale_timeout
        if np.count_nonzero(stale):
            went_stale = np.flatnonzero(stale & ~old.stale)
            if len(went_stale):
                counts = counts.copy() if counts is state.diagnostics.counts else counts
                counts[_STALE, went_stale] += 1
                # After a silence the counter says nothing about frames missed.
                seq = seq.copy() if seq is state.sequence else seq
                seq[Q_RESYNC, went_stale] = 1
                gone = int(went_stale[0])
                records.append((_STALE, -1 - gone,
                                f"no good frame for {t - old.stamp[gone]:.4g} s"))
            _drop(new, stale)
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
        return MapperState(new, diagnostics, seq, since)

    def _ingest_nothing(self, state: MapperState, frames: list, t: float) -> MapperState:
        """A tick at a non-finite time: every segment stale, the frames unread (NON_FINITE,
        no segment), the stamps kept (the next finite tick judges staleness by them)."""
        new = _copy_contacts(state.contacts)
        went_stale = np.flatnonzero(~state.contacts.stale)
        counts = state.diagnostics.counts.copy()
        counts[_STALE, went_stale] += 1
        counts[_NON_FINITE, self._n] += len(frames)
        seq = state.sequence.copy()
        seq[Q_RESYNC, went_stale] = 1
        new.stale[:] = True
        _drop(new, slice(None))
        first = dict(state.diagnostics.first)
        detail = f"tick time {t} is not finite: {len(frames)} frame(s) dropped, every segment stale"
        for kind, n_kind in ((FaultKind.NON_FINITE, len(frames)),
                             (FaultKind.STALE, len(went_stale))):
            if n_kind and kind not in first:
                first[kind] = self._log(FaultRecord(kind, t, -1, -1, "", detail))
        for array in new.__dict__.values():
            array.setflags(write=False)
        return MapperState(new, SkinDiagnostics(counts, first, state.diagnostics.frames
                                                + len(frames), state.diagnostics.readings),
                           seq, state.since)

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
        seq = np.empty((4, n), np.int64)
        since = np.empty(n)
        done = ingest_plain_frames(plain[0], plain[1], self._codes, self._table, self._settings,
                                   t, blocks[1], blocks[2], state.sequence, state.since,
                                   f, b, seq, since)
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
                           seq, since, (contacts, f, b))

    def _ingest(self, d, old: SkinContacts, new: SkinContacts, t: float, state: MapperState,
                records: list) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
        """Steps 1–5 for a non-empty batch; writes ``new``; returns
        ``(sequence, since, good frames, counts)``."""
        n = self._n
        cfg = self.config
        seg = d.index
        flags = d.flags
        # 2. counters and data, in arrival order; 3. the fault bit.
        seq, since = state.sequence.copy(), state.since.copy()
        repeats, missed, age = sequence_batch(d, self.codec.data_mask, seq, since, t)
        kind = frame_kinds(d, repeats, age, cfg.max_repeats, cfg.stuck_timeout)
        # 3. the reading's place in its quad.
        idle = (flags & _IDLE_BIT) != 0
        reading = np.flatnonzero((kind == _OK) & ~idle)
        lam = np.zeros(len(d))
        alpha = np.zeros(len(d))
        if len(reading):
            u = np.empty((len(reading), 2))
            u[:, 0] = d.ux[reading]
            u[:, 1] = d.uy[reading]
            lam[reading], alpha[reading], status = self._inverse.locate_compiled(
                u, index=seg[reading], tol=cfg.outside_tol)
            if status.max() >= _R_OUTSIDE:
                kind[reading] = _READING_KIND[status]
        ok = kind == _OK
        saturated = ok & ((flags & _SATURATED_BIT) != 0)
        counts = self._count(kind, ok, seg, missed, saturated, state.diagnostics.counts, records)
        # 4. the latest non-duplicate frame of each segment wins.
        segs, pos = latest_per_segment(seg, (seg >= 0) & (kind != _DUPLICATE), n)
        good = ok[pos]
        new.fault[segs] = ~good
        new.stamp[segs[good]] = t
        pressed = good & ~idle[pos]
        rs, rp = segs[pressed], pos[pressed]
        off = segs[~pressed]
        if len(off):
            _drop(new, off)
        if len(rs):
            self._press(old, new, rs, d.up[rp], lam[rp], alpha[rp])
        return seq, since, int(np.count_nonzero(ok)), counts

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
        any_saturated = np.count_nonzero(saturated)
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
        return self._log(record)

    def _log(self, record: FaultRecord) -> FaultRecord:
        """Logs a first-occurrence record; returns it."""
        kind, t, detail = record.kind, record.time, record.detail
        level = logging.INFO if kind in _INFO_KINDS else logging.WARNING
        seg = (f"segment {int(self.layout.ids[record.segment])}" if record.segment >= 0
               else "no segment")
        _logger.log(level, "skin: first %s at t=%.4f s (%s, CAN id 0x%03X)%s%s", kind.name,
                    t, seg, max(record.can_id, 0), f": {detail}" if detail else "",
                    f": {record.frame}" if record.frame else "")
        return record
