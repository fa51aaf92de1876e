"""End to end in simulation: the hand presses a segment; the mapper finds the touch.

hand → plant contact → simulated skin (true quad, noise, ADC) → CAN frames →
segment mapper (calibration) → contact point and force.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from support.refusal import assert_refused

from drake_skin.controller.segment_mapper import SegmentMapper
from drake_skin.controller.stage import StageSystem
from drake_skin.scenario import load_layout, load_scenario
from drake_skin.signals import PORT_SKIN_FRAMES
from drake_skin.skin.layout import SkinLayout
from drake_skin.skin.segments import contact_points
from drake_skin.station.build import build_station, hold_robot
from drake_skin.station.config import SimSkinConfig
from drake_skin.station.sim_skin import distort_quads

SPOT = (0.4, 0.6)


def _press(segment_id: int, distortion: float, *, true_calibration: bool):
    scenario = load_scenario(overrides=f"""{{
        hand: {{enabled: true, script: [
            {{action: approach, segment: {segment_id}, lam: {SPOT[0]}, alpha: {SPOT[1]},
              duration: 0.3}},
            {{action: press, depth: 0.003, duration: 0.15}},
            {{action: hold, duration: 0.5}}]}},
        sim_skin: {{quad_distortion: {distortion}}}}}""")
    builder = DiagramBuilder()
    station = builder.AddSystem(build_station(scenario))
    hold_robot(builder, station, scenario, gripper=0.06)
    layout = load_layout(scenario)
    skin = station.GetSubsystemByName("sim_skin")
    if true_calibration:  # the mapper knows the skin's true voltage quads
        layout = SkinLayout(**{**layout.__dict__, "voltages": skin.true_voltages})
    mapper = builder.AddSystem(StageSystem(SegmentMapper(layout)))
    builder.Connect(station.GetOutputPort(PORT_SKIN_FRAMES), mapper.GetInputPort(PORT_SKIN_FRAMES))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.8)
    context = simulator.get_context()
    contacts = mapper.GetOutputPort("skin.contacts").Eval(mapper.GetMyContextFromRoot(context))
    i = layout.index_of_id(segment_id)
    true_point, true_normal = contact_points(layout.corners[i], layout.normals[i], *SPOT,
                                             layout.bulge[i])
    return layout, i, contacts, true_point, true_normal


# A flat platform side, a curved upper-arm sector, a curved forearm sector, a gripper pad.
@pytest.mark.parametrize("segment_id", [3, 21, 33, 44])
def test_press_is_located_on_the_right_segment(segment_id):
    layout, i, contacts, true_point, true_normal = _press(segment_id, 0.15,
                                                          true_calibration=True)
    assert np.flatnonzero(contacts.active).tolist() == [i]  # that segment, and no other
    error = np.linalg.norm(contacts.point[i] - true_point)
    assert error < 5e-3
    force_dir = -contacts.force[i] / np.linalg.norm(contacts.force[i])
    angle = np.degrees(np.arccos(np.clip(force_dir @ true_normal, -1, 1)))
    assert angle < 10.0
    assert 1.0 < contacts.pressure[i] < 50.0


def test_nominal_calibration_of_a_distorted_skin_is_worse():
    # Recorded for the calibration issue: the error it must shrink.
    errors = {}
    for true_calibration in (True, False):
        layout, i, contacts, true_point, _ = _press(21, 0.15,
                                                    true_calibration=true_calibration)
        errors[true_calibration] = np.linalg.norm(contacts.point[i] - true_point)
    assert errors[True] < 2e-3
    assert errors[False] > 2 * errors[True]


def test_distorted_quads_are_valid_and_seeded():
    nominal = load_layout(load_scenario()).voltages
    a = distort_quads(nominal, 0.15, np.random.default_rng(3))
    b = distort_quads(nominal, 0.15, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    assert 0.05 < np.std(a - nominal) < 0.25
    assert SimSkinConfig().quad_distortion > 0


# --------------------------------------------------------------------------- compiled kernels


def _layout():
    return load_layout(load_scenario())


def test_locate_touches_matches_locate_on_patch_and_contact_points():
    """The feel kernel against the numpy reference (segments.locate_on_patch, clamp,
    segments.contact_points): spots within 1 cm of every patch, some beside it."""
    from oracles.segments_reference import locate_on_patch

    from drake_skin.station.sim_skin import locate_touches, patch_tables

    layout = _layout()
    n = layout.num_segments
    rng = np.random.default_rng(7)
    tables = patch_tables(layout.corners, layout.normals)
    for _ in range(20):
        lam, alpha = rng.uniform(-0.2, 1.2, n), rng.uniform(-0.2, 1.2, n)
        c, n_hat = contact_points(layout.corners, layout.normals, lam, alpha, layout.bulge)
        x = c + rng.uniform(-0.01, 0.01, (n, 1)) * n_hat  # link frame
        # A random body pose per segment, the contact given in the world.
        R = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0]
        p = rng.normal(size=(n, 3))
        X_WB = np.concatenate([R, p[:, :, None]], axis=2)
        x_W = np.einsum("nij,nj->ni", R, x) + p
        f_link = rng.normal(size=(n, 3)) * 5.0
        f_W = np.einsum("nij,nj->ni", R, f_link)
        out = (np.zeros(n), np.zeros((n, 3)), np.zeros((n, 2)), np.zeros(n, bool))
        touched = locate_touches(np.arange(n), np.ones(n), f_W, x_W, X_WB, *tables, 0.1, *out)
        assert touched == n
        ref_lam, ref_alpha, _ = locate_on_patch(layout.corners, layout.normals, layout.bulge, x)
        ref_lam, ref_alpha = np.clip(ref_lam, 0.0, 1.0), np.clip(ref_alpha, 0.0, 1.0)
        _, ref_n = contact_points(layout.corners, layout.normals, ref_lam, ref_alpha,
                                  layout.bulge)
        ref_force = np.maximum(-np.einsum("ij,ij->i", f_link, ref_n), 0.0)
        np.testing.assert_allclose(out[2], np.column_stack([ref_lam, ref_alpha]), atol=1e-11)
        np.testing.assert_allclose(out[1], x, atol=1e-12)
        np.testing.assert_allclose(out[0], ref_force, atol=1e-10)
        np.testing.assert_array_equal(out[3], ref_force > 0.1)


def test_locate_touches_sums_several_contacts_per_segment_and_skips_the_rest():
    from drake_skin.station.sim_skin import locate_touches, patch_tables

    layout = _layout()
    n = layout.num_segments
    i = layout.index_of_id(21)
    c, n_hat = contact_points(layout.corners[i], layout.normals[i], np.array([0.3, 0.7]),
                              np.array([0.4, 0.6]), layout.bulge[i])
    X_WB = np.zeros((n, 3, 4))
    X_WB[:, :, :3] = np.eye(3)
    # Two pushes into the patch (forces on the segment along -n), weights 1 and 3.
    f = np.stack([-1.0 * n_hat[0], -3.0 * n_hat[1]])
    out = (np.zeros(n), np.zeros((n, 3)), np.zeros((n, 2)), np.zeros(n, bool))
    touched = locate_touches(np.array([i, i]), np.array([1.0, 1.0]), f, c, X_WB,
                             *patch_tables(layout.corners, layout.normals), 0.1, *out)
    assert touched == 1
    np.testing.assert_allclose(out[1][i], (1.0 * c[0] + 3.0 * c[1]) / 4.0, atol=1e-15)
    assert 3.5 < out[0][i] < 4.0  # the normal parts of 1 N and 3 N at nearby normals
    assert out[3].tolist() == [k == i for k in range(n)]
    # The sign flips the force: pulling on the segment reads no pressure.
    out = (np.zeros(n), np.zeros((n, 3)), np.zeros((n, 2)), np.zeros(n, bool))
    locate_touches(np.array([i]), np.array([-1.0]), f[:1], c[:1], X_WB,
                   *patch_tables(layout.corners, layout.normals), 0.1, *out)
    assert out[0][i] == 0.0 and not out[3].any()


def _readings_reference(skin, idx, truth, pressed, table, position, idle):
    """The pre-kernel numpy arithmetic of the readings (SimulatedSkin._encode)."""
    from drake_skin.skin.frames import Status
    from drake_skin.skin.segments import bilinear
    from drake_skin.station.sim_skin import V_MAX, V_MIN

    cfg = skin._config
    take = lambda k: table[(position + np.arange(k)) % len(table)]  # noqa: E731
    la = np.where(pressed[idx, None], truth.lam_alpha[idx], 0.5)
    u = bilinear(skin.true_voltages[idx], la[:, 0], la[:, 1])
    u = u + cfg.voltage_noise * take(2 * len(idx)).reshape(u.shape)
    noise_up = table[(position + 2 * len(idx) + np.arange(len(idx))) % len(table)]
    up = (skin.true_tare[idx] + np.where(pressed[idx], truth.force[idx], 0.0)
          / skin.true_k_press[idx] + cfg.pressure_noise * noise_up)
    saturated = (up >= V_MAX) | np.any(u >= V_MAX, axis=1) | np.any(u <= V_MIN, axis=1)
    u, up = np.clip(u, V_MIN, V_MAX), np.clip(up, V_MIN, V_MAX)
    status = (np.where(saturated, int(Status.SATURATED), 0)
              | np.where(idle[idx], int(Status.IDLE), 0))
    return u[:, 0], u[:, 1], up, status


def test_readings_kernel_matches_the_numpy_arithmetic():
    from drake_skin.station.build import build_station
    from drake_skin.station.sim_skin import NOISE_TABLE_SIZE, SkinTruth, readings

    scenario = load_scenario(overrides="{sim_skin: {k_press_spread: 0.1, tare_spread: 0.05}}")
    skin = build_station(scenario).GetSubsystemByName("sim_skin")
    n = skin._layout.num_segments
    rng = np.random.default_rng(3)
    for _ in range(50):
        pressed = rng.random(n) < 0.5
        truth = SkinTruth(pressed, np.where(pressed, rng.uniform(0, 80, n), 0.0),
                          np.zeros((n, 3)), rng.uniform(-0.1, 1.1, (n, 2)))
        idx = np.sort(rng.choice(n, int(rng.integers(1, n + 1)), replace=False))
        idle = rng.random(n) < 0.5
        position = int(rng.integers(NOISE_TABLE_SIZE - 100, NOISE_TABLE_SIZE))  # wraps
        k = len(idx)
        out = (np.empty(k), np.empty(k), np.empty(k), np.empty(k, np.int64))
        new_position = readings(idx, pressed, truth.lam_alpha, truth.force, idle,
                                skin.true_voltages, skin.true_tare, skin.true_k_press,
                                skin._noise_table, position, skin._config.voltage_noise,
                                skin._config.pressure_noise, *out)
        assert new_position == (position + 3 * k) % NOISE_TABLE_SIZE
        ref = _readings_reference(skin, idx, truth, pressed, skin._noise_table, position, idle)
        for a, b in zip(out, ref, strict=True):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-14)


def test_untouched_skin_shares_one_truth_and_feel_returns_a_fresh_one():
    from pydrake.multibody.plant import ContactResults

    from drake_skin.station.build import build_station

    skin = build_station(load_scenario()).GetSubsystemByName("sim_skin")
    a, b = skin.feel(ContactResults(), None), skin.feel(ContactResults(), None)
    assert a is not b and not a.pressed.any() and not a.force.any()


# --------------------------------------------------------------------------- the tick on its state


class _Tap:
    """A test system: records the skin's inputs as its tick sees them (an unrestricted
    update at the tick, reading the pre-tick context) and its outputs after the tick."""

    def __new__(cls, period, poses_model):
        from pydrake.common.value import AbstractValue
        from pydrake.multibody.plant import ContactResults
        from pydrake.systems.framework import LeafSystem

        from drake_skin.skin.frames import FrameList
        from drake_skin.station.sim_skin import SkinTruth

        class Tap(LeafSystem):
            def __init__(self):
                super().__init__()
                self.inputs, self.outputs = [], []
                self.contacts = self.DeclareAbstractInputPort(
                    "contacts", AbstractValue.Make(ContactResults()))
                self.poses = self.DeclareAbstractInputPort("poses", poses_model)
                self.state = self.DeclareVectorInputPort("state", 26)
                self.frames = self.DeclareAbstractInputPort("frames",
                                                            AbstractValue.Make(FrameList()))
                self.truth = self.DeclareAbstractInputPort(
                    "truth", AbstractValue.Make(SkinTruth(*([np.zeros(0)] * 4))))
                self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._before)
                self.DeclarePeriodicPublishEvent(period, 0.0, self._after)

            def _before(self, context, state):
                import copy
                self.inputs.append((context.get_time(), copy.copy(self.contacts.Eval(context)),
                                    list(self.poses.Eval(context)),
                                    np.array(self.state.Eval(context))))

            def _after(self, context):
                self.outputs.append((context.get_time(), list(self.frames.Eval(context)),
                                     self.truth.Eval(context)))

        return Tap()


@pytest.fixture(scope="module")
def pressed_run():
    """A press on segment 21 with a dead segment: the station's skin against the old
    tick (feel, SkinTransmitter, readings, cantools encode), tick by tick."""
    from drake_skin.signals import PORT_ROBOT_STATE, SIM_PREFIX

    scenario = load_scenario(overrides="""{
        hand: {enabled: true, script: [
            {action: approach, segment: 21, lam: 0.4, alpha: 0.6, duration: 0.2},
            {action: press, depth: 0.003, duration: 0.1},
            {action: hold, duration: 0.15}]},
        sim_skin: {k_press_spread: 0.1, tare_spread: 0.05, dead_segments: [5]}}""")
    builder = DiagramBuilder()
    station = builder.AddSystem(build_station(scenario))
    hold_robot(builder, station, scenario, gripper=0.06)
    skin = station.GetSubsystemByName("sim_skin")
    tap = builder.AddSystem(_Tap(scenario.sim_skin.period, skin.poses_input.Allocate()))
    for port, name in ((tap.contacts, SIM_PREFIX + "contact_results"),
                       (tap.poses, SIM_PREFIX + "body_poses"), (tap.state, PORT_ROBOT_STATE),
                       (tap.frames, PORT_SKIN_FRAMES), (tap.truth, SIM_PREFIX + "skin_truth")):
        builder.Connect(station.GetOutputPort(name), port)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.42)
    return skin, tap


def test_tick_matches_the_old_tick_frame_for_frame(pressed_run):
    from drake_skin.skin.protocol import SkinTransmitter
    from drake_skin.station.sim_skin import readings

    skin, tap = pressed_run
    # A publish at t comes before the updates at t (the end of the step to t): the
    # outputs of tick k are published at tick k + 1.
    assert len(tap.outputs) == len(tap.inputs) + 1
    codec, cfg, n = skin._codec, skin._config, skin._layout.num_segments
    dead = np.isin(skin._layout.ids, cfg.dead_segments)
    tx = SkinTransmitter(n, skin._transmit)
    position, sent, touched = 0, 0, 0
    pairs = zip(tap.inputs, tap.outputs[1:], strict=True)
    for (t, contacts, poses, _), (t_out, frames, got) in pairs:
        assert t_out == pytest.approx(t + cfg.period, abs=1e-9)
        truth = skin.feel(contacts, poses)
        pressed = truth.pressed & ~dead
        idx = tx.step(t, pressed)
        idx = idx[~dead[idx]]
        expected = []
        if len(idx):
            k = len(idx)
            ux, uy, up, status = np.empty(k), np.empty(k), np.empty(k), np.empty(k, np.int64)
            position = readings(idx, pressed, truth.lam_alpha, truth.force, tx.idle,
                                skin.true_voltages, skin.true_tare, skin.true_k_press,
                                skin._noise_table, position, cfg.voltage_noise,
                                cfg.pressure_noise, ux, uy, up, status)
            expected = [codec.encode(*a, t) for a in zip(np.asarray(skin._layout.can_ids)[idx],
                                                          ux, uy, up, tx.counter[idx], status,
                                                          strict=True)]
        assert [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in frames] == \
            [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in expected]
        # The station's skin takes the link poses from its own forward kinematics of
        # the robot state, the old tick from Drake's body poses: the same to ~1e-16.
        np.testing.assert_array_equal(got.pressed, truth.pressed)
        for a, b in ((got.pressed, truth.pressed), (got.force, truth.force),
                     (got.point_link, truth.point_link), (got.lam_alpha, truth.lam_alpha)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
            assert a.dtype == b.dtype
        sent += len(frames)
        touched += bool(truth.pressed.any())
    assert touched > 50 and sent > 4 * n  # the press and several keep-alive bursts


def test_frames_are_plain_can_messages(pressed_run):
    import can

    skin, tap = pressed_run
    frames = next(f for _, f, _ in tap.outputs if len(f) > 1)
    for m in frames:
        reference = skin._codec.encode(m.arbitration_id, 1.0, 1.0, 1.0, 0, 0, m.timestamp)
        assert type(m) is can.Message and type(m.data) is bytearray
        slots = [s for s in can.Message.__slots__ if s not in ("__weakref__", "data")]
        assert {s: getattr(m, s) for s in slots} == {s: getattr(reference, s) for s in slots}


def test_forward_kinematics_poses_match_the_body_poses(pressed_run):
    """The tick by the robot state (compiled FK) feels what it feels by the plant's poses."""
    from drake_skin.station.sim_skin import SkinTruth, truth_arrays

    skin, tap = pressed_run
    assert skin._tree is not None
    checked = 0
    for t, contacts, poses, q in tap.inputs[::7]:
        truths = []
        for use_fk in (False, True):
            context = skin.CreateDefaultContext()
            context.SetTime(t)
            skin.contact_input.FixValue(context, contacts)
            skin.poses_input.FixValue(context, poses)
            if use_fk:
                skin.robot_state_input.FixValue(context, q)
            state = context.get_mutable_state()
            skin._on_initialize(context, state)
            skin._on_tick(context, state)
            x = context.get_discrete_state(skin._xd).get_value()
            truths.append(SkinTruth(*truth_arrays(x, skin._layout.num_segments)))
        a, b = truths
        np.testing.assert_array_equal(a.pressed, b.pressed)
        np.testing.assert_allclose(a.force, b.force, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(a.point_link, b.point_link, atol=1e-12)
        np.testing.assert_allclose(a.lam_alpha, b.lam_alpha, atol=1e-10)
        checked += bool(a.pressed.any())
    assert checked > 3


@settings(max_examples=60)
@given(st.data())
def test_encode_batch_is_cantools_byte_for_byte(data):
    """The compiled packing and the direct can.Message construction against cantools
    and can.Message(...): every slot equal, ADC half-way codes included."""
    import can

    from drake_skin.skin.frames import VOLTS_PER_LSB, SkinFrameCodec

    codec = _codec()
    k = data.draw(st.integers(1, 45))
    volts = st.one_of(st.floats(0.0, 5.0),
                      st.integers(0, 4094).map(lambda c: (c + 0.5) * VOLTS_PER_LSB))
    arr = lambda s: np.array(data.draw(st.lists(s, min_size=k, max_size=k)))  # noqa: E731
    ids = arr(st.sampled_from(codec.can_ids))
    ux, uy, up = arr(volts), arr(volts), arr(volts)
    counter, status = arr(st.integers(0, 15)), arr(st.integers(0, 7))
    t = data.draw(st.floats(0.0, 1e3))
    got = codec.encode_batch(ids, ux, uy, up, counter, status, t)
    slots = [s for s in can.Message.__slots__ if s != "__weakref__"]
    for m, args in zip(got, zip(ids, ux, uy, up, counter, status, strict=True), strict=True):
        ref = codec.encode(*args, t)
        assert type(m) is can.Message
        for s in slots:
            assert getattr(m, s) == getattr(ref, s) and type(getattr(m, s)) is type(
                getattr(ref, s)), s
    assert isinstance(codec, SkinFrameCodec)


def test_encode_batch_raises_as_before():
    codec = _codec()
    ok = dict(ux=[1.0], uy=[1.0], up=[1.0], counter=[0], status=[0], timestamp=0.0)
    with pytest.raises(ValueError, match="not a skin segment"):
        codec.encode_batch([0x7FF], **ok)
    with pytest.raises(ValueError, match="counter must be"):
        codec.encode_batch([codec.can_ids[0]], **{**ok, "counter": [16]})
    with pytest.raises(ValueError, match="u_y = nan"):
        codec.encode_batch([codec.can_ids[0]], **{**ok, "uy": [np.nan]})
    with pytest.raises(ValueError, match="u_p = 5.1"):
        codec.encode_batch([codec.can_ids[0]], **{**ok, "up": [5.1]})


_CODEC = []


def _codec():
    from drake_skin.skin.frames import SkinFrameCodec

    if not _CODEC:
        _CODEC.append(SkinFrameCodec())
    return _CODEC[0]


@pytest.mark.parametrize("overrides, message", [
    ("{sim_skin: {voltage_noise: -0.1}}",
     "sim_skin.voltage_noise: must be a finite number >= 0, got -0.1"),
    ("{sim_skin: {quad_distortion: .nan}}", "sim_skin.quad_distortion: must be a number, got nan"),
    ("{sim_skin: {press_threshold: -1}}", "sim_skin.press_threshold: must be a finite number >= 0"),
    ("{sim_skin: {min_interval: 0}}",
     "sim_skin.min_interval: must be a finite number > 0, got 0.0"),
    ("{sim_skin: {keepalive_period: .inf}}",
     "sim_skin.keepalive_period: must be a finite number > 0, got inf"),
    ("{sim_skin: {dead_segments: [3, 0]}}",
     "sim_skin.dead_segments[1]: must be a whole number >= 1, got 0"),
])
def test_bad_sim_skin_settings_fail_at_load_naming_the_field(overrides, message):
    assert_refused(overrides, message)
