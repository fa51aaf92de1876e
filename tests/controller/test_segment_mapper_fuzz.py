"""A property test of drake_skin.controller.segment_mapper over random frame streams.

Three good segments send good frames (presses whose readings move, idle
keep-alives, presses below the contact threshold, counter gaps, two frames in a
tick); three bad segments and the bus send garbage: random bytes, wrong
lengths, unknown and extended ids, float ids, error / remote / FD frames,
objects that are no frames, fault bits, out-of-range codes, non-finite
timestamps, repeated frames, counter gaps, readings outside their quad, frozen
data behind a running counter; all interleaved in random order, with ticks of
random length (so segments go stale) and now and then a tick at a NaN time.

For every stream: nothing raises; the good segments' contacts are bit-identical
to a run of their frames alone; the compiled tick and the general path agree;
and the diagnostics' counts, frames and readings equal those of
:func:`_expected`, a frame-by-frame model of the documented rules
(``docs/can_protocol.md``) written here without the mapper's code.
"""

from __future__ import annotations

import math
import random
from dataclasses import fields

import can
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from drake_skin.controller.config import MapperConfig
from drake_skin.controller.segment_mapper import SegmentMapper
from drake_skin.signals import SkinContacts
from drake_skin.skin.frames import VOLTS_PER_LSB, FaultKind
from drake_skin.skin.layout import SkinLayout

N = 6
GOOD, BAD = (0, 1, 2), (3, 4, 5)
CAN_IDS = tuple(range(0x101, 0x101 + N))
GOOD_IDS = tuple(CAN_IDS[i] for i in GOOD)
BAD_IDS = tuple(CAN_IDS[i] for i in BAD)
UNKNOWN_IDS = (0x000, 0x100, 0x1FF, 0x7FF)
CONFIG = MapperConfig(stale_timeout=0.1, stuck_timeout=0.05, max_repeats=1)
#: The bits of a frame that are its data: u_x, u_y, u_p (bits 0-47), fault, saturated,
#: idle (bits 52-54); not the counter (48-51) nor the reserved bits (55-63).
DATA_BITS = (1 << 48) - 1 | 0b111 << 52
FAULT, SATURATED, IDLE = 1 << 52, 1 << 53, 1 << 54
SQUARE = [(0.5, 0.5), (0.5, 4.5), (4.5, 4.5), (4.5, 0.5)]  # lambda = (u_x - 0.5) / 4


def _layout() -> SkinLayout:
    flat = np.array([(0, 0, 0), (0, 0.04, 0), (0.04, 0.04, 0), (0.04, 0, 0)], float)
    return SkinLayout(
        ids=np.arange(1, N + 1), can_ids=np.array(CAN_IDS),
        links=("link_a",) * N, geometry_names=tuple(f"seg{i}" for i in range(N)),
        corners=np.array([flat + (0.05 * i, 0, 0) for i in range(N)]),
        normals=np.array([[(0.0, 0.0, 1.0)] * 4] * N), bulge=np.zeros((N, 2)),
        voltages=np.array([SQUARE] * N, float), k_press=np.full(N, 10.0), tare=np.zeros(N),
        source="fuzz.yaml")


LAYOUT = _layout()


def _message(can_id, data: bytes, **kwargs) -> can.Message:
    return can.Message(arbitration_id=can_id, is_extended_id=kwargs.pop("ext", False),
                       data=data, **kwargs)


def _word(ux: int, uy: int, up: int, counter: int, bits: int = 0) -> bytes:
    return (ux | uy << 16 | up << 32 | (counter & 15) << 48 | bits).to_bytes(8, "little")


# --------------------------------------------------------------------------- the streams

good_action = st.sampled_from(["-", "-", "press", "press", "press", "idle", "low", "gap",
                               "twice"])
garbage_item = st.one_of(
    st.tuples(st.just("bytes"), st.sampled_from(BAD_IDS + UNKNOWN_IDS),
              st.binary(max_size=12)),
    st.tuples(st.just("length"), st.sampled_from(BAD_IDS), st.integers(0, 12).filter(
        lambda n: n != 8)),
    st.tuples(st.sampled_from(["fault", "repeat", "frozen", "outside", "saturated", "idle",
                               "fine", "nan_ts"]), st.sampled_from(BAD)),
    st.tuples(st.just("range"), st.sampled_from(BAD), st.integers(4096, 65535)),
    st.tuples(st.just("gap"), st.sampled_from(BAD), st.integers(1, 14)),
    st.tuples(st.sampled_from(["float_id", "error", "extended"]), st.sampled_from(CAN_IDS)),
    st.tuples(st.sampled_from(["remote", "fd"]), st.sampled_from(BAD_IDS + UNKNOWN_IDS)),
    st.tuples(st.just("object"), st.sampled_from([None, "a frame", 7, b"\x01\x02"])),
)
tick_plan = st.tuples(
    st.sampled_from([0.001, 0.001, 0.001, 0.004, 0.02, 0.06, 0.15]),  # time since the last
    st.sampled_from([False] * 19 + [True]),  # a tick at a NaN time
    st.tuples(good_action, good_action, good_action),
    st.lists(garbage_item, max_size=4),
    st.randoms(use_true_random=False),  # the arrival order
    st.tuples(st.booleans(), st.booleans(), st.booleans()),  # the bad segments' habits act
)
#: What each bad segment does on the ticks its habit acts, besides the garbage items.
habits = st.tuples(*[st.sampled_from(["none", "repeat", "frozen", "fine"])] * len(BAD))
streams = st.tuples(habits, st.lists(tick_plan, min_size=1, max_size=90))


class _Streams:
    """Builds the frames of a plan: per-segment counters, the last frame of each bad
    segment (to repeat), and a frame number that moves the good segments' readings."""

    def __init__(self):
        self.counter = [0] * N
        self.sent = [0] * N
        self.last: dict[int, can.Message] = {}

    def _next(self, i: int, skip: int = 0) -> int:
        self.counter[i] = (self.counter[i] + skip) % 16
        c = self.counter[i]
        self.counter[i] = (c + 1) % 16
        self.sent[i] += 1
        return c

    def good(self, i: int, action: str) -> list[can.Message]:
        if action == "-":
            return []
        if action == "twice":
            return self.good(i, "press") + self.good(i, "press")
        n = self.sent[i]
        ux, uy = 800 + (37 * n) % 2400, 800 + (53 * n) % 2400  # inside the quad, moving
        up = 300 + (11 * n) % 3000 if action != "low" else 5 + n % 5  # 0.04 N: below on
        c = self._next(i, skip=2 if action == "gap" else 0)
        bits = IDLE if action == "idle" else 0
        return [_message(CAN_IDS[i], _word(ux, uy, up, c, bits), timestamp=0.0)]

    def garbage(self, item) -> list:
        kind, target = item[0], item[1]
        if kind == "bytes":
            return [_message(target, item[2])]
        if kind == "length":
            return [_message(target, bytes(item[2]))]
        if kind in ("float_id", "error", "extended", "remote", "fd"):
            data = _word(2000, 2000, 1000, 0)
            return [{"float_id": lambda: _message(float(target), data),
                     "error": lambda: can.Message(arbitration_id=target, is_error_frame=True,
                                                  data=data),
                     "extended": lambda: _message(target, data, ext=True),
                     "remote": lambda: can.Message(arbitration_id=target, is_extended_id=False,
                                                   is_remote_frame=True, dlc=8),
                     "fd": lambda: can.Message(arbitration_id=target, is_extended_id=False,
                                               is_fd=True, data=data)}[kind]()]
        if kind == "object":
            return [target]
        i = target
        if kind == "repeat":
            return [self.last[i]] if i in self.last else []
        codes = {"outside": (4000, 200, 1500), "frozen": (1234, 2345, 1111)}.get(
            kind, (2000 + self.sent[i] % 7, 2000, 1000 + self.sent[i] % 5))
        bits = {"fault": FAULT, "saturated": SATURATED, "idle": IDLE}.get(kind, 0)
        c = self._next(i, skip=item[2] if kind == "gap" else 0)
        msg = _message(CAN_IDS[i], _word(*codes, c, bits),
                       timestamp=math.nan if kind == "nan_ts" else 0.0)
        if kind == "range":
            msg.data[2:4] = item[2].to_bytes(2, "little")
        self.last[i] = msg
        return [msg]


def _build(habit, plan) -> tuple[list[float], list[list], list[list]]:
    """Tick times, each tick's frames (good and garbage interleaved), its good frames."""
    streams = _Streams()
    times, mixed, good_only = [], [], []
    t = 0.0
    for dt, nan_tick, actions, garbage, order, acts in plan:
        t += dt
        good = [m for i, a in zip(GOOD, actions, strict=True) for m in streams.good(i, a)]
        garbage = [*garbage, *((h, i) for i, h, act in zip(BAD, habit, acts, strict=True)
                               if act and h != "none")]
        frames = good + [m for item in garbage for m in streams.garbage(item)]
        keys = [order.random() for _ in frames]
        rank = sorted(range(len(frames)), key=lambda k: (keys[k], k))
        frames = [frames[k] for k in rank]
        times.append(math.nan if nan_tick else t)
        mixed.append(frames)
        good_only.append([m for m in frames if any(m is g for g in good)])
    return times, mixed, good_only


# --------------------------------------------------------------------------- the model


def _codec_kind(item) -> tuple[FaultKind, int]:
    """The documented codec checks, in order: (kind, layout index or -1)."""
    try:
        ident, data, dlc, ts = item.arbitration_id, bytes(item.data), item.dlc, item.timestamp
        flags = (item.is_error_frame, item.is_remote_frame, item.is_fd, item.is_extended_id)
    except Exception:
        return FaultKind.MALFORMED, -1
    if not isinstance(ident, int):
        return FaultKind.MALFORMED, -1
    error, remote, fd, extended = flags
    index = CAN_IDS.index(ident) if ident in CAN_IDS and not extended else -1
    if error:
        return FaultKind.ERROR_FRAME, -1
    if remote:
        return FaultKind.REMOTE_FRAME, index
    if fd:
        return FaultKind.FD_FRAME, index
    if extended:
        return FaultKind.EXTENDED_ID, -1
    if index < 0:
        return FaultKind.UNKNOWN_ID, -1
    if dlc != 8 or len(data) != 8:
        return FaultKind.WRONG_LENGTH, index
    if not math.isfinite(ts):
        return FaultKind.NON_FINITE, index
    codes = [int.from_bytes(data[j:j + 2], "little") for j in (0, 2, 4)]
    return (FaultKind.OUT_OF_RANGE if max(codes) > 4095 else FaultKind.OK), index


def _outside(word: int) -> bool:
    tol = CONFIG.outside_tol
    lam = ((word & 0xFFFF) * VOLTS_PER_LSB - 0.5) / 4.0
    alpha = ((word >> 16 & 0xFFFF) * VOLTS_PER_LSB - 0.5) / 4.0
    return not (-tol <= lam <= 1 + tol and -tol <= alpha <= 1 + tol)


def _expected(times, ticks) -> tuple[np.ndarray, int, int]:
    """(counts (kinds, N + 1), frames, readings) by the rules, frame by frame."""
    counts = np.zeros((len(FaultKind), N + 1), np.int64)
    last = [None] * N  # counter of the last frame that carries one
    repeats, resync = [0] * N, [False] * N
    data, since = [None] * N, [-math.inf] * N
    stamp, stale = [-math.inf] * N, [True] * N
    frames = readings = 0
    for t, batch in zip(times, ticks, strict=True):
        frames += len(batch)
        if not math.isfinite(t):  # nothing read, every segment stale
            counts[FaultKind.NON_FINITE, N] += len(batch)
            for i in range(N):
                if not stale[i]:
                    counts[FaultKind.STALE, i] += 1
                    resync[i] = stale[i] = True
            continue
        latest: dict[int, FaultKind] = {}
        for item in batch:
            kind, i = _codec_kind(item)
            repeat, age = 0, 0.0
            if i >= 0 and kind in (FaultKind.OK, FaultKind.NON_FINITE, FaultKind.OUT_OF_RANGE):
                word = int.from_bytes(bytes(item.data), "little")
                c = word >> 48 & 15
                if last[i] is not None and c == last[i]:
                    repeats[i] += 1
                    repeat = repeats[i]
                else:
                    if last[i] is not None and not resync[i]:
                        counts[FaultKind.COUNTER_GAP, i] += (c - last[i] - 1) % 16
                    last[i], repeats[i], resync[i] = c, 0, False
                    if word & DATA_BITS != data[i]:
                        data[i], since[i] = word & DATA_BITS, t
                    age = t - since[i]
            if kind == FaultKind.OK:
                if repeat:
                    kind = FaultKind.DUPLICATE if repeat <= CONFIG.max_repeats else FaultKind.STUCK
                elif word & FAULT:
                    kind = FaultKind.SENSOR_FAULT
                elif word & IDLE:
                    pass
                elif age > CONFIG.stuck_timeout:
                    kind = FaultKind.STUCK
                elif _outside(word):
                    kind = FaultKind.OUTSIDE_QUAD
            column = i if i >= 0 else N
            if kind == FaultKind.OK:
                readings += 1
                counts[FaultKind.SATURATED, column] += bool(word & SATURATED)
            else:
                counts[kind, column] += 1
            if i >= 0 and kind != FaultKind.DUPLICATE:
                latest[i] = kind
        for i, kind in latest.items():
            if kind == FaultKind.OK:
                stamp[i] = t
        for i in range(N):
            now = t - stamp[i] > CONFIG.stale_timeout
            if now and not stale[i]:
                counts[FaultKind.STALE, i] += 1
                resync[i] = True
            stale[i] = now
    return counts, frames, readings


# --------------------------------------------------------------------------- the property


def _run(mapper: SegmentMapper, times, ticks) -> list:
    state = mapper.initial_state()
    states = []
    for t, frames in zip(times, ticks, strict=True):
        state = mapper.ingest(state, frames, t)
        states.append(state)
    return states


def _general_only() -> SegmentMapper:
    mapper = SegmentMapper(LAYOUT, CONFIG)
    mapper._ingest_compiled = lambda *args: None
    return mapper


MAPPER, GENERAL = SegmentMapper(LAYOUT, CONFIG), _general_only()
assert MAPPER.codec.data_mask == DATA_BITS  # the model's premise


@settings(max_examples=150, deadline=None, derandomize=True, database=None)
@given(streams)
def test_random_frame_streams_keep_good_segments_and_count_exactly(stream):
    times, mixed, good_only = _build(*stream)
    got = _run(MAPPER, times, mixed)
    alone = _run(MAPPER, times, good_only)
    general = _run(GENERAL, times, mixed)
    good = list(GOOD)
    for k, (a, b, g) in enumerate(zip(got, alone, general, strict=True)):
        for f in fields(SkinContacts):
            x = getattr(a.contacts, f.name)
            assert np.array_equal(x[good], getattr(b.contacts, f.name)[good]), (k, f.name)
            assert np.array_equal(x, getattr(g.contacts, f.name)), (k, f.name)
        assert np.array_equal(a.diagnostics.counts, g.diagnostics.counts), k
        assert np.array_equal(a.sequence, g.sequence) and np.array_equal(a.since, g.since)
    counts, frames, readings = _expected(times, mixed)
    diagnostics = got[-1].diagnostics
    kinds = {FaultKind(k).name: int(v) for k, v in enumerate(counts.sum(axis=1)) if v}
    assert diagnostics.by_kind() == kinds
    assert np.array_equal(diagnostics.counts, counts)
    assert (diagnostics.frames, diagnostics.readings) == (frames, readings)
    per_frame = [k for k in FaultKind if k not in (FaultKind.OK, FaultKind.COUNTER_GAP,
                                                   FaultKind.SATURATED, FaultKind.STALE)]
    assert frames == readings + sum(diagnostics.count(k) for k in per_frame)
    assert set(diagnostics.first) == {FaultKind[name] for name in kinds}


def test_the_streams_reach_every_kind_of_trouble():
    """The strategy's premise: the streams above hit each rule (checked on a fixed plan
    that uses every action once, so a change of the builder cannot hide one)."""
    items = [("bytes", 0x104, b"\xff" * 8), ("bytes", 0x1FF, bytes(8)), ("length", 0x104, 3),
             ("fault", 3), ("repeat", 3), ("repeat", 3), ("outside", 4), ("saturated", 4),
             ("idle", 4), ("fine", 4),
             ("nan_ts", 5), ("range", 5, 5000), ("gap", 5, 3), ("float_id", 0x101),
             ("error", 0x101), ("extended", 0x101), ("remote", 0x1FF), ("fd", 0x105),
             ("object", None)]
    quiet = (False, False, False)
    plan = [(0.001, False, ("press", "idle", "twice"), items, random.Random(1), quiet)]
    plan += [(0.01, False, ("press", "gap", "low"), [], random.Random(k), (True, False, True))
             for k in range(10)]
    plan += [(0.15, False, ("-", "-", "-"), [], random.Random(0), quiet),
             (0.001, True, ("press", "-", "-"), [], random.Random(0), quiet)]
    stream = (("frozen", "none", "repeat"), plan)
    times, mixed, _ = _build(*stream)
    counts, _, _ = _expected(times, mixed)
    assert {FaultKind(k) for k in np.flatnonzero(counts.sum(axis=1))} == set(FaultKind) - {
        FaultKind.OK, FaultKind.NO_PREIMAGE}
    test_random_frame_streams_keep_good_segments_and_count_exactly.hypothesis.inner_test(stream)
