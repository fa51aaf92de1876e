"""The skin on the CAN bus: frame codec throughput, mapper cost per tick, bus load.

- decode+validate: ``SkinFrameCodec.decode_batch`` on a batch of 10,000 frames
  (1 % of them bad, of every kind) and on one tick's 45 frames, against
  cantools' per-frame ``decode_message`` as a reference;
- encode: cantools (per frame) and the numpy ``encode_batch`` (45 frames);
- mapper: ``SegmentMapper.ingest`` with all 45 segments pressed (one frame each,
  the bundled layout), with no frames, and one tick of its ``StageSystem`` in a
  Simulator (source + mapper: Drake's event and copy overhead included);
- mapper tick work: the system's own per-tick work (its unrestricted update,
  ``SegmentMapper.update`` through the stage adapter, and the ``skin.contacts``
  output calc, in a Drake context) with all 45 segments pressed and every
  reading moving every tick, minus the harness that feeds it;
- bus load with all 45 segments pressed at the default rate, 1 Mbit/s.
"""

from __future__ import annotations

import can
import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from benchmarks.runner import Row, median_time
from drake_skin.bus.sources import FrameSource
from drake_skin.controller.segment_mapper import SegmentMapper
from drake_skin.controller.stage import StageSystem
from drake_skin.skin.frames import DEFAULT_CAN_IDS, FaultKind, FrameList, SkinFrameCodec
from drake_skin.skin.protocol import TransmitConfig, worst_case_bus_load

DECODE_GOAL = 100_000  # frames/s
N_BATCH = 10_000


def _frames(codec: SkinFrameCodec, n: int, rng: np.random.Generator) -> list[can.Message]:
    ids = rng.choice(DEFAULT_CAN_IDS, n)
    u = rng.uniform(0.0, 5.0, (3, n))
    frames = codec.encode_batch(ids, u[0], u[1], u[2], np.arange(n) % 16, rng.integers(0, 8, n),
                                np.arange(n) * 1e-4)
    bad = [can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)),
           can.Message(is_error_frame=True),
           can.Message(arbitration_id=0x101, is_extended_id=False, is_remote_frame=True),
           can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes(4)),
           can.Message(arbitration_id=0x101, is_extended_id=True, data=bytes(8)),
           can.Message(arbitration_id=0x101, is_extended_id=False, data=b"\xff" * 8)]
    for k in range(0, n, 100):
        frames[k] = bad[(k // 100) % len(bad)]
    return frames


def bench_codec() -> list[Row]:
    rng = np.random.default_rng(0)
    codec = SkinFrameCodec()
    batch = _frames(codec, N_BATCH, rng)
    d = codec.decode_batch(batch)
    n_bad = int(np.count_nonzero(d.error != FaultKind.OK))
    t_batch = median_time(lambda: codec.decode_batch(batch), repeats=7)
    tick = codec.encode_batch(np.array(DEFAULT_CAN_IDS), 2.5, 2.5, 1.0, 3, 0, 0.0)
    t_tick = median_time(lambda: codec.decode_batch(tick), repeats=7, number=200)
    db = codec.database
    ref = batch[:2000]
    ok = [m for m in ref if not (m.is_error_frame or m.is_remote_frame or m.is_extended_id)
          and len(m.data) == 8 and m.arbitration_id in DEFAULT_CAN_IDS]

    def cantools_decode():
        for m in ok:
            db.decode_message(m.arbitration_id, m.data, decode_choices=False)

    t_ref = median_time(cantools_decode, repeats=5)
    t_enc = median_time(lambda: codec.encode(0x101, 1.0, 2.0, 3.0, 4, 0, 0.0), repeats=7,
                        number=500)
    ids = np.array(DEFAULT_CAN_IDS)
    t_enc_batch = median_time(lambda: codec.encode_batch(ids, 1.0, 2.0, 3.0, 4, 0, 0.0),
                              repeats=7, number=100)
    rate_batch = N_BATCH / t_batch
    rate_tick = len(tick) / t_tick
    return [
        Row("can/decode_validate_batch", rate_batch, "frames/s", f">= {DECODE_GOAL:,}",
            rate_batch >= DECODE_GOAL, f"{N_BATCH} frames per call, {n_bad} bad"),
        Row("can/decode_validate_tick", rate_tick, "frames/s", f">= {DECODE_GOAL:,}",
            rate_tick >= DECODE_GOAL, f"45 frames per call: {t_tick * 1e6:.1f} us"),
        Row("can/cantools_decode_reference", len(ok) / t_ref, "frames/s",
            note="cantools decode_message, one frame at a time, no validation"),
        Row("can/encode_cantools", t_enc * 1e6, "us", note="per frame, strict range checks"),
        Row("can/encode_batch_tick", t_enc_batch * 1e6, "us",
            note="45 frames, numpy packing + can.Message objects"),
    ]


def _layout():
    from drake_skin.skin.layout import load_skin_layout

    return load_skin_layout()


class _EveryTick(FrameSource):
    """The same 45 frames every tick (counters advance, so none is a duplicate)."""

    def __init__(self, frames_by_counter: list[list[can.Message]]):
        super().__init__(0.001)
        self._frames = frames_by_counter

    def _poll(self, context, state):
        return self._frames[int(round(context.get_time() * 1000)) % 16]


def bench_mapper() -> list[Row]:
    layout = _layout()
    mapper = SegmentMapper(layout)
    codec = mapper.codec
    ids = np.asarray(layout.can_ids)
    rng = np.random.default_rng(1)
    # Readings inside each quad: bilinear weights of random (lambda, alpha).
    lam, alpha = rng.uniform(0.1, 0.9, (2, len(ids)))
    v = layout.voltages
    w = np.stack([(1 - lam) * (1 - alpha), (1 - lam) * alpha, lam * alpha, lam * (1 - alpha)], 1)
    u = np.einsum("nk,nkd->nd", w, v)
    up = layout.tare + 2.0 / layout.k_press + 0.5  # well above the contact threshold
    by_counter = [codec.encode_batch(ids, u[:, 0], u[:, 1], np.minimum(up, 5.0), c, 0, 0.0)
                  for c in range(16)]
    state = mapper.ingest(mapper.initial_state(), by_counter[0], 0.001)
    assert state.contacts.active.all(), "benchmark readings must press every segment"
    t_active = median_time(lambda: mapper.ingest(state, by_counter[1], 0.002), repeats=9,
                           number=50)
    t_idle = median_time(lambda: mapper.ingest(state, [], 0.002), repeats=9, number=200)

    builder = DiagramBuilder()
    source = builder.AddSystem(_EveryTick(by_counter))
    sys_mapper = builder.AddSystem(StageSystem(SegmentMapper(layout)))
    builder.Connect(source.frames_output, sys_mapper.GetInputPort("skin.frames"))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.0105)
    ticks = 200

    def advance():
        simulator.AdvanceTo(simulator.get_context().get_time() + ticks * 0.001)

    t_sim = median_time(advance, repeats=5) / ticks
    ctx = sys_mapper.GetMyContextFromRoot(simulator.get_context())
    assert sys_mapper.GetOutputPort("skin.contacts").Eval(ctx).active.all()
    goal_us = 1000.0
    return [
        Row("mapper/update_45_active", t_active * 1e6, "us", f"< {goal_us:.0f} us",
            t_active * 1e6 < goal_us, f"{layout.num_segments} segments pressed, 1 frame each"),
        Row("mapper/update_no_frames", t_idle * 1e6, "us", note="staleness check only"),
        Row("mapper/diagram_tick_45_active", t_sim * 1e6, "us", f"< {goal_us:.0f} us",
            t_sim * 1e6 < goal_us, "Simulator: scripted source + SegmentMapper, 45 frames/tick"),
    ]


def _moving_frames(layout, codec) -> list[FrameList]:
    """16 ticks of frames, all 45 segments pressed, every reading at a new place."""
    ids = np.asarray(layout.can_ids)
    rng = np.random.default_rng(2)
    v = layout.voltages
    up = np.minimum(layout.tare + 2.0 / layout.k_press + 0.5, 5.0)
    ticks = []
    for c in range(16):
        lam, alpha = rng.uniform(0.1, 0.9, (2, len(ids)))
        w = np.stack([(1 - lam) * (1 - alpha), (1 - lam) * alpha, lam * alpha,
                      lam * (1 - alpha)], 1)
        u = np.einsum("nk,nkd->nd", w, v)
        ticks.append(FrameList(codec.encode_batch(ids, u[:, 0], u[:, 1], up, c, 0, 0.0)))
    return ticks


def bench_mapper_tick_work() -> list[Row]:
    """The mapper's own per-tick work in a Drake context: the update + contacts output."""
    layout = _layout()
    mapper = StageSystem(SegmentMapper(layout))
    ticks = _moving_frames(layout, mapper.stage.codec)
    context = mapper.CreateDefaultContext()
    fixed = mapper.GetInputPort("skin.frames").FixValue(context, ticks[0])
    scratch = context.Clone().get_mutable_state()
    state_value = scratch.get_mutable_abstract_state(0)
    contacts_output = mapper.GetOutputPort("skin.contacts")
    output = [None]
    clock = [0]

    def feed():
        k = clock[0] = clock[0] + 1
        context.SetTime(k * 1e-3)
        fixed.GetMutableData().set_value(ticks[k % 16])
        return k

    def tick():
        feed()
        mapper._on_unrestricted(context, scratch)  # the periodic update's callback
        # (Getting the state mutably marks the output out of date: Eval computes it.)
        context.get_mutable_abstract_state(0).set_value(state_value.get_value())
        output[0] = contacts_output.Eval(context)

    def harness():
        feed()
        context.get_mutable_abstract_state(0).set_value(state_value.get_value())

    for _ in range(20):
        tick()
    assert output[0].active.all(), "benchmark readings must press every segment"
    t_tick = median_time(tick, repeats=15, number=200)
    t_harness = median_time(harness, repeats=15, number=200)
    work_us = (t_tick - t_harness) * 1e6
    goal_us = 15.0
    return [Row("mapper/tick_work_45_moving", work_us, "us", f"<= {goal_us:g} us",
                work_us <= goal_us, f"update + skin.contacts calc, readings moving; minus "
                f"the harness's {t_harness * 1e6:.1f} us (set time, input, state)")]


def bench_bus_load() -> list[Row]:
    config = TransmitConfig()
    load = worst_case_bus_load(45, config, bitrate=1e6)
    fastest = worst_case_bus_load(45, TransmitConfig(min_interval=0.002), bitrate=1e6)
    return [
        Row("protocol/bus_load_45_pressed", 100 * load, "%", "< 100 %", load < 1.0,
            f"every {config.min_interval * 1e3:g} ms, 135-bit frames, 1 Mbit/s "
            f"(2 ms would be {100 * fastest:.0f} %)"),
    ]
