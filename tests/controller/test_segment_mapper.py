"""Tests of drake_skin.controller.segment_mapper on a synthetic 4-segment layout."""

from __future__ import annotations

import logging
import math
from dataclasses import fields, replace

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_skin.bus.sources import FrameSource
from drake_skin.controller.config import MapperConfig
from drake_skin.controller.frame_sequence import latest_per_segment, sequence_frames
from drake_skin.controller.segment_mapper import (
    SegmentMapper,
    hysteresis,
    pressure_from_voltage,
)
from drake_skin.controller.skin_diagnostics import SkinDiagnostics
from drake_skin.controller.stage import StageSystem
from drake_skin.errors import CalibrationError, ConfigError
from drake_skin.signals import PORT_SKIN_FRAMES, SkinContacts
from drake_skin.skin.frames import VOLTS_PER_LSB, FaultKind, Status
from drake_skin.skin.layout import SkinLayout
from drake_skin.skin.segments import ReadingStatus, bilinear, locate

LSB = VOLTS_PER_LSB
SQUARE = [(0.5, 0.5), (0.5, 4.5), (4.5, 4.5), (4.5, 0.5)]
TRAPEZOID = [(1.0, 0.5), (0.5, 4.5), (4.5, 4.5), (4.0, 0.5)]
SKEW = [(0.5, 0.5), (1.5, 4.5), (4.5, 3.0), (3.0, 1.0)]  # generic; has a fold outside
FLAT_XY = [(0, 0, 0), (0, 0.04, 0), (0.04, 0.04, 0), (0.04, 0, 0)]  # 4 cm, normal +z
FLAT_XZ = [(0, 0, 0), (0, 0, 0.04), (0.04, 0, 0.04), (0.04, 0, 0)]  # normal -y


def make_layout() -> SkinLayout:
    """4 segments: square, trapezoid, square with a bulge, skew quad."""
    corners = np.array([FLAT_XY, np.add(FLAT_XY, (0.05, 0, 0)), FLAT_XZ, FLAT_XZ], float)
    up, minus_y = (0.0, 0.0, 1.0), (0.0, -1.0, 0.0)
    normals = np.array([[up] * 4, [up] * 4, [minus_y] * 4, [minus_y] * 4], float)
    return SkinLayout(
        ids=np.array([1, 2, 3, 4]), can_ids=np.array([0x101, 0x102, 0x103, 0x104]),
        links=("link_a", "link_a", "link_b", "link_b"),
        geometry_names=("seg1", "seg2", "seg3", "seg4"),
        corners=corners, normals=normals,
        bulge=np.array([[0, 0], [0, 0], [0, 0.004], [0, 0]], float),
        voltages=np.array([SQUARE, TRAPEZOID, SQUARE, SKEW], float),
        k_press=np.array([10.0, 20.0, 10.0, 10.0]), tare=np.array([0.2, 0.0, 0.0, 0.0]),
        source="synthetic.yaml")


LAYOUT = make_layout()
CONFIG = MapperConfig(on_threshold=0.5, off_threshold=0.25)


@pytest.fixture
def mapper() -> SegmentMapper:
    return SegmentMapper(LAYOUT, CONFIG)


def code(v: float) -> float:
    """The voltage of the 12-bit code nearest v (decodes exactly)."""
    return round(v / LSB) * LSB


def frame(m: SegmentMapper, seg: int, ux: float, uy: float, up: float, counter: int,
          status: int = 0) -> can.Message:
    return m.codec.encode(int(LAYOUT.can_ids[seg]), ux, uy, up, counter % 16, status)


def run(m: SegmentMapper, ticks: dict[int, list], num_ticks: int, dt: float = 0.001):
    """Feed ``ticks[k]`` at tick k; return the states after each tick."""
    state = m.initial_state()
    states = []
    for k in range(num_ticks):
        state = m.ingest(state, ticks.get(k, []), k * dt)
        states.append(state)
    return states


# --------------------------------------------------------------------------- pure functions


def test_pressure_and_hysteresis_functions():
    assert pressure_from_voltage(np.array([1.2, 0.1]), np.array([10.0, 10.0]),
                                 np.array([0.2, 0.2])).tolist() == pytest.approx([10.0, 0.0])
    active = np.array([False, False, True, True, True])
    p = np.array([0.49, 0.5, 0.26, 0.25, 0.0])
    assert hysteresis(active, p, 0.5, 0.25).tolist() == [False, True, True, False, False]


def _sequence(seg, counter, data, t, seq, since):
    n = len(seg)
    out = np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n)
    sequence_frames(np.asarray(seg, np.int64), np.asarray(counter, np.int64),
                    np.asarray(data, np.int64), t, seq, since, *out)
    return [a.tolist() for a in out]


def test_sequence_frames_counts_gaps_repeats_and_data_age_in_arrival_order():
    # Rows: counter, repeats, resync, data; segment 2 went stale (resync) after counter 3.
    seq = np.array([[-1, 14, 3], [0, 0, 0], [0, 0, 1], [-1, 7, 8]], np.int64)
    since = np.array([-np.inf, 0.5, 0.2])
    seg = [1, 0, 1, 1, -1, 2, 1, 2, 2]
    counter = [15, 7, 2, 2, 9, 3, 3, 9, 11]
    data = [7, 5, 7, 7, 0, 8, 6, 8, 8]
    repeats, missed, age = _sequence(seg, counter, data, 1.0, seq, since)
    # seg 1: 14 -> 15 ok (data 7 since 0.5), -> 2 missed 2 (0, 1), -> 2 repeat, -> 3 new
    # data; seg 0 first; seg 2 repeats 3, then 9 after its silence counts no gap, 11 does.
    assert repeats == [0, 0, 0, 1, 0, 1, 0, 0, 0]
    assert missed == [0, 0, 2, 0, 0, 0, 0, 0, 1]
    assert age == [0.5, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.8, 0.8]
    assert seq.tolist() == [[7, 3, 11], [0, 0, 0], [0, 0, 0], [5, 6, 8]]
    assert since.tolist() == [1.0, 1.0, 0.2]
    # Repeats in a row accumulate over calls; an advance resets them.
    for k in range(3):
        assert _sequence([0], [7], [5], 1.1, seq, since)[0] == [k + 1]
    assert _sequence([0], [8], [5], 1.2, seq, since) == [[0], [0], [pytest.approx(0.2)]]


def test_latest_per_segment():
    seg = np.array([2, 0, 2, 1, 0])
    segs, pos = latest_per_segment(seg, np.array([True, True, True, True, False]), 3)
    assert dict(zip(segs.tolist(), pos.tolist(), strict=True)) == {0: 1, 1: 3, 2: 2}
    segs, pos = latest_per_segment(seg[:2], np.array([True, True]), 3)
    assert dict(zip(segs.tolist(), pos.tolist(), strict=True)) == {2: 0, 0: 1}


# --------------------------------------------------------------------------- geometry


def test_contact_point_and_force_on_a_square_patch(mapper):
    ux, uy, up = 1228 * LSB, 3276 * LSB, 1802 * LSB  # about 1.5, 4.0, 2.2 V
    s = mapper.ingest(mapper.initial_state(), [frame(mapper, 0, ux, uy, up, 0)], 0.001)
    c = s.contacts
    lam, alpha = (ux - 0.5) / 4.0, (uy - 0.5) / 4.0  # the square's inverse by hand
    p = 10.0 * (up - 0.2)
    assert c.active.tolist() == [True, False, False, False]
    assert c.point[0] == pytest.approx([0.04 * lam, 0.04 * alpha, 0.0], abs=1e-15)
    assert c.point[0] == pytest.approx([0.0099939, 0.035, 0.0], abs=1e-7)
    assert c.normal[0].tolist() == [0.0, 0.0, 1.0]
    assert c.pressure[0] == pytest.approx(p, rel=1e-15) and p == pytest.approx(20.0024, abs=1e-4)
    assert c.force[0] == pytest.approx([0.0, 0.0, -p], rel=1e-15)
    assert c.lam_alpha[0] == pytest.approx([lam, alpha], abs=1e-14)
    assert c.stamp[0] == 0.001 and not c.stale[0] and not c.fault[0]
    assert c.stale[1:].all() and np.all(c.stamp[1:] == -np.inf)
    assert np.all(c.point[1:] == 0.0) and np.all(c.force[1:] == 0.0)


def test_contact_point_on_a_trapezoid_patch(mapper):
    v = np.array(TRAPEZOID)
    u = bilinear(v, 0.3, 0.6)
    ux, uy = code(u[0]), code(u[1])
    s = mapper.ingest(mapper.initial_state(), [frame(mapper, 1, ux, uy, 1.0, 0)], 0.001)
    c = s.contacts
    lam, alpha = c.lam_alpha[1]
    assert bilinear(v, lam, alpha) == pytest.approx([ux, uy], abs=1e-12)  # it inverts eq. 1
    assert (lam, alpha) == pytest.approx((0.3, 0.6), abs=5e-4)  # up to the ADC quantization
    assert c.point[1] == pytest.approx(bilinear(LAYOUT.corners[1], lam, alpha), abs=1e-15)
    assert c.point[1] == pytest.approx([0.05 + 0.012, 0.024, 0.0], abs=2e-5)
    p = 20.0 * code(1.0)
    assert c.force[1] == pytest.approx([0.0, 0.0, -p], rel=1e-15)


def test_bulged_patch_and_outward_normal_give_the_force_direction(mapper):
    s = mapper.ingest(mapper.initial_state(), [frame(mapper, 2, 2.5, 2.5, 1.0, 0)], 0.001)
    c = s.contacts
    lam, alpha = c.lam_alpha[2]
    assert (lam, alpha) == pytest.approx((0.5, 0.5), abs=2e-4)
    # Mid-span of a patch bulged 4 mm along alpha: 4 mm out along the outward normal -y.
    assert c.point[2] == pytest.approx([0.02, -0.004, 0.02], abs=2e-5)
    assert c.normal[2] == pytest.approx([0.0, -1.0, 0.0], abs=1e-3)
    assert c.force[2] == pytest.approx(-c.pressure[2] * c.normal[2], abs=1e-15)
    assert c.force[2][1] > 0.0  # pushes the link towards +y, into it


def test_tare_and_hysteresis_through_frames(mapper):
    codes = [188, 213, 188, 180, 197, 100]  # p = 10 (code LSB - 0.2) ~ 0.30, 0.60, 0.30, 0.20,
    #                                          0.41, and below the tare (-> 0)
    ticks = {10 * k: [frame(mapper, 0, 2.5, 2.5, cd * LSB, k)] for k, cd in enumerate(codes)}
    states = run(mapper, ticks, 10 * len(codes))
    got = [(bool(states[10 * k].contacts.active[0]), states[10 * k].contacts.pressure[0])
           for k in range(len(codes))]
    p = [10.0 * (cd * LSB - 0.2) for cd in codes]
    assert [a for a, _ in got] == [False, True, True, False, False, False]
    assert [q for _, q in got] == [0.0, p[1], p[2], 0.0, 0.0, 0.0]
    assert p[1] == pytest.approx(0.6007, abs=1e-4) and p[2] == pytest.approx(0.2955, abs=1e-4)
    # The reading is held between frames.
    assert states[15].contacts.pressure[0] == p[1] and states[15].contacts.active[0]


def test_latest_frame_of_a_tick_wins(mapper):
    frames = [frame(mapper, 0, 1.0, 1.0, 1.0, 0), frame(mapper, 0, 4.0, 4.0, 2.0, 1)]
    s = mapper.ingest(mapper.initial_state(), frames, 0.001)
    assert s.contacts.lam_alpha[0] == pytest.approx([code(4.0) / 4 - 0.125] * 2, abs=1e-14)
    assert s.contacts.pressure[0] == pytest.approx(10.0 * (code(2.0) - 0.2))
    assert s.diagnostics.readings == 2 and not s.diagnostics.counts.any()


def test_readings_slightly_outside_are_clamped_far_outside_rejected(mapper):
    near = frame(mapper, 0, 4.6, 2.5, 1.0, 0)  # 2.5 % beyond the edge lambda = 1
    far = frame(mapper, 0, 4.9, 2.5, 1.0, 1)  # 11 % beyond
    s = mapper.ingest(mapper.initial_state(), [near], 0.001)
    assert s.contacts.active[0] and s.contacts.lam_alpha[0][0] == 1.0
    assert s.contacts.point[0][0] == pytest.approx(0.04)
    s = mapper.ingest(s, [far], 0.002)
    assert not s.contacts.active[0] and s.contacts.fault[0]
    assert np.all(s.contacts.force[0] == 0.0) and s.contacts.stamp[0] == 0.001
    assert s.diagnostics.count(FaultKind.OUTSIDE_QUAD, 0) == 1


def test_idle_keep_alives_keep_a_segment_fresh_and_inactive(mapper):
    # Idle frames carry whatever the floating channels read: no quad check.
    ticks = {k: [frame(mapper, 0, 0.0, 5.0, 0.0, k // 100, Status.IDLE)] for k in (0, 100, 200)}
    ticks[0].append(frame(mapper, 1, 2.5, 2.5, 1.0, 0))  # segment 1: one frame, then silence
    states = run(mapper, ticks, 300)
    s = states[-1]
    assert not s.contacts.stale[0] and not s.contacts.active[0] and not s.contacts.fault[0]
    assert s.contacts.stamp[0] == 0.2
    assert not s.diagnostics.counts[:, 0].any()
    # Segment 1: fresh and active up to 250 ms after its frame, then stale and zero.
    assert states[250].contacts.active[1] and not states[250].contacts.stale[1]
    assert states[251].contacts.stale[1] and not states[251].contacts.active[1]
    assert np.all(states[251].contacts.force[1] == 0.0)
    assert states[251].contacts.pressure[1] == 0.0 and states[251].contacts.stamp[1] == 0.0
    assert s.diagnostics.count(FaultKind.STALE, 1) == 1 and s.diagnostics.count(
        FaultKind.STALE) == 1


def test_a_stale_segment_comes_back_without_a_counter_gap(mapper):
    ticks = {0: [frame(mapper, 0, 2.5, 2.5, 1.0, 3)], 400: [frame(mapper, 0, 2.5, 2.5, 1.0, 9)]}
    s = run(mapper, ticks, 401)[-1]
    assert s.contacts.active[0] and not s.contacts.stale[0]
    assert s.diagnostics.count(FaultKind.COUNTER_GAP) == 0


# --------------------------------------------------------------------------- bad input


def _clean_stream(m: SegmentMapper, num_ticks: int) -> dict[int, list]:
    """Segments 0 and 1 pressed, a frame every 10 ms with moving readings."""
    ticks: dict[int, list] = {}
    for k in range(0, num_ticks, 10):
        j = k // 10
        ticks[k] = [frame(m, 0, 1.0 + 0.1 * j, 2.0, 1.0 + 0.05 * j, j),
                    frame(m, 1, 2.0, 1.0 + 0.1 * j, 0.5 + 0.01 * j, j)]
    return ticks


def _inject(m: SegmentMapper, ticks: dict[int, list]) -> dict[int, list]:
    """The clean stream plus every kind of bad frame, for segments 2, 3 and no segment."""
    bad = {k: list(v) for k, v in ticks.items()}
    s2 = [frame(m, 2, 0.0, 0.0, 1.0, 0),  # OUTSIDE_QUAD
          frame(m, 2, 2.0, 2.0, 5.0, 1, Status.SATURATED),  # good, SATURATED (informational)
          frame(m, 2, 2.0, 2.0, 1.0, 5),  # COUNTER_GAP: 3 missed
          frame(m, 2, 2.0, 2.0, 1.0, 6)]
    s3 = [m.codec.encode(0x104, 1.0, 1.0, 1.0, 0),
          frame(m, 3, 2.5, 0.0, 1.0, 3),  # NO_PREIMAGE (beyond the skew quad's fold)
          frame(m, 3, 2.5, 2.5, 1.0, 2, Status.FAULT),  # SENSOR_FAULT
          frame(m, 3, 2.5, 2.5, 1.0, 4)]
    s3[0].data[0:2] = (5000).to_bytes(2, "little")  # OUT_OF_RANGE (counter 0)
    nan_time = frame(m, 3, 2.5, 2.5, 1.0, 1)
    nan_time.timestamp = math.nan  # NON_FINITE (counter 1)
    extra = {
        3: [can.Message(arbitration_id=0x1FF, is_extended_id=False, data=bytes(8)),  # UNKNOWN_ID
            can.Message(is_error_frame=True, arbitration_id=0x40)],  # ERROR_FRAME
        7: [can.Message(arbitration_id=0x101, is_extended_id=True, data=bytes(8)),  # EXTENDED_ID
            can.Message(arbitration_id=0x103, is_extended_id=False, is_remote_frame=True,
                        dlc=8),  # REMOTE_FRAME, segment 2
            s3[0]],
        10: [can.Message(arbitration_id=0x103, is_extended_id=False, data=bytes(6)),  # WRONG_LENGTH
             s2[0], nan_time],
        12: [can.Message(arbitration_id=0x103, is_extended_id=False, is_fd=True,
                         data=bytes(8)),  # FD_FRAME
             s3[2]],
        20: [s2[1], "not a frame", s3[1]],  # MALFORMED (no segment)
        25: [s3[1]],  # DUPLICATE (counter 3 again)
        31: [s2[2], s3[3]],
        40: [s2[3]],
    }
    for k, frames in extra.items():
        bad[k] = bad.get(k, []) + frames
    return bad


def test_bad_frames_never_raise_nor_touch_other_segments(mapper, caplog):
    v = locate(np.array(SKEW), np.array([code(2.5), 0.0]))
    assert v[2] == ReadingStatus.NO_PREIMAGE  # the test's premise
    num_ticks = 60
    clean_ticks = _clean_stream(mapper, num_ticks)
    clean = run(mapper, clean_ticks, num_ticks)
    with caplog.at_level(logging.INFO, logger="drake_skin.controller.segment_mapper"):
        faulty = run(mapper, _inject(mapper, clean_ticks), num_ticks)
    for k, (a, b) in enumerate(zip(clean, faulty, strict=True)):
        for f in fields(SkinContacts):
            x, y = getattr(a.contacts, f.name)[:2], getattr(b.contacts, f.name)[:2]
            assert np.array_equal(x, y), (k, f.name)
    assert clean[-1].contacts.active[:2].all()
    diag = faulty[-1].diagnostics
    n = LAYOUT.num_segments
    expected = {  # (kind, layout index or n for "no segment") -> count
        (FaultKind.UNKNOWN_ID, n): 1, (FaultKind.ERROR_FRAME, n): 1,
        (FaultKind.EXTENDED_ID, n): 1, (FaultKind.MALFORMED, n): 1,
        (FaultKind.REMOTE_FRAME, 2): 1, (FaultKind.WRONG_LENGTH, 2): 1,
        (FaultKind.FD_FRAME, 2): 1, (FaultKind.OUTSIDE_QUAD, 2): 1,
        (FaultKind.COUNTER_GAP, 2): 3, (FaultKind.SATURATED, 2): 1,
        (FaultKind.OUT_OF_RANGE, 3): 1, (FaultKind.NON_FINITE, 3): 1,
        (FaultKind.SENSOR_FAULT, 3): 1, (FaultKind.NO_PREIMAGE, 3): 1,
        (FaultKind.DUPLICATE, 3): 1,
    }
    got = {(FaultKind(k), i): int(c) for (k, i), c in np.ndenumerate(diag.counts) if c}
    assert got == expected
    assert not clean[-1].diagnostics.counts.any()
    assert diag.frames == sum(len(v) for v in _inject(mapper, clean_ticks).values())
    # Every kind's first occurrence is kept and logged once, with the frame.
    kinds = {k for k, _ in expected}
    assert set(diag.first) == kinds
    assert diag.first[FaultKind.COUNTER_GAP].detail == "3 frame(s) missed"
    assert diag.first[FaultKind.REMOTE_FRAME].segment == 2
    assert diag.first[FaultKind.UNKNOWN_ID].segment == -1
    assert diag.first[FaultKind.UNKNOWN_ID].can_id == 0x1FF
    assert "0x1ff" in diag.first[FaultKind.UNKNOWN_ID].frame
    logged = [r.getMessage() for r in caplog.records]
    assert len(logged) == len(kinds)
    assert sum("first DUPLICATE" in r for r in logged) == 1
    # The bad segments: a bad last frame faults the segment; a good one clears it.
    s = faulty[35].contacts
    assert not s.fault[2] and s.active[2] and not s.fault[3] and s.active[3]
    s = faulty[12].contacts
    assert s.fault[2] and s.fault[3] and not s.active[2:].any()
    assert np.all(s.force[2:] == 0.0)


def test_diagnostics_helpers():
    d = SkinDiagnostics.zeros(2)
    d.counts[FaultKind.DUPLICATE, 1] = 2
    d.counts[FaultKind.UNKNOWN_ID, 2] = 5
    assert d.count(FaultKind.DUPLICATE) == 2 and d.count(FaultKind.DUPLICATE, 0) == 0
    assert d.count(FaultKind.UNKNOWN_ID, -1) == 5
    assert d.by_kind() == {"UNKNOWN_ID": 5, "DUPLICATE": 2}
    assert d.by_segment(FaultKind.DUPLICATE).tolist() == [0, 2]
    e = d.copy()
    e.counts[0, 0] = 1
    assert d.counts[0, 0] == 0


# --------------------------------------------------------------------------- stuck sensors


def _counts(state) -> dict:
    """Non-zero counts as {(kind name, layout index or N): count}."""
    return {(FaultKind(k).name, int(i)): int(c)
            for (k, i), c in np.ndenumerate(state.diagnostics.counts) if c}


def test_a_frame_repeated_verbatim_is_stuck_and_never_rearmed_without_an_advance(mapper):
    """One pressed frame (about 20 N) sent again every 10 ms: one repeat is a DUPLICATE
    (the reading held), the next makes the segment STUCK; staleness does not re-arm it
    (the issue's phantom contact held on 97 % of ticks); a frame that advances the
    counter does."""
    repeated = frame(mapper, 0, 2.5, 2.5, 2.2, 5)
    ticks = {10 * k: [repeated] for k in range(100)}
    ticks[1000] = [frame(mapper, 0, 2.5, 2.5, 2.2, 6, Status.IDLE)]  # advances: a keep-alive
    ticks[1010] = [frame(mapper, 0, 2.6, 2.5, 2.2, 7)]  # pressed, new data
    states = run(mapper, ticks, 1011)
    active = [bool(s.contacts.active[0]) for s in states[:1000]]
    assert active[:20] == [True] * 20 and not any(active[20:])  # 2 % of the ticks
    assert states[0].contacts.pressure[0] == pytest.approx(20.0, abs=0.1)
    assert states[10].contacts.pressure[0] == states[0].contacts.pressure[0]  # held
    for k in (20, 300, 999):
        c = states[k].contacts
        assert c.fault[0] and not c.active[0] and c.pressure[0] == 0.0
        assert np.all(c.force[0] == 0.0)
    assert states[251].contacts.stale[0] and not states[250].contacts.stale[0]
    assert _counts(states[999]) == {("DUPLICATE", 0): 1, ("STUCK", 0): 98, ("STALE", 0): 1}
    assert states[999].diagnostics.readings == 1 and states[999].diagnostics.frames == 100
    # The keep-alive that advances the counter re-arms the segment; it counts no gap
    # (the segment was stale); then a press is a contact again.
    c = states[1000].contacts
    assert not c.fault[0] and not c.stale[0] and not c.active[0]
    assert states[1010].contacts.active[0]
    assert _counts(states[1010]) == _counts(states[999])
    assert states[1010].diagnostics.first[FaultKind.STUCK].segment == 0


def test_unchanged_data_behind_an_advancing_counter_is_stuck_after_the_timeout(mapper):
    """Pressed frames every 10 ms with the counter running: identical data on segment 0
    (a frozen ADC) become STUCK once older than stuck_timeout (0.5 s) and stay so
    through a silence until the data change; segment 1's codes move by one LSB (a
    real sensor's noise): never stuck; segment 2's identical keep-alives: never."""
    assert mapper.config.stuck_timeout == 0.5
    ticks: dict[int, list] = {}
    for k in range(100):  # t = 0 .. 0.99 s
        ticks[10 * k] = [frame(mapper, 0, 2.5, 2.5, 1.0, k),
                         frame(mapper, 1, 2.5, 2.5, 1.0 + LSB * (k % 2), k)]
        if k % 10 == 0:
            ticks[10 * k].append(frame(mapper, 2, 0.0, 5.0, 0.0, k // 10, Status.IDLE))
    for k in range(100, 106):  # segment 0 after a silence (stale at 1.241 s)
        ticks[1300 + 10 * (k - 100)] = [frame(mapper, 0, 2.5, 2.5, 1.0, k)]
    ticks[1360] = [frame(mapper, 0, 2.5, 2.5, 1.0 + LSB, 106)]  # new data: re-armed
    states = run(mapper, ticks, 1361)
    assert states[509].contacts.active[0] and not states[509].contacts.fault[0]
    assert states[510].contacts.fault[0] and not states[510].contacts.active[0]
    assert np.all(states[510].contacts.force[0] == 0.0)
    assert all(s.contacts.active[1] and not s.contacts.fault[1] for s in states[:1000])
    assert not any(s.contacts.fault[2] or s.contacts.stale[2] for s in states[:1000])
    # STUCK: frames 51..99 (age > 0.5 s), and the 6 after the silence (same data).
    assert _counts(states[1350]) == {("STUCK", 0): 49 + 6, ("STALE", 0): 1,
                                     ("STALE", 1): 1, ("STALE", 2): 1}
    assert states[1350].contacts.fault[0] and not states[1350].contacts.active[0]
    assert states[1360].contacts.active[0] and not states[1360].contacts.fault[0]
    first = states[-1].diagnostics.first[FaultKind.STUCK]
    assert (first.segment, first.time) == (0, 0.51)


def test_stuck_settings_are_configurable(mapper):
    patient = SegmentMapper(LAYOUT, MapperConfig(max_repeats=3, stuck_timeout=2.0))
    repeated = frame(mapper, 0, 2.5, 2.5, 1.0, 5)
    ticks = {10 * k: [repeated] for k in range(6)}
    s = run(patient, ticks, 60)[-1]
    assert _counts(s) == {("DUPLICATE", 0): 3, ("STUCK", 0): 2}
    ticks = {10 * k: [frame(mapper, 0, 2.5, 2.5, 1.0, k)] for k in range(150)}
    states = run(patient, ticks, 1500)
    assert not any(s.contacts.fault[0] for s in states)  # 1.49 s < 2 s
    with pytest.raises(ValueError, match="mapper: stuck_timeout: must be a finite number > 0"):
        MapperConfig(stuck_timeout=0.0)
    with pytest.raises(ValueError, match="mapper: max_repeats: must be a whole number >= 0"):
        MapperConfig(max_repeats=-1)
    loaded = yaml_load_typed(schema=MapperConfig, data="{stuck_timeout: .nan}")
    with pytest.raises(ValueError, match="stuck_timeout.*nan"):
        SegmentMapper(LAYOUT, loaded)


# --------------------------------------------------------------------------- odd arguments


def test_a_bad_payload_with_a_repeated_counter_counts_as_its_codec_kind(mapper):
    """One kind per frame: OUT_OF_RANGE or NON_FINITE, not DUPLICATE; the frame still
    repeats the counter, so a good repeat after it is the second in a row: STUCK."""
    good = frame(mapper, 0, 2.5, 2.5, 1.0, 3)
    wild = frame(mapper, 0, 2.5, 2.5, 1.0, 3)
    wild.data[0:2] = (5000).to_bytes(2, "little")
    late = frame(mapper, 1, 2.5, 2.5, 1.0, 0)
    nan_time = frame(mapper, 1, 2.5, 2.5, 1.0, 0)
    nan_time.timestamp = math.nan
    states = run(mapper, {0: [good, late], 10: [wild, nan_time], 20: [good]}, 21)
    assert _counts(states[10]) == {("OUT_OF_RANGE", 0): 1, ("NON_FINITE", 1): 1}
    assert states[10].contacts.fault[:2].all() and not states[10].contacts.active[:2].any()
    assert _counts(states[20]) == {("OUT_OF_RANGE", 0): 1, ("NON_FINITE", 1): 1,
                                   ("STUCK", 0): 1}


def test_ingest_takes_none_and_any_iterable_of_frames(mapper):
    s0 = mapper.initial_state()
    frames = [frame(mapper, 0, 2.5, 2.5, 1.0, 0), frame(mapper, 1, 2.0, 2.0, 1.0, 0)]
    want = mapper.ingest(s0, frames, 0.001)
    for same in ((f for f in frames), tuple(frames), iter(frames)):
        got = mapper.ingest(s0, same, 0.001)
        _assert_same_states([got], [want])
    assert mapper.ingest(want, None, 0.002) is want  # no frames, nothing goes stale
    _assert_same_states([mapper.ingest(want, None, 0.3)], [mapper.ingest(want, [], 0.3)])
    with pytest.raises(TypeError, match="frames must be an iterable of can.Message or None, "
                                        "got int"):
        mapper.ingest(s0, 5, 0.001)
    # The stage's update takes the same.
    for value in (None, (f for f in frames)):
        state = {"mapper_state": s0}
        mapper.update(0.001, state, {PORT_SKIN_FRAMES: value})
        _assert_same_states([state["mapper_state"]],
                            [want if value is not None else mapper.ingest(s0, [], 0.001)])


def test_an_arbitration_id_that_is_not_an_int_is_malformed(mapper):
    good = frame(mapper, 0, 2.5, 2.5, 1.0, 0)
    as_float = can.Message(arbitration_id=257.0, is_extended_id=False, data=good.data)
    as_numpy = can.Message(arbitration_id=np.int64(0x102), is_extended_id=False,
                           data=frame(mapper, 1, 2.5, 2.5, 1.0, 0).data)
    s = mapper.ingest(mapper.initial_state(), [as_float, as_numpy], 0.001)
    assert _counts(s) == {("MALFORMED", LAYOUT.num_segments): 1}
    assert s.contacts.active.tolist() == [False, True, False, False]  # 257.0 is not 0x101
    assert s.diagnostics.first[FaultKind.MALFORMED].segment == -1


@pytest.mark.parametrize("bad_time", [math.nan, math.inf, -math.inf])
def test_a_non_finite_tick_time_makes_every_segment_stale(mapper, bad_time):
    """The tick ingests nothing and every segment goes stale (the safe choice); the
    stamps stay finite, so later ticks judge staleness as always: nothing is immortal."""
    s0 = mapper.ingest(mapper.initial_state(), [frame(mapper, i, 2.5, 2.5, 1.0, 0)
                                                for i in range(4)], 0.001)
    assert s0.contacts.active.all()
    s = mapper.ingest(s0, [frame(mapper, 0, 2.5, 2.5, 1.0, 1)], bad_time)
    c = s.contacts
    assert c.stale.all() and not c.active.any() and np.all(c.force == 0.0)
    assert np.array_equal(c.stamp, s0.contacts.stamp)
    n = LAYOUT.num_segments
    assert _counts(s) == {("NON_FINITE", n): 1, ("STALE", 0): 1, ("STALE", 1): 1,
                          ("STALE", 2): 1, ("STALE", 3): 1}
    assert s.diagnostics.frames == 5 and s.diagnostics.readings == 4
    assert "is not finite: 1 frame(s) dropped" in s.diagnostics.first[FaultKind.NON_FINITE].detail
    assert mapper.ingest(s, [], bad_time).contacts.stale.all()
    # Bad ticks between good ones: the segments go stale on time all the same.
    states, state = [], s0
    for k in range(2, 400):
        t = bad_time if k % 2 else k * 0.001
        frames = [frame(mapper, 1, 2.5, 2.5, 1.0 + LSB * k, k)] if k % 2 else []
        state = mapper.ingest(state, frames, t)
        states.append(state)
    assert not any(st.contacts.active.any() for st in states[1::2])  # every bad tick
    assert states[-1].contacts.stale.all() and not states[-1].contacts.active.any()
    # A finite tick after a bad one reads frames again (no gap: the segment was stale).
    state = mapper.ingest(state, [frame(mapper, 0, 2.5, 2.5, 1.0, 9)], 0.5)
    assert state.contacts.active[0] and state.diagnostics.count(FaultKind.COUNTER_GAP) == 0


# --------------------------------------------------------------------------- the system


class _Script(FrameSource):
    """Scripted frames by tick index (a test source)."""

    def __init__(self, ticks: dict[int, list], period: float = 0.001):
        super().__init__(period)
        self.ticks = ticks

    def _poll(self, context, state):
        return self.ticks.get(int(round(context.get_time() / self.period)), [])


def test_the_system_in_a_diagram_matches_ingest(mapper):
    ticks = _inject(mapper, _clean_stream(mapper, 40))
    builder = DiagramBuilder()
    source = builder.AddSystem(_Script(ticks))
    system = builder.AddSystem(StageSystem(mapper))
    builder.Connect(source.frames_output, system.GetInputPort("skin.frames"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = system.GetMyContextFromRoot(simulator.get_mutable_context())
    # The source's frames of tick k reach the mapper at tick k + 1.
    expected = run(mapper, {k + 1: v for k, v in ticks.items()}, 41)
    for k in (0, 5, 11, 21, 40):
        simulator.AdvanceTo(k * 0.001 + 0.0005)
        contacts = system.GetOutputPort("skin.contacts").Eval(context)
        assert isinstance(contacts, SkinContacts)
        for f in fields(SkinContacts):
            assert np.array_equal(getattr(contacts, f.name),
                                  getattr(expected[k].contacts, f.name)), (k, f.name)
        diag = system.GetOutputPort("skin.diagnostics").Eval(context)
        assert np.array_equal(diag.counts, expected[k].diagnostics.counts)
    assert diag.count(FaultKind.DUPLICATE) == 1


def test_configuration_errors():
    with pytest.raises(ValueError, match="off_threshold"):
        MapperConfig(on_threshold=0.2, off_threshold=0.3)
    with pytest.raises(ValueError, match="stale_timeout"):
        MapperConfig(stale_timeout=0.0)
    # YAML loading sets fields after __post_init__: the mapper checks again.
    loaded = yaml_load_typed(schema=MapperConfig, data="{on_threshold: 0.1}")
    with pytest.raises(ValueError, match="off_threshold"):
        SegmentMapper(LAYOUT, loaded)
    foreign = replace(LAYOUT, can_ids=np.array([0x101, 0x102, 0x103, 0x300]))
    with pytest.raises(ConfigError, match=r"synthetic.yaml: can_ids: does not match the DBC.*"
                                          r"0x300"):
        SegmentMapper(foreign)
    twice = replace(LAYOUT, can_ids=np.array([0x101, 0x102, 0x101, 0x103]))
    with pytest.raises(ConfigError, match="synthetic.yaml: can_ids: CAN ids are not unique"):
        SegmentMapper(twice)
    wide = replace(LAYOUT, can_ids=np.array([0x101, 0x102, 0x103, 0x1000]))
    with pytest.raises(ConfigError, match="synthetic.yaml: segment 4: can_ids: CAN id 4096"):
        SegmentMapper(wide)
    bowtie = LAYOUT.voltages.copy()
    bowtie[1] = [(0.5, 0.5), (4.5, 4.5), (0.5, 4.5), (4.5, 0.5)]
    with pytest.raises(CalibrationError, match="synthetic.yaml: segment 2: voltages"):
        SegmentMapper(replace(LAYOUT, voltages=bowtie))


# --------------------------------------------------------------------------- the per-tick fast path


def _general_only(m: SegmentMapper) -> SegmentMapper:
    """The same mapper with the compiled tick switched off: the general path only."""
    m._ingest_compiled = lambda *args: None
    return m


def _assert_same_states(a, b):
    for x, y in zip(a, b, strict=True):
        for f in fields(SkinContacts):
            assert np.array_equal(getattr(x.contacts, f.name), getattr(y.contacts, f.name)), f.name
        assert np.array_equal(x.diagnostics.counts, y.diagnostics.counts)
        assert np.array_equal(x.sequence, y.sequence) and np.array_equal(x.since, y.since)
        assert (x.diagnostics.frames, x.diagnostics.readings) == (y.diagnostics.frames,
                                                                   y.diagnostics.readings)
        assert set(x.diagnostics.first) == set(y.diagnostics.first)


def test_the_compiled_tick_equals_the_general_path(mapper):
    rng = np.random.default_rng(11)
    ticks = {}
    for k in range(0, 120, 3):  # shuffled segments, moving readings, a release
        order = rng.permutation(4)[:rng.integers(1, 5)]
        ticks[k] = [frame(mapper, int(i), *rng.uniform(1.0, 4.0, 2),
                          rng.uniform(0.1, 3.0) if k != 60 else 0.2, k // 3 + 1)
                    for i in order]
    ticks[30] = ticks[27]  # duplicates, ...
    ticks[45] = ticks[45][:1] + ticks[45]  # ... two frames of one segment, ...
    ticks[90] = [frame(mapper, 0, 4.9, 2.5, 1.0, 31)]  # ... a reading outside its quad
    # Stuck streams: segment 0 repeats one frame verbatim (stale meanwhile), then advances;
    # segment 1's data freeze behind a running counter, then move; segment 2 idles.
    for k in range(150, 1500, 10):
        j = (k - 150) // 10
        frames = ticks.setdefault(k, [])
        if k < 700 or k >= 1000:
            frames.append(frame(mapper, 0, 2.0, 2.0, 1.5, 0) if k < 1000 else
                          frame(mapper, 0, 2.0, 2.0, 1.5 + LSB * (j % 2), j))
        frames.append(frame(mapper, 1, 2.0, 3.0, 1.0 + (LSB if k >= 1200 else 0.0), j))
        if k % 100 == 50:
            frames.append(frame(mapper, 2, 0.0, 0.0, 0.0, j, Status.IDLE))
    fast = run(mapper, ticks, 1500)
    general = run(_general_only(SegmentMapper(LAYOUT, CONFIG)), ticks, 1500)
    _assert_same_states(fast, general)
    assert fast[100].contacts.active.any() and fast[400].contacts.stale[3]
    counts = fast[-1].diagnostics
    assert counts.count(FaultKind.STUCK, 0) > 50 and counts.count(FaultKind.STUCK, 1) > 10
    assert fast[-1].contacts.active[:2].all() and not fast[-1].contacts.fault.any()


def test_contacts_are_shared_read_only_with_the_output(mapper):
    s = mapper.ingest(mapper.initial_state(), [frame(mapper, 0, 2.5, 2.5, 1.0, 0)], 0.001)
    for f in fields(SkinContacts):
        with pytest.raises(ValueError, match="read-only"):
            getattr(s.contacts, f.name)[...] = 0
    system = StageSystem(mapper)
    context = system.CreateDefaultContext()
    context.get_mutable_abstract_state(0).set_value(s)
    assert system.state_of(context)["mapper_state"] is s
    assert system.GetOutputPort("skin.contacts").Eval(context) is s.contacts
    # The next update starts from writable copies and leaves the old state as it was.
    t = mapper.ingest(s, [frame(mapper, 0, 3.0, 2.5, 1.0, 1)], 0.002)
    assert s.contacts.lam_alpha[0][0] == pytest.approx(0.5, abs=1e-3)
    assert t.contacts.lam_alpha[0][0] > s.contacts.lam_alpha[0][0]


def _numpy_only(m: SegmentMapper) -> SegmentMapper:
    """The general path with the numpy references (QuadInverse.locate, ContactGeometry)
    instead of the compiled kernels: the reference of the compiled tick."""
    m = _general_only(m)
    m._inverse.locate_compiled = m._inverse.locate
    m._geometry.compiled = m._geometry.__call__
    return m


def _assert_close_states(a, b, atol=1e-12):
    for x, y in zip(a, b, strict=True):
        for f in fields(SkinContacts):
            gx, gy = getattr(x.contacts, f.name), getattr(y.contacts, f.name)
            assert gx.dtype == gy.dtype and gx.shape == gy.shape, f.name
            if gx.dtype == bool or f.name == "stamp":
                assert np.array_equal(gx, gy), f.name
            else:
                np.testing.assert_allclose(gx, gy, rtol=0, atol=atol, err_msg=f.name)
        assert np.array_equal(x.diagnostics.counts, y.diagnostics.counts)
        assert np.array_equal(x.sequence, y.sequence) and np.array_equal(x.since, y.since)
        assert (x.diagnostics.frames, x.diagnostics.readings) == (y.diagnostics.frames,
                                                                   y.diagnostics.readings)


def test_the_compiled_tick_equals_the_numpy_reference(mapper):
    """Moving readings on every patch (flat, trapezoid, bulged, skew), idle keep-alives,
    releases below the thresholds, clamped edge readings, silences: the compiled tick
    gives the numbers of the numpy reference path (and counts nothing)."""
    rng = np.random.default_rng(5)
    ticks = {}
    counters = [0, 0, 0, 0]
    for k in range(300):
        # Segment 3 is silent for 40 ms (not yet stale); the others come in any order.
        order = [0, 1, 2] if 100 <= k < 140 else list(rng.permutation(4))
        frames = []
        for i in order:
            if k % 7 == 3 and i == 1:
                frames.append(frame(mapper, 1, 2.5, 2.5, 0.0, counters[1], Status.IDLE))
            else:
                lam, alpha = rng.uniform(-0.02, 1.02, 2)  # some CLAMPED near the edges
                u = bilinear(LAYOUT.voltages[i], lam, alpha)
                up = rng.uniform(0.0, 0.3) if k % 11 == 0 else rng.uniform(0.05, 2.0)
                frames.append(frame(mapper, int(i), *(code(x) for x in u), code(up),
                                    counters[i]))
            counters[i] += 1
        ticks[k] = frames
    fast = SegmentMapper(LAYOUT, CONFIG)
    compiled_ticks = []
    original = fast._ingest_compiled

    def counting(*args):
        new = original(*args)
        compiled_ticks.append(new is not None)
        return new

    fast._ingest_compiled = counting
    got = run(fast, ticks, 300)
    want = run(_numpy_only(SegmentMapper(LAYOUT, CONFIG)), ticks, 300)
    _assert_close_states(got, want)
    assert np.mean(compiled_ticks) > 0.9  # the test exercises the compiled tick
    assert got[-1].diagnostics.counts.sum() == 0
    assert any(s.contacts.active.all() for s in got) and not all(
        s.contacts.active.all() for s in got)


def test_the_compiled_tick_hands_anything_to_count_to_the_general_path(mapper):
    """A gap, a saturated bit, a reading outside its quad, a segment going stale (and
    two frames of one segment): the compiled tick declines and the general path
    counts (as in the reference)."""
    s0 = mapper.ingest(mapper.initial_state(), [frame(mapper, i, 2.5, 2.5, 1.0, 0)
                                                for i in range(4)], 0.001)
    cases = [
        [frame(mapper, 0, 2.5, 2.5, 1.0, 3)],  # gap
        [frame(mapper, 0, 2.5, 2.5, 1.0, 1, Status.SATURATED)],
        [frame(mapper, 0, 4.9, 2.5, 1.0, 1)],  # outside its quad
        [frame(mapper, 0, 2.5, 2.5, 1.0, 0)],  # a repeated counter
        [frame(mapper, 0, 2.5, 2.5, 1.0, 1), frame(mapper, 0, 2.7, 2.5, 1.0, 2)],  # twice
    ]
    for k, frames in enumerate(cases):
        assert mapper._ingest_compiled(s0, frames, 0.002) is None
        got = mapper.ingest(s0, frames, 0.002)
        want = _numpy_only(SegmentMapper(LAYOUT, CONFIG)).ingest(s0, frames, 0.002)
        _assert_close_states([got], [want])
        assert (got.diagnostics.counts.sum() > 0) == (k < 4)  # two frames: nothing to count
    same = [frame(mapper, i, 2.5, 2.5, 1.0, 1) for i in range(4)]  # the data of 0.001 s
    assert mapper._ingest_compiled(s0, same, 0.2) is not None
    assert mapper._ingest_compiled(s0, same, 0.502) is None  # stuck: counted
    assert mapper.ingest(s0, same, 0.502).diagnostics.count(FaultKind.STUCK) == 4
    late = [frame(mapper, 0, 2.5, 2.7, 1.0, 1)]
    assert mapper._ingest_compiled(s0, late, 0.3) is None  # 1..3 go stale: counted
    assert mapper.ingest(s0, late, 0.3).diagnostics.count(FaultKind.STALE) == 3
    # A state whose contacts were replaced (not the compiled tick's blocks) still works.
    other = replace(s0, contacts=s0.contacts.copy())
    _assert_close_states([mapper.ingest(other, late, 0.002)], [mapper.ingest(s0, late, 0.002)])


@settings(derandomize=True, max_examples=200, deadline=None)
@given(stamp=arrays(float, 12, elements=st.one_of(
           st.floats(-1.0, 2.0), st.sampled_from([-math.inf, math.inf, math.nan]))),
       stale=arrays(bool, 12), t=st.floats(0.0, 3.0), timeout=st.floats(0.01, 1.0))
def test_stale_unchanged_is_the_numpy_comparison(stamp, stale, t, timeout):
    """The quiet tick's compiled check equals array_equal((t - stamp) > timeout, stale)."""
    from drake_skin.controller.segment_mapper import stale_unchanged

    assert stale_unchanged(t, stamp, timeout, stale) == np.array_equal(
        (t - stamp) > timeout, stale)
    # and with stale set to the comparison itself it always holds
    assert stale_unchanged(t, stamp, timeout, (t - stamp) > timeout)
