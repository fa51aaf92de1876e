"""Tests of drake_skin.controller.p_controller: limits, base mapping, faults, hold, gripper."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from oracles.p_controller_reference import (
    arm_velocity_step,
    base_twist_from_torque,
    braking_speed,
    rate_limit,
    reanchor,
    reference_tick,
)
from pydrake.common.yaml import yaml_load_typed
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator

from drake_skin.controller.config import ControllerConfig
from drake_skin.controller.p_controller import (
    NUM_STATUS,
    ArmLimits,
    FaultBit,
    ReactiveController,
    Status,
)
from drake_skin.controller.stage import StageSystem
from drake_skin.signals import (
    ARM_SLICE,
    NUM_ARM_JOINTS,
    NUM_ROBOT_DOFS,
    PORT_ARM_DESIRED_STATE,
    PORT_AUTONOMY_VELOCITY,
    PORT_BASE_TWIST,
    PORT_CONTROLLER_ENABLE,
    PORT_CONTROLLER_STATUS,
    PORT_GRIPPER_COMMAND,
    PORT_GRIPPER_REQUEST,
    PORT_JOINT_TORQUES,
    PORT_ROBOT_STATE,
)

ROBOT_SDF = Path(__file__).resolve().parents[2] / "models" / "sdf" / "robot.sdf"
N = NUM_ARM_JOINTS


def uniform_limits(q=1.0, v=1.0, a=4.0) -> ArmLimits:
    return ArmLimits(np.full(N, -q), np.full(N, q), np.full(N, v), np.full(N, a))


class Harness:
    """A controller's system with a context; ``tick`` runs one periodic update."""

    def __init__(self, limits: ArmLimits | None = None, config: ControllerConfig | None = None,
                 *, q0: np.ndarray | None = None):
        self.system = StageSystem(ReactiveController(limits or uniform_limits(), config))
        self.context = self.system.CreateDefaultContext()
        self.q = np.zeros(NUM_ROBOT_DOFS) if q0 is None else np.array(q0, float)
        self.set(np.zeros(NUM_ROBOT_DOFS))
        self.system.ExecuteInitializationEvents(self.context)

    def set(self, tau, x=None):
        self.system.GetInputPort(PORT_JOINT_TORQUES).FixValue(self.context,
                                                              np.asarray(tau, float))
        if x is None:
            x = np.concatenate([self.q, np.zeros(NUM_ROBOT_DOFS)])
        self.system.GetInputPort(PORT_ROBOT_STATE).FixValue(self.context, np.asarray(x, float))

    def fix(self, port: str, value) -> None:
        """Connects the input ``port`` to a fixed value."""
        self.system.GetInputPort(port).FixValue(self.context, value)

    def tick(self, tau=None, x=None):
        if tau is not None:
            self.set(tau, x)
        update = self.system.EvalUniquePeriodicDiscreteUpdate(self.context)
        self.context.get_mutable_discrete_state().SetFrom(update)
        return self.outputs()

    def outputs(self) -> dict[str, np.ndarray]:
        s, c = self.system, self.context
        arm = s.GetOutputPort(PORT_ARM_DESIRED_STATE).Eval(c).copy()
        return {"q_d": arm[:N], "v_d": arm[N:],
                "twist": s.GetOutputPort(PORT_BASE_TWIST).Eval(c).copy(),
                "gap": s.GetOutputPort(PORT_GRIPPER_COMMAND).Eval(c)[0],
                "status": s.GetOutputPort(PORT_CONTROLLER_STATUS).Eval(c)}

    def track(self):
        """Ideal drive: the measured arm q equals q_d."""
        self.q[ARM_SLICE] = self.outputs()["q_d"]


def arm_tau(values) -> np.ndarray:
    tau = np.zeros(NUM_ROBOT_DOFS)
    tau[ARM_SLICE] = values
    return tau


# --------------------------------------------------------------------------- pure math


def test_braking_speed_stops_exactly_at_the_distance():
    a, dt = np.array([4.0, 4.0, 4.0]), 1e-3
    d = np.array([0.0, 0.1, np.inf])
    v = braking_speed(d, a, dt)
    assert v[0] == 0.0 and np.isinf(v[2])
    assert v[1] * dt + v[1] ** 2 / (2 * a[1]) == pytest.approx(0.1)
    assert braking_speed(np.array([-1.0]), np.array([1.0]), dt)[0] == 0.0


def test_reanchor_bounds_the_tracking_error():
    q_d, moved = reanchor(np.array([0.5, 0.0, -0.9] + [0.0] * 5), np.zeros(N), 0.1,
                          uniform_limits())
    np.testing.assert_allclose(q_d[:3], [0.1, 0.0, -0.1])
    assert moved
    assert not reanchor(np.full(N, 0.05), np.zeros(N), 0.1, uniform_limits())[1]


@settings(derandomize=True, max_examples=150, deadline=None)
@given(q_min=arrays(float, N, elements=st.floats(-3.0, -0.1)),
       q_max=arrays(float, N, elements=st.floats(0.1, 3.0)),
       v_max=arrays(float, N, elements=st.floats(0.05, 5.0)),
       a_max=arrays(float, N, elements=st.floats(0.2, 50.0)),
       dt=st.sampled_from([1e-3, 2e-3, 1e-2]),
       demands=arrays(float, (60, N), elements=st.floats(-1e3, 1e3)))
def test_arm_step_keeps_every_limit(q_min, q_max, v_max, a_max, dt, demands):
    """Ideal tracking, adversarial demand: the margin band is never left."""
    limits, margin = ArmLimits(q_min, q_max, v_max, a_max), 0.05
    q, v = np.zeros(N), np.zeros(N)
    for v_des in np.concatenate([demands, np.zeros((20, N))]):
        v_new, q_new, _ = arm_velocity_step(v_des, v, q, limits, margin, dt)
        assert np.all(np.abs(v_new) <= v_max)
        assert np.all(np.abs(v_new - v) <= a_max * dt * (1 + 1e-12))
        np.testing.assert_allclose(q_new, q + v_new * dt, atol=1e-15)
        assert np.all(q_new >= q_min + margin - 1e-12)
        assert np.all(q_new <= q_max - margin + 1e-12)
        q, v = q_new, v_new


def test_arm_step_reports_which_limit_acted():
    limits = uniform_limits(q=1.0, v=1.0, a=4.0)
    assert arm_velocity_step(np.full(N, 0.001), np.zeros(N), np.zeros(N), limits, 0.0,
                             1e-3)[2] == (False, False, False)
    assert arm_velocity_step(np.full(N, 0.1), np.zeros(N), np.zeros(N), limits, 0.0,
                             1e-3)[2] == (False, False, True)
    assert arm_velocity_step(np.full(N, 5.0), np.full(N, 1.0), np.zeros(N), limits, 0.0,
                             1e-3)[2] == (True, False, False)
    assert arm_velocity_step(np.full(N, 1.0), np.full(N, 1.0), np.full(N, 0.99), limits, 0.0,
                             1e-3)[2][1]


def test_rate_limit():
    assert rate_limit(5.0, 0.0, 1.0, 2.0, 0.1) == (pytest.approx(0.2), True, True)
    assert rate_limit(0.1, 0.0, 1.0, 2.0, 0.1) == (0.1, False, False)
    assert rate_limit(-3.0, -0.95, 1.0, 2.0, 0.1) == (-1.0, True, False)


def test_base_twist_forward_and_yaw():
    # Heading 0: a world +x force drives forward; a yaw moment turns.
    assert base_twist_from_torque(np.array([2.0, 0.0, 0.5]), 0.0, 0.1, 0.4, 0.0) == (
        pytest.approx(0.2), pytest.approx(0.2))
    # Heading +90 deg: the base's forward axis is world +y.
    v, w = base_twist_from_torque(np.array([0.0, 3.0, 0.0]), np.pi / 2, 0.1, 0.4, 0.0)
    assert v == pytest.approx(0.3) and w == pytest.approx(0.0)
    v, w = base_twist_from_torque(np.array([3.0, 0.0, 0.0]), np.pi / 2, 0.1, 0.4, 0.0)
    assert v == pytest.approx(0.0, abs=1e-15)


def test_base_sideways_push_turns_the_nearer_end_toward_it():
    k = dict(k_v=0.1, k_omega=0.0, k_lateral=0.5)
    # Pure sideways push toward the base's left (+y at heading 0): front turns left.
    assert base_twist_from_torque(np.array([0.0, 2.0, 0.0]), 0.0, **k) == (0.0, 1.0)
    # Forward-left: drive forward, turn left.
    v, w = base_twist_from_torque(np.array([1.0, 2.0, 0.0]), 0.0, **k)
    assert v > 0 and w > 0
    # Clearly backward-left: reverse, and the rear swings left (omega < 0).
    v, w = base_twist_from_torque(np.array([-2.0, 2.0, 0.0]), 0.0, **k)
    assert v < 0 and w == pytest.approx(-1.0)
    # Off the wheel axis the yaw moment decides: the pushed end turns away from the
    # finger, front half or rear half of a side alike.
    v, w = base_twist_from_torque(np.array([0.0, -2.0, -0.5]), 0.0, **k)  # front, pushed -y
    assert w < 0
    v, w = base_twist_from_torque(np.array([0.0, -2.0, 0.5]), 0.0, **k)  # rear, pushed -y
    assert w > 0
    # Nearly sideways with a small backward part: still the front turns (no flip-flop).
    v, w = base_twist_from_torque(np.array([-0.5, 2.0, 0.0]), 0.0, **k)
    assert v < 0 and w == pytest.approx(1.0)
    # Same in the base frame at another heading: push along the base's right side.
    yaw = 0.7
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0]) * 2.0
    assert base_twist_from_torque(right, yaw, **k)[1] == pytest.approx(-1.0)


# --------------------------------------------------------------------------- the system


def test_outputs_depend_on_state_only():
    system = StageSystem(ReactiveController(uniform_limits()))
    for i in range(system.num_input_ports()):
        for o in range(system.num_output_ports()):
            assert not system.HasDirectFeedthrough(i, o)
    assert system.GetOutputPort(PORT_CONTROLLER_STATUS).size() == NUM_STATUS
    assert [system.get_output_port(i).get_name() for i in range(4)] == [
        "arm.desired_state", "base.twist_command", "gripper.position_command",
        "controller.status"]


def test_initialization_anchors_to_the_measured_state():
    system = StageSystem(ReactiveController(uniform_limits()))
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    q = np.zeros(NUM_ROBOT_DOFS)
    q[ARM_SLICE] = np.linspace(-0.5, 0.5, N)
    q[ARM_SLICE][0] = 1.7  # outside the limit: anchored onto it
    system.GetInputPort(PORT_ROBOT_STATE).FixValue(
        context, np.concatenate([q, np.zeros(NUM_ROBOT_DOFS)]))
    system.GetInputPort(PORT_JOINT_TORQUES).FixValue(context, np.zeros(NUM_ROBOT_DOFS))
    simulator.Initialize()
    arm = system.GetOutputPort(PORT_ARM_DESIRED_STATE).Eval(context)
    np.testing.assert_allclose(arm[:N], np.r_[1.0, q[ARM_SLICE][1:]])
    np.testing.assert_array_equal(arm[N:], 0.0)
    simulator.AdvanceTo(0.0105)  # 11 ticks at 1 kHz, zero torque: nothing moves
    np.testing.assert_allclose(system.GetOutputPort(PORT_ARM_DESIRED_STATE).Eval(context)[:N],
                               np.r_[1.0, q[ARM_SLICE][1:]])


def test_arm_follows_torque_and_decelerates_within_a_max_when_it_ends():
    config = ControllerConfig(arm_gain=[0.5], arm_v_max=[1.0], arm_a_max=[4.0])
    h = Harness(uniform_limits(q=2.0), config)
    tau = arm_tau([0, 0, 1.2, 0, 0, -0.6, 0, 0])  # demands +0.6 and -0.3 rad/s
    q_start = h.outputs()["q_d"].copy()
    v_prev = np.zeros(N)
    for _ in range(300):
        h.track()
        out = h.tick(tau)
        assert np.all(np.abs(out["v_d"] - v_prev) <= 4.0e-3 * (1 + 1e-12))
        v_prev = out["v_d"]
    np.testing.assert_allclose(out["v_d"], 0.5 * tau[ARM_SLICE], atol=1e-12)
    moved = out["q_d"] - q_start
    assert moved[2] > 0.1 and moved[5] < -0.05
    np.testing.assert_array_equal(moved[[0, 1, 3, 4, 6, 7]], 0.0)
    # Torque ends: decelerate at exactly a_max per tick until at rest.
    speeds = []
    for _ in range(200):
        h.track()
        out = h.tick(np.zeros(NUM_ROBOT_DOFS))
        assert np.all(np.abs(out["v_d"] - v_prev) <= 4.0e-3 * (1 + 1e-12))
        v_prev = out["v_d"]
        speeds.append(out["v_d"][2])
    assert speeds[0] == pytest.approx(0.6 - 4e-3)
    assert np.all(np.diff(speeds) <= 0.0) and speeds[-1] == 0.0
    assert speeds.index(0.0) == 149  # 0.6 rad/s / 4 rad/s^2 = 150 ticks
    q_stop = out["q_d"].copy()
    h.track()
    np.testing.assert_array_equal(h.tick()["q_d"], q_stop)


def test_arm_stops_before_the_joint_limit():
    config = ControllerConfig(arm_gain=[10.0], arm_limit_margin=0.02)
    h = Harness(uniform_limits(q=0.5, v=1.0, a=4.0), config)
    for _ in range(1500):
        h.track()
        out = h.tick(arm_tau(np.full(N, 5.0)))
        assert np.all(out["q_d"] <= 0.48 + 1e-12)
    np.testing.assert_allclose(out["q_d"], 0.48, atol=1e-3)
    np.testing.assert_allclose(out["v_d"], 0.0, atol=0.1)
    assert out["status"][Status.ARM_POSITION_SATURATED] > 0


def test_blocked_arm_does_not_wind_up():
    config = ControllerConfig(arm_gain=[1.0], arm_tracking_bound=0.05)
    h = Harness(uniform_limits(q=2.0), config)
    for _ in range(500):  # the measured q never moves
        out = h.tick(arm_tau(np.full(N, 1.0)))
        assert np.all(np.abs(out["q_d"]) <= 0.05 + 1.0e-3 + 1e-12)
    # It reaches the bound after sqrt(2 * 0.05 / 4) = 0.158 s, then stays pinned there.
    np.testing.assert_allclose(out["q_d"], 0.05 + 1.0e-3)
    assert out["status"][Status.ARM_TRACKING_SATURATED] == pytest.approx(500 - 158, abs=2)


def test_non_finite_input_gives_zero_command_and_fault_then_recovers():
    config = ControllerConfig(arm_gain=[0.5], base_k_v=0.2)
    h = Harness(uniform_limits(q=2.0), config)
    tau = arm_tau(np.full(N, 1.0))
    tau[0] = 3.0
    for _ in range(50):
        h.track()
        out = h.tick(tau)
    assert np.all(out["v_d"] > 0) and out["twist"][0] > 0
    frozen = out["q_d"].copy()
    bad = tau.copy()
    bad[4] = np.nan
    out = h.tick(bad)
    np.testing.assert_array_equal(out["q_d"], frozen)
    np.testing.assert_array_equal(out["v_d"], 0.0)
    np.testing.assert_array_equal(out["twist"], 0.0)
    assert out["status"][Status.FAULT] == 1.0
    assert out["status"][Status.FAULT_BITS] == FaultBit.TORQUE
    x = np.zeros(2 * NUM_ROBOT_DOFS)
    x[20] = np.inf
    out = h.tick(tau, x)
    assert out["status"][Status.FAULT_BITS] == FaultBit.STATE
    np.testing.assert_array_equal(out["q_d"], frozen)
    assert out["status"][Status.FAULT_TICKS] == 2
    h.track()
    out = h.tick(tau)  # finite again: resumes from rest
    assert out["status"][Status.FAULT] == 0.0
    np.testing.assert_allclose(out["v_d"], 4.0e-3)
    np.testing.assert_allclose(out["q_d"], frozen + 4.0e-6)


def test_hold_is_a_controlled_stop():
    h = Harness(uniform_limits(q=2.0), ControllerConfig(arm_gain=[0.5]))
    for _ in range(200):
        h.track()
        out = h.tick(arm_tau(np.full(N, 1.0)))
    h.fix(PORT_CONTROLLER_ENABLE, [0.0])
    v_prev = out["v_d"]
    for _ in range(200):
        h.track()
        out = h.tick()
        assert np.all(np.abs(out["v_d"] - v_prev) <= 4e-3 * (1 + 1e-12))
        v_prev = out["v_d"]
    np.testing.assert_array_equal(out["v_d"], 0.0)
    assert out["status"][Status.HELD] == 1.0 and out["status"][Status.FAULT] == 0.0
    h.fix(PORT_CONTROLLER_ENABLE, [1.0])
    assert h.tick()["v_d"][0] > 0.0


def test_gripper_request_is_clamped_and_rate_limited():
    config = ControllerConfig(gripper_gap_min=0.01, gripper_gap_max=0.09,
                              gripper_speed_max=0.1, gripper_initial_gap=0.06)
    h = Harness(config=config)
    assert h.tick()["gap"] == pytest.approx(0.06)  # unconnected: holds the initial gap
    h.fix(PORT_GRIPPER_REQUEST, [0.5])
    gaps = [h.tick()["gap"] for _ in range(400)]
    np.testing.assert_allclose(np.diff(gaps), np.clip(np.diff(gaps), 0.0, 1e-4 + 1e-15))
    assert gaps[-1] == pytest.approx(0.09)
    h.fix(PORT_GRIPPER_REQUEST, [np.nan])
    out = h.tick()
    assert out["gap"] == pytest.approx(0.09)
    assert out["status"][Status.FAULT_BITS] == FaultBit.GRIPPER_REQUEST


def test_base_twist_limits_in_the_system():
    config = ControllerConfig(base_k_v=1.0, base_k_omega=1.0, base_v_max=0.4,
                              base_omega_max=0.6, base_a_max=1.0, base_alpha_max=2.0)
    h = Harness(config=config)
    tau = np.zeros(NUM_ROBOT_DOFS)
    tau[:3] = [10.0, 0.0, -10.0]
    twists = np.array([h.tick(tau)["twist"] for _ in range(1000)])
    np.testing.assert_allclose(twists[-1], [0.4, -0.6])
    steps = np.abs(np.diff(np.vstack([[0, 0], twists]), axis=0))
    assert np.all(steps[:, 0] <= 1e-3 + 1e-15) and np.all(steps[:, 1] <= 2e-3 + 1e-15)
    assert h.outputs()["status"][Status.BASE_VELOCITY_SATURATED] == 1000


limit_strategy = st.tuples(
    arrays(float, N, elements=st.floats(-3.0, -0.2)),
    arrays(float, N, elements=st.floats(0.2, 3.0)),
    arrays(float, N, elements=st.floats(0.05, 5.0)),
    arrays(float, N, elements=st.floats(0.5, 40.0)))
tick_strategy = st.tuples(
    arrays(float, NUM_ROBOT_DOFS, elements=st.floats(-50.0, 50.0)),  # torque
    arrays(float, N, elements=st.floats(-0.3, 0.3)),  # measured offset from q_d
    st.floats(-np.pi, np.pi),  # yaw
    st.sampled_from(["ok"] * 6 + ["nan_tau", "inf_state"]),
)


@settings(derandomize=True, max_examples=60, deadline=None)
@given(limits=limit_strategy, ticks=st.lists(tick_strategy, min_size=5, max_size=40),
       base=st.tuples(st.floats(0.05, 2.0), st.floats(0.05, 3.0), st.floats(0.1, 5.0),
                      st.floats(0.1, 10.0)),
       start=arrays(float, N, elements=st.floats(0.0, 1.0)),
       period=st.sampled_from([1e-3, 1e-2, 5e-2]))
def test_every_limit_holds_for_random_inputs(limits, ticks, base, start, period):
    """Random limits, torques, measured states (off q_d by up to 0.3 rad), start
    positions anywhere in the range (also inside the margin) and faults."""
    limits = ArmLimits(*limits)
    v_max_b, w_max_b, a_b, alpha_b = base
    config = ControllerConfig(period=period, arm_gain=[2.0], base_k_v=1.0, base_k_omega=1.0,
                              base_k_lateral=1.0, base_v_max=v_max_b,
                              base_omega_max=w_max_b, base_a_max=a_b, base_alpha_max=alpha_b)
    q0 = np.zeros(NUM_ROBOT_DOFS)
    q0[ARM_SLICE] = limits.q_min + start * (limits.q_max - limits.q_min)
    h = Harness(limits, config, q0=q0)
    np.testing.assert_allclose(h.outputs()["q_d"], q0[ARM_SLICE])
    dt = config.period
    prev = h.outputs()
    for tau, offset, yaw, kind in ticks:
        x = np.zeros(2 * NUM_ROBOT_DOFS)
        x[ARM_SLICE] = prev["q_d"] + offset
        x[2] = yaw
        tau = tau.copy()
        if kind == "nan_tau":
            tau[np.argmax(np.abs(tau))] = np.nan
        elif kind == "inf_state":
            x[NUM_ROBOT_DOFS + 4] = -np.inf
        out = h.tick(tau, x)
        assert np.all(out["q_d"] >= limits.q_min) and np.all(out["q_d"] <= limits.q_max)
        assert np.all(np.abs(out["v_d"]) <= limits.v_max)
        assert abs(out["twist"][0]) <= v_max_b and abs(out["twist"][1]) <= w_max_b
        if kind == "ok":
            assert out["status"][Status.FAULT] == 0.0
            assert np.all(np.abs(out["v_d"] - prev["v_d"]) <= limits.a_max * dt * (1 + 1e-12))
            assert abs(out["twist"][0] - prev["twist"][0]) <= a_b * dt * (1 + 1e-12)
            assert abs(out["twist"][1] - prev["twist"][1]) <= alpha_b * dt * (1 + 1e-12)
        else:
            assert out["status"][Status.FAULT] == 1.0
            np.testing.assert_array_equal(out["q_d"], prev["q_d"])
            np.testing.assert_array_equal(out["v_d"], 0.0)
            np.testing.assert_array_equal(out["twist"], 0.0)
        assert np.all(np.isfinite(out["q_d"])) and np.all(np.isfinite(out["v_d"]))
        prev = out


def test_config_loads_from_yaml_and_is_validated():
    config = yaml_load_typed(schema=ControllerConfig, data="""
period: 0.002
arm_gain: [1, 2, 3, 4, 5, 6, 7, 8]
base_k_lateral: 0.0
""")
    system = ReactiveController(uniform_limits(), config)
    assert system._dt == 0.002
    with pytest.raises(ValueError, match="arm_gain"):
        ReactiveController(uniform_limits(), ControllerConfig(arm_gain=[1.0, 2.0]))
    with pytest.raises(ValueError, match="arm_limit_margin"):
        ReactiveController(uniform_limits(q=0.01), ControllerConfig(arm_limit_margin=0.02))
    with pytest.raises(ValueError, match="v_max"):
        ArmLimits(np.full(N, -1.0), np.ones(N), np.zeros(N), np.ones(N))


@pytest.mark.skipif(not ROBOT_SDF.exists(), reason="the robot model is not generated yet")
def test_limits_from_the_real_robot():
    from drake_skin.model.robot_model import add_robot

    plant = MultibodyPlant(time_step=0.001)
    add_robot(plant)
    plant.Finalize()
    config = ControllerConfig(arm_v_max=[0.8], arm_a_max=[100.0])
    system = ReactiveController(plant, config)
    lower = plant.GetPositionLowerLimits()[ARM_SLICE]
    np.testing.assert_array_equal(system.limits.q_min, lower)
    np.testing.assert_array_equal(system.limits.v_max,
                                  np.minimum(plant.GetVelocityUpperLimits()[ARM_SLICE], 0.8))
    assert np.all(system.limits.a_max <= 100.0)


def test_huge_but_finite_inputs_are_no_fault():
    """Finite values whose sum overflows are still finite: saturated, not faulted."""
    h = Harness(uniform_limits(q=2.0))
    tau = np.full(NUM_ROBOT_DOFS, 1e308)
    out = h.tick(tau)
    assert out["status"][Status.FAULT] == 0.0 and out["status"][Status.FAULT_BITS] == 0.0
    np.testing.assert_allclose(out["v_d"], 4.0 * 1e-3)  # the acceleration limit's first step
    assert out["status"][Status.ARM_VELOCITY_SATURATED] == 1.0
    tau[3] = -np.inf
    out = h.tick(tau)
    assert out["status"][Status.FAULT_BITS] == FaultBit.TORQUE


# --------------------------------------------------------------------------- the compiled tick


@settings(derandomize=True, max_examples=200, deadline=None)
@given(limits=limit_strategy,
       v_des=arrays(float, N, elements=st.one_of(st.floats(-20.0, 20.0),
                                                 st.sampled_from([0.0, 1e308, -1e308]))),
       v_prev=arrays(float, N, elements=st.floats(-5.0, 5.0)),
       start=arrays(float, N, elements=st.floats(-0.1, 1.1)),
       margin=st.sampled_from([0.0, 0.02, 0.1]), dt=st.sampled_from([1e-3, 1e-2, 5e-2]),
       infinite=st.booleans())
def test_arm_step_kernel_equals_arm_velocity_step(limits, v_des, v_prev, start, margin, dt,
                                                  infinite):
    from drake_skin.controller.p_controller import arm_velocity_step_kernel

    q_min, q_max, v_max, a_max = (np.array(a) for a in limits)
    q_d = q_min + start * (q_max - q_min)
    if infinite:  # a continuous joint
        q_min[0], q_max[0] = -np.inf, np.inf
    arm = ArmLimits(q_min, q_max, v_max, a_max)
    v, q_next, flags = arm_velocity_step(v_des, v_prev, q_d, arm, margin, dt)
    v_out, q_out = np.zeros(N), np.zeros(N)
    bits = arm_velocity_step_kernel(v_des, v_prev, q_d, arm.q_min, arm.q_max, arm.v_max,
                                    arm.a_max, margin, dt, v_out, q_out)
    np.testing.assert_array_equal(v_out, v)
    np.testing.assert_array_equal(q_out, q_next)
    assert (bool(bits & 1), bool(bits & 2), bool(bits & 4)) == flags


@settings(derandomize=True, max_examples=150, deadline=None)
@given(ticks=st.lists(st.tuples(
           arrays(float, NUM_ROBOT_DOFS, elements=st.floats(-50.0, 50.0)),
           arrays(float, N, elements=st.floats(-0.3, 0.3)),
           st.floats(-np.pi, np.pi),
           st.sampled_from(["ok"] * 6 + ["nan_tau", "inf_state", "nan_request", "nan_enable",
                                         "nan_auto", "hold"]),
           st.floats(-0.05, 0.15),
           arrays(float, N + 2, elements=st.floats(-2.0, 2.0))), min_size=3, max_size=20),
       optional=st.tuples(st.booleans(), st.booleans(), st.booleans()),
       anchored=st.booleans())
def test_kernel_tick_equals_the_numpy_reference(ticks, optional, anchored):
    """The stage's compiled tick gives the same state as the numpy reference tick
    (built from the pure functions), bit for bit, for any inputs, faults, hold,
    connected or unconnected optional inputs, and an unanchored start."""
    config = ControllerConfig(arm_gain=[2.0], base_k_lateral=0.3)
    controller = ReactiveController(uniform_limits(q=1.5), config)
    system = StageSystem(controller)
    context = system.CreateDefaultContext()
    with_request, with_enable, with_auto = optional
    system.GetInputPort(PORT_JOINT_TORQUES).FixValue(context, np.zeros(NUM_ROBOT_DOFS))
    system.GetInputPort(PORT_ROBOT_STATE).FixValue(context, np.zeros(2 * NUM_ROBOT_DOFS))
    if anchored:
        system.ExecuteInitializationEvents(context)
    names = [var.name for var in controller.state]  # the discrete groups, in order
    for tau, offset, yaw, kind, request, auto in ticks:
        x = np.zeros(2 * NUM_ROBOT_DOFS)
        x[ARM_SLICE] = system.state_of(context)["arm"][:N] + offset
        x[2] = yaw
        tau, auto = tau.copy(), auto.copy()
        enable = 0.0 if kind == "hold" else 1.0
        if kind == "nan_tau":
            tau[4] = np.nan
        elif kind == "inf_state":
            x[NUM_ROBOT_DOFS + 1] = np.inf
        elif kind == "nan_request":
            request = np.nan
        elif kind == "nan_enable":
            enable = np.nan
        elif kind == "nan_auto":
            auto[9] = np.nan
        system.GetInputPort(PORT_JOINT_TORQUES).FixValue(context, tau)
        system.GetInputPort(PORT_ROBOT_STATE).FixValue(context, x)
        if with_request:
            system.GetInputPort(PORT_GRIPPER_REQUEST).FixValue(context, [request])
        if with_enable:
            system.GetInputPort(PORT_CONTROLLER_ENABLE).FixValue(context, [enable])
        if with_auto:
            system.GetInputPort(PORT_AUTONOMY_VELOCITY).FixValue(context, auto)
        got = system.EvalUniquePeriodicDiscreteUpdate(context)
        before = system.state_of(context)
        want = reference_tick(controller, {name: before[name] for name in names}, tau, x,
                              [request] if with_request else None,
                              [enable] if with_enable else None,
                              auto if with_auto else None)
        assert got.num_groups() == len(names)
        for group, name in enumerate(names):
            np.testing.assert_array_equal(got.get_value(group), want[name])
        context.get_mutable_discrete_state().SetFrom(got)
