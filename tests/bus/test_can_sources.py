"""Tests of drake_skin.bus.sources: live bus, log replay and recording.

Written once against python-can's ``virtual`` interface.  To run the bus tests
on a real interface, set ``DRAKE_SKIN_CAN_INTERFACE`` and ``DRAKE_SKIN_CAN_CHANNEL``
(the source's channel) and ``DRAKE_SKIN_CAN_PEER_CHANNEL`` (a second channel on
the same wire, for the sending side); the error-frame tests then skip (an
application cannot send error frames on a real bus).
"""

from __future__ import annotations

import os
from dataclasses import fields

import can
import can.interfaces.virtual
import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_skin.bus.config import CanBusConfig
from drake_skin.bus.sources import (
    BusFrameSource,
    BusStatus,
    FrameRecorder,
    LogFrameSource,
    read_log,
)
from drake_skin.controller.segment_mapper import SegmentMapper
from drake_skin.controller.stage import StageSystem
from drake_skin.errors import BusError, ConfigError
from drake_skin.signals import SkinContacts
from drake_skin.skin.frames import FaultKind, SkinFrameCodec, Status
from drake_skin.skin.layout import SkinLayout

INTERFACE = os.environ.get("DRAKE_SKIN_CAN_INTERFACE", "virtual")
CHANNEL = os.environ.get("DRAKE_SKIN_CAN_CHANNEL", "drake_skin_test")
PEER_CHANNEL = os.environ.get("DRAKE_SKIN_CAN_PEER_CHANNEL", CHANNEL)
VIRTUAL = INTERFACE == "virtual"
needs_virtual = pytest.mark.skipif(not VIRTUAL, reason="sends error frames (virtual bus only)")

DT = 0.001
CODEC = SkinFrameCodec()


@pytest.fixture(autouse=True)
def no_bus_left_open():
    """Fail a test that leaves a (virtual) bus open."""
    assert not can.interfaces.virtual.channels, "a bus was left open before this test"
    yield
    left = list(can.interfaces.virtual.channels)
    can.interfaces.virtual.channels.clear()
    assert not left, f"test left virtual CAN bus(es) open on channel(s) {left}"


def _config() -> CanBusConfig:
    return CanBusConfig(interface=INTERFACE, channel=CHANNEL)


def _peer() -> can.BusABC:
    return can.Bus(interface=INTERFACE, channel=PEER_CHANNEL, ignore_config=True)


def _layout() -> SkinLayout:
    square = [(0.5, 0.5), (0.5, 4.5), (4.5, 4.5), (4.5, 0.5)]
    corners = [(0, 0, 0), (0, 0.04, 0), (0.04, 0.04, 0), (0.04, 0, 0)]
    return SkinLayout(
        ids=np.array([1, 2, 3]), can_ids=np.array([0x101, 0x102, 0x103]),
        links=("link_a",) * 3, geometry_names=("s1", "s2", "s3"),
        corners=np.array([corners] * 3, float), normals=np.array([[(0, 0, 1)] * 4] * 3, float),
        bulge=np.zeros((3, 2)), voltages=np.array([square] * 3, float),
        k_press=np.full(3, 10.0), tare=np.zeros(3), source="test_layout")


def _ids(frames) -> list[int]:
    return [m.arbitration_id for m in frames]


# --------------------------------------------------------------------------- live bus


def test_frames_sent_on_the_bus_arrive_in_a_running_diagram():
    with _peer() as peer, BusFrameSource(_config()) as source:
        builder = DiagramBuilder()
        builder.AddSystem(source)
        mapper = builder.AddSystem(StageSystem(SegmentMapper(_layout())))
        builder.Connect(source.frames_output, mapper.GetInputPort("skin.frames"))
        simulator = Simulator(builder.Build())
        root = simulator.get_mutable_context()
        ctx = source.GetMyContextFromRoot(root)
        sent = [CODEC.encode(0x101, 1.5, 2.5, 1.0, 0), CODEC.encode(0x102, 2.5, 2.5, 0.01, 0),
                CODEC.encode(0x103, 2.5, 1.5, 2.0, 0, Status.IDLE)]
        for msg in sent:
            peer.send(msg)
        simulator.AdvanceTo(0.0005)  # tick 0 drains the bus
        frames = source.frames_output.Eval(ctx)
        assert _ids(frames) == [0x101, 0x102, 0x103]
        assert [bytes(m.data) for m in frames] == [bytes(m.data) for m in sent]
        assert all(np.isfinite(m.timestamp) and m.timestamp > 0 for m in frames)
        simulator.AdvanceTo(0.0015)  # tick 1: nothing new; the mapper got tick 0's frames
        assert source.frames_output.Eval(ctx) == []
        contacts = mapper.GetOutputPort("skin.contacts").Eval(mapper.GetMyContextFromRoot(root))
        assert contacts.active.tolist() == [True, False, False]
        assert contacts.point[0] == pytest.approx([0.01, 0.02, 0.0], abs=2e-5)
        assert contacts.stale.tolist() == [False, False, False]
        peer.send(CODEC.encode(0x102, 2.5, 2.5, 2.0, 1))
        simulator.AdvanceTo(0.0025)
        assert _ids(source.frames_output.Eval(ctx)) == [0x102]
        status = source.bus_status_output.Eval(ctx)
        assert (status.frames, status.error_frames, status.bus_errors) == (4, 0, 0)
        assert status.state == can.BusState.ACTIVE


@needs_virtual
def test_bus_status_reports_error_frames_and_controller_state():
    with _peer() as peer, BusFrameSource(_config()) as source:
        simulator = Simulator(source)
        ctx = simulator.get_mutable_context()
        script = [  # (error frame id, data, state afterwards)
            (0x004, bytes([0, 0x20, 0, 0, 0, 0, 0, 0]), can.BusState.PASSIVE),  # TX passive
            (0x002, bytes(8), can.BusState.PASSIVE),  # lost arbitration: no state change
            (0x040, bytes(8), can.BusState.ERROR),  # bus off
            (0x100, bytes(8), can.BusState.ACTIVE),  # restarted
        ]
        for k, (err_id, data, state) in enumerate(script):
            peer.send(can.Message(is_error_frame=True, arbitration_id=err_id, data=data))
            peer.send(CODEC.encode(0x101, 1.0, 1.0, 1.0, k))
            simulator.AdvanceTo(k * DT + DT / 2)
            status = source.bus_status_output.Eval(ctx)
            assert status.state == state, k
            frames = source.frames_output.Eval(ctx)
            assert [m.is_error_frame for m in frames] == [True, False]  # passed on as well
        assert (status.frames, status.error_frames, status.bus_errors) == (8, 4, 0)
        assert status.last_error.startswith("error frame 0x100")


def test_bus_errors_are_counted_never_raised():
    source = BusFrameSource(_config())
    simulator = Simulator(source)
    ctx = simulator.get_mutable_context()
    simulator.AdvanceTo(0.0005)
    source.bus.shutdown()  # the adapter goes away under the running diagram
    simulator.AdvanceTo(0.0035)
    status = source.bus_status_output.Eval(ctx)
    assert status.bus_errors == 3
    assert "CanOperationError" in status.last_error
    assert source.frames_output.Eval(ctx) == []
    source.shutdown()
    source.shutdown()  # idempotent


def test_the_drain_is_bounded_per_tick():
    with _peer() as peer, BusFrameSource(_config(), max_frames_per_tick=4) as source:
        simulator = Simulator(source)
        ctx = simulator.get_mutable_context()
        for k in range(10):
            peer.send(CODEC.encode(0x101, 1.0, 1.0, 1.0, k))
        counts = []
        for k in range(4):
            simulator.AdvanceTo(k * DT + DT / 2)
            counts.append(len(source.frames_output.Eval(ctx)))
        assert counts == [4, 4, 2, 0]
        assert source.bus_status_output.Eval(ctx).overruns == 2


def test_opening_failure_names_interface_and_channel():
    with pytest.raises(BusError, match="interface 'no_such_can' channel 'can7'"):
        BusFrameSource(CanBusConfig(interface="no_such_can", channel="can7"))


def test_an_open_bus_can_be_taken_over_and_is_closed_by_shutdown():
    bus = can.Bus(interface="virtual", channel="taken_over")
    with BusFrameSource(bus=bus) as source:
        assert source.bus is bus
    assert "taken_over" not in can.interfaces.virtual.channels


def test_bus_config_to_can_bus_arguments_and_from_yaml():
    config = yaml_load_typed(schema=CanBusConfig, data="""
        interface: pcan
        channel: PCAN_USBBUS1
        bitrate: 500000
        fd: true
        kwargs: {f_clock_mhz: 80, auto_reset: true}
    """)
    assert config.bus_kwargs() == {
        "interface": "pcan", "channel": "PCAN_USBBUS1", "bitrate": 500000, "fd": True,
        "receive_own_messages": False, "ignore_config": True, "f_clock_mhz": 80,
        "auto_reset": True}
    assert "bitrate" not in CanBusConfig(interface="socketcan", bitrate=None).bus_kwargs()
    assert BusStatus().state == can.BusState.ACTIVE


# --------------------------------------------------------------------------- logs


def _script() -> dict[int, list]:
    """A bus conversation: two segments pressed, one idle, and bad frames."""
    script: dict[int, list] = {}
    for k in range(0, 60, 10):
        j = k // 10
        script[k] = [CODEC.encode(0x101, 1.0 + 0.2 * j, 2.0, 0.5 + 0.1 * j, j),
                     CODEC.encode(0x102, 3.0, 1.0 + 0.2 * j, 1.0, j)]
    for k in range(0, 320, 100):
        script.setdefault(k, []).append(CODEC.encode(0x103, 0.0, 0.0, 0.0, k // 100,
                                                     Status.IDLE))
    script[33] = [can.Message(arbitration_id=0x1FF, is_extended_id=False, data=bytes(8)),
                  can.Message(is_error_frame=True, arbitration_id=0x40),
                  can.Message(arbitration_id=0x101, is_extended_id=True, data=bytes(8)),
                  can.Message(arbitration_id=0x102, is_extended_id=False, is_remote_frame=True,
                              dlc=8),
                  can.Message(arbitration_id=0x102, is_extended_id=False, data=bytes(5)),
                  can.Message(arbitration_id=0x102, is_extended_id=False, is_fd=True,
                              data=bytes(12))]
    script[55] = [script[50][0], CODEC.encode(0x102, 0.0, 0.0, 1.0, 9)]  # duplicate, outside
    script[71] = [CODEC.encode(0x102, 3.0, 2.0, 1.0, 15, Status.FAULT)]  # gap, sensor fault
    return script


def _snapshot(mapper, root):
    ctx = mapper.GetMyContextFromRoot(root)
    contacts = mapper.GetOutputPort("skin.contacts").Eval(ctx)
    return ({f.name: getattr(contacts, f.name).copy() for f in fields(SkinContacts)},
            mapper.GetOutputPort("skin.diagnostics").Eval(ctx).counts.copy())


def _run_ticks(simulator, mapper, num_ticks, before_tick=None):
    root = simulator.get_mutable_context()
    out = []
    for k in range(num_ticks):
        if before_tick is not None:
            before_tick(k)
        simulator.AdvanceTo(k * DT + DT / 2)
        out.append(_snapshot(mapper, root))
    return out


def test_recorded_logs_replay_to_identical_mapper_outputs(tmp_path):
    script, num_ticks = _script(), 320
    paths = [tmp_path / f"skin.{ext}" for ext in ("log", "asc", "blf")]
    with _peer() as peer, BusFrameSource(_config()) as source:
        builder = DiagramBuilder()
        builder.AddSystem(source)
        mapper = builder.AddSystem(StageSystem(SegmentMapper(_layout())))
        builder.Connect(source.frames_output, mapper.GetInputPort("skin.frames"))
        recorders = [builder.AddSystem(FrameRecorder(p)) for p in paths]
        for recorder in recorders:
            builder.Connect(source.frames_output, recorder.frames_input)
        simulator = Simulator(builder.Build())

        def send(k):
            for msg in script.get(k, []):
                peer.send(msg)

        live = _run_ticks(simulator, mapper, num_ticks, send)
        for recorder in recorders:
            recorder.shutdown()
    total = sum(len(v) for v in script.values())
    assert [r.frames_written for r in recorders] == [total] * 3
    # The live run saw every kind of trouble, and segment 2 went stale.
    contacts, counts = live[-1]
    assert {FaultKind(k).name for k in np.flatnonzero(counts.sum(axis=1))} == {
        "UNKNOWN_ID", "ERROR_FRAME", "EXTENDED_ID", "REMOTE_FRAME", "WRONG_LENGTH", "FD_FRAME",
        "DUPLICATE", "OUTSIDE_QUAD", "COUNTER_GAP", "SENSOR_FAULT", "STALE"}
    assert contacts["stale"].tolist() == [True, True, False]
    assert live[20][0]["active"].tolist() == [True, True, False]

    for path in paths:
        replay_source = LogFrameSource(path)
        assert len(replay_source.messages) == total
        assert replay_source.end_time == pytest.approx(0.300)
        builder = DiagramBuilder()
        builder.AddSystem(replay_source)
        replay_mapper = builder.AddSystem(StageSystem(SegmentMapper(_layout())))
        builder.Connect(replay_source.frames_output,
                        replay_mapper.GetInputPort("skin.frames"))
        replay = _run_ticks(Simulator(builder.Build()), replay_mapper, num_ticks)
        for k, ((c_live, n_live), (c_replay, n_replay)) in enumerate(
                zip(live, replay, strict=True)):
            assert np.array_equal(n_live, n_replay), (path.suffix, k)
            for name in c_live:
                assert np.array_equal(c_live[name], c_replay[name]), (path.suffix, k, name)
        replay_source.shutdown()


def test_log_replay_follows_the_recorded_timing(tmp_path):
    path = tmp_path / "hand.log"
    path.write_text("(100.000000) can0 101#0000000000000000\n"
                    "(100.001500) can0 102#0000000000000000\n"
                    "(100.001400) can0 103#0000000000000000\n"  # back in time: with its predecessor
                    "(100.003000) can0 104#0000000000000000\n")
    source = LogFrameSource(path, start_time=0.001)
    assert source.end_time == pytest.approx(0.004)
    simulator = Simulator(source)
    ctx = simulator.get_mutable_context()
    seen = []
    for k in range(6):
        simulator.AdvanceTo(k * DT + DT / 2)
        seen.append(_ids(source.frames_output.Eval(ctx)))
    assert seen == [[], [0x101], [], [0x102, 0x103], [0x104], []]
    assert source.frames_output.Eval(ctx) == []
    # A fresh context replays from the start.
    simulator = Simulator(source)
    simulator.AdvanceTo(0.0015)
    assert _ids(source.frames_output.Eval(simulator.get_context())) == [0x101]


def test_recorder_can_keep_the_frames_own_timestamps(tmp_path):
    path = tmp_path / "own.log"
    with _peer() as peer, BusFrameSource(_config()) as source:
        builder = DiagramBuilder()
        builder.AddSystem(source)
        recorder = builder.AddSystem(FrameRecorder(path, restamp=False))
        builder.Connect(source.frames_output, recorder.frames_input)
        simulator = Simulator(builder.Build())
        peer.send(CODEC.encode(0x101, 1.0, 1.0, 1.0, 0))
        simulator.AdvanceTo(0.0025)
        assert recorder.frames_written == 1
        recorder.shutdown()
        recorder.shutdown()
    frames = read_log(path)
    assert _ids(frames) == [0x101] and frames[0].timestamp > 1e9  # the bus's wall clock


def test_unknown_or_missing_log_files_raise_config_error_naming_the_file(tmp_path):
    odd = tmp_path / "frames.xyz"
    odd.write_text("nothing")
    with pytest.raises(ConfigError, match=r"frames\.xyz: unknown CAN log format"):
        LogFrameSource(odd)
    with pytest.raises(ConfigError, match=r"absent\.log: no such log file"):
        LogFrameSource(tmp_path / "absent.log")
    with pytest.raises(ConfigError, match=r"out\.xyz: unknown CAN log format"):
        FrameRecorder(tmp_path / "out.xyz")
    with pytest.raises(ConfigError, match=r"nodir.*skin\.log: cannot open for writing"):
        FrameRecorder(tmp_path / "nodir" / "skin.log")
    broken = tmp_path / "broken.blf"
    broken.write_bytes(b"this is not a BLF file at all, not even close" * 4)
    with pytest.raises(ConfigError, match=r"broken\.blf: cannot read CAN log"):
        LogFrameSource(broken)
