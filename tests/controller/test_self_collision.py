"""Self-collision avoidance: force law, wrenches on the real robot, the guard, closed loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from oracles.self_collision_reference import (
    link_wrenches_from_point_forces,
    pair_point_forces,
    repulsion_magnitude,
    self_collision_wrenches,
)
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator

from drake_skin.controller.jacobian_torque import JacobianTransposeTorque
from drake_skin.controller.self_collision.bounds import (
    DISTANCE_RELATIVE_TOLERANCE,
    distance_slack,
    no_pair_shapes,
    pair_approach_bound,
)
from drake_skin.controller.self_collision.cache import PairDistanceCache
from drake_skin.controller.self_collision.config import (
    SelfCollisionConfig,
    validate_self_collision_config,
)
from drake_skin.controller.self_collision.guard import SelfCollisionGuard, largest_safe_scale
from drake_skin.controller.self_collision.guard_tick import GuardStatus
from drake_skin.controller.self_collision.model import (
    LinkPairDistances,
    RobotCollisionModel,
    closest_per_link_pair,
)
from drake_skin.controller.self_collision.repulsion import (
    SelfCollisionWrenches,
    self_collision_wrench_numbers,
)
from drake_skin.controller.stage import StageSystem
from drake_skin.errors import ConfigError
from drake_skin.model import robot_model
from drake_skin.run.builder import build_controller, build_diagram
from drake_skin.scenario import load_scenario
from drake_skin.signals import (
    ARM_SLICE,
    BASE_SLICE,
    NUM_ARM_JOINTS,
    NUM_ROBOT_DOFS,
    PORT_ARM_DESIRED_STATE,
    PORT_BASE_TWIST,
    PORT_JOINT_TORQUES,
    PORT_ROBOT_STATE,
    PORT_SELF_COLLISION_DISTANCE,
    PORT_SELF_COLLISION_STATUS,
    PORT_SELF_COLLISION_WRENCHES,
)

CONFIG = SelfCollisionConfig()
DEFAULT_ARM = [0.0, 0.6, 0.0, 1.2, 0.0, 0.6, 0.0, 0.0]
ELBOW_FOLDED = [0.0, 0.6, 0.0, 1.9, 0.0, 0.6, 0.0, 0.0]  # forearm 15.5 mm from the upper arm
OVER_PLATFORM = [0.0, 1.8, 0.0, 1.2, 0.0, 0.6, 0.0, 0.0]  # upper arm 8.4 mm over the platform
ARM_GAIN = 0.2  # ControllerConfig.arm_gain: q_dot = K tau


def robot_q(arm, finger: float = 0.03) -> np.ndarray:
    q = np.zeros(NUM_ROBOT_DOFS)
    q[ARM_SLICE] = arm
    q[11:] = finger
    return q


@pytest.fixture(scope="module")
def model() -> RobotCollisionModel:
    return RobotCollisionModel(ignored_pairs=CONFIG.ignored_pairs)


@pytest.fixture(scope="module")
def kinematics() -> MultibodyPlant:
    plant = MultibodyPlant(time_step=1e-3)
    robot_model.add_robot(plant)
    plant.Finalize()
    return plant


# --------------------------------------------------------------------------- force law


def test_repulsion_is_zero_at_and_beyond_the_influence_distance():
    d = np.array([0.04, 0.0400001, 0.05, 1.0, np.inf])
    assert np.array_equal(repulsion_magnitude(d, 0.04, 0.5, 40.0), np.zeros(5))
    # Continuous at d_influence: no jolt when a pair enters the zone.
    assert repulsion_magnitude(0.04 - 1e-9, 0.04, 0.5, 40.0) < 1e-6


def test_repulsion_values_and_saturation():
    f = repulsion_magnitude(np.array([0.03, 0.02, 0.01, 0.005, 0.0, -0.01, np.nan]),
                            0.04, 0.5, 40.0)
    np.testing.assert_allclose(f[:3], [0.5 * (1 / 0.03 - 25), 12.5, 37.5])
    assert np.array_equal(f[3:], [40.0, 40.0, 40.0, 0.0])  # saturated; contact; NaN -> 0


def test_repulsion_is_monotonic_in_distance():
    d = np.linspace(-0.01, 0.06, 2001)
    f = repulsion_magnitude(d, 0.04, 0.5, 40.0)
    assert np.all(np.diff(f) <= 0.0)  # closer never pushes less
    inside = (d > 0.5 / (40.0 + 0.5 / 0.04)) & (d < 0.04)  # between saturation and edge
    assert np.all(np.diff(f[inside]) < 0.0)


@settings(max_examples=60, deadline=None)
@given(d_influence=st.floats(0.005, 0.2), gain=st.floats(0.0, 10.0),
       force_max=st.floats(0.0, 500.0),
       d=st.lists(st.floats(-0.1, 0.3), min_size=2, max_size=20))
def test_repulsion_bounded_and_monotonic_for_any_parameters(d_influence, gain, force_max, d):
    d = np.sort(np.asarray(d))
    f = repulsion_magnitude(d, d_influence, gain, force_max)
    assert np.all((f >= 0.0) & (f <= force_max))
    assert np.all(np.diff(f) <= 1e-12)
    assert np.all(f[d >= d_influence] == 0.0)


# --------------------------------------------------------------------------- pure helpers


def test_closest_per_link_pair_keeps_the_minimum_of_each_unordered_pair():
    link_a = np.array([3, 5, 3, 0, 2, 0])
    link_b = np.array([5, 3, 5, 3, 0, 3])
    distance = np.array([0.03, 0.01, 0.02, 0.05, 0.04, 0.045])
    keep = closest_per_link_pair(link_a, link_b, distance)
    assert sorted(keep.tolist()) == [1, 4, 5]  # {3,5}: 0.01; {0,2}: 0.04; {0,3}: 0.045


def test_pair_forces_are_equal_and_opposite_in_the_world():
    rng = np.random.default_rng(1)
    from pydrake.math import RotationMatrix

    R_WA = np.array([RotationMatrix.MakeZRotation(0.7).matrix()])
    R_WB = np.array([RotationMatrix.MakeXRotation(-1.2).matrix()])
    n = rng.normal(size=(1, 3))
    n /= np.linalg.norm(n)
    f_A, f_B = pair_point_forces(np.array([7.0]), n, R_WA, R_WB)
    np.testing.assert_allclose(R_WA[0] @ f_A[0], 7.0 * n[0], atol=1e-12)  # A pushed along n
    np.testing.assert_allclose(R_WB[0] @ f_B[0], -7.0 * n[0], atol=1e-12)  # B against it


def test_point_forces_to_link_wrenches():
    point = np.array([[0.1, 0, 0], [-0.1, 0, 0], [0, 0, 0.2]])
    force = np.array([[0, 0, 1.0], [0, 0, 1.0], [3.0, 0, 0]])
    p, wrench, active = link_wrenches_from_point_forces(3, np.array([0, 0, 2]), point, force)
    np.testing.assert_allclose(p[0], [0, 0, 0])  # mean of the two points
    np.testing.assert_allclose(wrench[0], [0, 0, 0, 0, 0, 2.0])  # moments cancel about p
    np.testing.assert_allclose(p[2], [0, 0, 0.2])
    np.testing.assert_allclose(wrench[2], [0, 0, 0, 3.0, 0, 0])  # one force: no moment
    assert active.tolist() == [True, False, True]


def test_largest_safe_scale_bisects_to_the_boundary():
    calls = []

    def is_safe(s):
        calls.append(s)
        return s <= 0.3

    s = largest_safe_scale(is_safe, 6)
    assert 0.3 - 2 ** -6 <= s <= 0.3
    assert calls[0] == 1.0 and len(calls) == 7
    assert largest_safe_scale(lambda s: True, 6) == 1.0
    assert largest_safe_scale(lambda s: s == 0.0, 4) == 0.0


def test_distance_slack_bounds_the_distance_change(model):
    reach = model.joint_reach
    assert distance_slack(reach, np.zeros(8)) == 0.0
    error = np.array([0.001, -0.002, 0, 0, 0, 0, 0, 0.003])
    assert distance_slack(reach, error) == pytest.approx(
        2 * (0.001 * reach[0] + 0.002 * reach[1] + 0.003 * reach[7]))
    # It really bounds the change, here for random 20 mrad errors near the platform.
    rng = np.random.default_rng(3)
    context = model.create_context()
    q = robot_q(OVER_PLATFORM)
    d0 = model.min_distance(context, q, 0.2)
    for _ in range(20):
        e = rng.uniform(-0.02, 0.02, 8)
        q2 = q.copy()
        q2[ARM_SLICE] += e
        assert abs(model.min_distance(context, q2, 0.2) - d0) <= distance_slack(reach, e)


def test_config_validation():
    validate_self_collision_config(SelfCollisionConfig())
    for bad in ({"d_min": 0.05}, {"gain": -1.0}, {"d_influence": 0.0},
                {"bisection_steps": 0}, {"query_period": -1e-3},
                {"ignored_pairs": [["arm_link1"]]}):
        with pytest.raises(ConfigError):
            validate_self_collision_config(SelfCollisionConfig(**bad))
    with pytest.raises(ConfigError, match="no robot link 'elbow'"):
        RobotCollisionModel(ignored_pairs=[["elbow", "arm_link3"]])


# --------------------------------------------------------------------------- the model


def test_model_links_and_reach(model):
    assert model.body_names == robot_model.ROBOT_BODIES
    reach = model.joint_reach
    assert 1.2 < reach[0] < 1.6  # the straight arm is about 1.3 m long
    assert np.all(np.diff(reach) < 0.0) and 0.1 < reach[-1] < 0.3  # the wrist: the gripper


def test_default_pose_has_nothing_within_the_influence_distance(model):
    context = model.create_context()
    q = robot_q(DEFAULT_ARM)
    assert len(model.link_pair_distances(context, q, CONFIG.d_influence).distance) == 0
    assert model.min_distance(context, q, CONFIG.d_influence) == math.inf
    # What is near at the default pose (documented in the module docstring).
    pairs = model.link_pair_distances(context, q, 0.08)
    near = {(model.body_names[a], model.body_names[b]): d
            for a, b, d in zip(pairs.link_a, pairs.link_b, pairs.distance, strict=True)}
    assert set(near) == {("arm_link3", "arm_link5"), ("arm_link7", "gripper_palm"),
                         ("arm_link5", "arm_link7")}
    assert near[("arm_link3", "arm_link5")] == pytest.approx(0.0431, abs=5e-4)
    assert near[("arm_link7", "gripper_palm")] == pytest.approx(0.060, abs=5e-4)


def test_link_hulls_match_the_detailed_geometry(model):
    detailed = RobotCollisionModel(ignored_pairs=CONFIG.ignored_pairs, link_hulls=False)
    c_hull, c_detailed = model.create_context(), detailed.create_context()
    rng = np.random.default_rng(7)
    poses = [DEFAULT_ARM, ELBOW_FOLDED, OVER_PLATFORM, [0, 0, 0, 0, 0, 0, 0, 2.0]]
    poses += [rng.uniform(-1.9, 1.9, 8) for _ in range(6)]
    for arm in poses:
        q = robot_q(arm)
        d_hull = model.min_distance(c_hull, q, 0.1)
        d_detailed = detailed.min_distance(c_detailed, q, 0.1)
        if math.isinf(d_detailed):
            assert d_hull > 0.09
            continue
        assert d_hull <= d_detailed + 1e-6  # the hull contains the link: conservative
        assert d_detailed - d_hull < 1e-3, arm


def test_gripper_internal_pairs_are_ignored(model):
    closed = robot_q(DEFAULT_ARM, finger=0.0)  # pads touching: by design, not a collision
    raw = RobotCollisionModel(ignored_pairs=[])
    assert raw.min_distance(raw.create_context(), closed, 0.05) < 1e-3
    assert model.min_distance(model.create_context(), closed, 0.05) > 0.04


def _torques(kinematics, wrenches, q) -> np.ndarray:
    jt = StageSystem(JacobianTransposeTorque(kinematics, "robot",
                                             wrench_input_names=["self_collision"]))
    context = jt.CreateDefaultContext()
    jt.GetInputPort(PORT_ROBOT_STATE).FixValue(context,
                                               np.concatenate([q, np.zeros(NUM_ROBOT_DOFS)]))
    jt.GetInputPort(jt.stage.wrench_input_names[0]).FixValue(context, wrenches)
    return np.asarray(jt.GetOutputPort(PORT_JOINT_TORQUES).Eval(context))


@pytest.mark.parametrize("arm, links", [
    (ELBOW_FOLDED, {"arm_link3", "arm_link5"}),
    (OVER_PLATFORM, {"platform", "arm_link1", "arm_link2", "arm_link3"}),
])
def test_wrenches_push_the_near_links_apart(model, kinematics, arm, links):
    context = model.create_context()
    q = robot_q(arm)
    pairs = model.link_pair_distances(context, q, CONFIG.d_influence)
    wrenches = self_collision_wrenches(pairs, model.body_names, CONFIG)
    names = {n for n, on in zip(wrenches.body_names, wrenches.active, strict=True) if on}
    assert names == links  # exactly the links of the near pairs
    # Each pair's force is bounded by the saturation (a link sums its pairs').
    per_link = np.linalg.norm(wrenches.wrench[:, 3:], axis=1)
    assert np.all(per_link <= CONFIG.force_max * len(pairs.distance) + 1e-9)
    tau = _torques(kinematics, wrenches, q)
    # Internal forces: nothing on the platform's x / y / yaw.
    np.testing.assert_allclose(tau[BASE_SLICE], 0.0, atol=1e-9)
    assert np.linalg.norm(tau[ARM_SLICE]) > 1.0
    # q_dot = K tau opens the gap (finite differences over 10 ms).
    q_dot = np.zeros(NUM_ROBOT_DOFS)
    q_dot[ARM_SLICE] = ARM_GAIN * tau[ARM_SLICE]
    d0 = model.min_distance(context, q, CONFIG.d_influence)
    for h in (1e-3, 1e-2):
        d1 = model.min_distance(context, q + h * q_dot, CONFIG.d_influence)
        assert d1 > d0 + 1e-5
    # ... and the opposite motion closes it.
    assert model.min_distance(context, q - 1e-2 * q_dot, CONFIG.d_influence) < d0


def test_elbow_wrench_magnitude_and_joints(model, kinematics):
    context = model.create_context()
    q = robot_q(ELBOW_FOLDED)
    pairs = model.link_pair_distances(context, q, CONFIG.d_influence)
    assert pairs.distance == pytest.approx([0.0155], abs=5e-4)
    wrenches = self_collision_wrenches(pairs, model.body_names, CONFIG)
    expected = float(repulsion_magnitude(pairs.distance[0], 0.04, 0.5, 40.0))  # ~19.8 N
    forces = np.linalg.norm(wrenches.wrench[wrenches.active][:, 3:], axis=1)
    np.testing.assert_allclose(forces, [expected, expected])
    tau = _torques(kinematics, wrenches, q)
    # Only the joints between the two links move: arm_joint4 opens (tau < 0); the
    # joints proximal to both (1-3) feel nothing.
    np.testing.assert_allclose(tau[3:6], 0.0, atol=1e-9)
    assert tau[6] < -1.0


def test_wrench_system_holds_its_query_in_state(model):
    system = StageSystem(SelfCollisionWrenches(model, CONFIG))
    wrenches_output = system.GetOutputPort(PORT_SELF_COLLISION_WRENCHES)
    distance_output = system.GetOutputPort(PORT_SELF_COLLISION_DISTANCE)
    context = system.CreateDefaultContext()
    fixed = system.GetInputPort(PORT_ROBOT_STATE).FixValue(context, np.concatenate(
        [robot_q(ELBOW_FOLDED), np.zeros(NUM_ROBOT_DOFS)]))
    system.ExecuteInitializationEvents(context)
    value = wrenches_output.Eval(context)
    assert value.active.sum() == 2
    d, n = distance_output.Eval(context)
    assert d == pytest.approx(0.0155, abs=5e-4) and n == 1
    # A new measured state changes nothing until the next periodic update (held).
    fixed.GetMutableData().get_mutable_value().SetFromVector(
        np.concatenate([robot_q(DEFAULT_ARM), np.zeros(NUM_ROBOT_DOFS)]))
    assert wrenches_output.Eval(context).active.sum() == 2
    simulator = Simulator(system, context)
    simulator.AdvanceTo(CONFIG.query_period)
    assert not wrenches_output.Eval(context).active.any()
    assert distance_output.Eval(context)[0] == math.inf
    # Non-finite q: no wrenches, NaN distance.
    fixed.GetMutableData().get_mutable_value().SetFromVector(np.full(2 * NUM_ROBOT_DOFS, np.nan))
    simulator.AdvanceTo(2 * CONFIG.query_period)
    assert not wrenches_output.Eval(context).active.any()
    assert math.isnan(distance_output.Eval(context)[0])


# --------------------------------------------------------------------------- the guard


class GuardBench:
    """A guard (``guard``, its system ``system``) with fixed inputs, stepped one
    control tick at a time."""

    def __init__(self, model, arm, config=CONFIG):
        self.guard = SelfCollisionGuard(model, config, period=1e-3)
        self.system = StageSystem(self.guard)
        self.context = self.system.CreateDefaultContext()
        self.q = robot_q(arm)
        self.state = self.system.GetInputPort(PORT_ROBOT_STATE).FixValue(
            self.context, np.concatenate([self.q, np.zeros(NUM_ROBOT_DOFS)]))
        self.system.ExecuteInitializationEvents(self.context)  # set-point = measured q

    def tick(self, q_c, v_c, twist=(0.3, -0.2)):
        g = self.system
        g.GetInputPort(PORT_ARM_DESIRED_STATE).FixValue(self.context,
                                                        np.concatenate([q_c, v_c]))
        g.GetInputPort(PORT_BASE_TWIST).FixValue(self.context, np.asarray(twist, float))
        update = g.EvalUniquePeriodicDiscreteUpdate(self.context)
        self.context.get_mutable_discrete_state().SetFrom(update)
        arm = np.asarray(g.GetOutputPort(PORT_ARM_DESIRED_STATE).Eval(self.context))
        return (arm[:NUM_ARM_JOINTS], arm[NUM_ARM_JOINTS:],
                np.asarray(g.GetOutputPort(PORT_BASE_TWIST).Eval(self.context)),
                np.asarray(g.GetOutputPort(PORT_SELF_COLLISION_STATUS).Eval(self.context)))

    def distance(self, model, q_arm, reach=0.04):
        q = self.q.copy()
        q[ARM_SLICE] = q_arm
        return model.min_distance(model.create_context(), q, reach)


def test_guard_passes_a_safe_command_unchanged(model):
    bench = GuardBench(model, DEFAULT_ARM)
    v = np.array([0.0, 0.5, 0.0, 1.0, 0.0, -0.5, 0.2, 0.0])
    q_c = bench.q[ARM_SLICE] + v * 1e-3
    q, v_out, twist, status = bench.tick(q_c, v)
    assert np.array_equal(q, q_c) and np.array_equal(v_out, v)
    assert np.array_equal(twist, [0.3, -0.2])
    assert status[GuardStatus.SCALE] == 1.0 and status[GuardStatus.SCALED_TICKS] == 0
    assert bench.guard.queries == 1  # far from everything: one query per tick


def test_guard_scales_a_command_that_would_bring_links_below_d_min(model):
    arm = [0.0, 0.6, 0.0, 1.8, 0.0, 0.6, 0.0, 0.0]  # elbow: forearm 23 mm from the upper arm
    bench = GuardBench(model, arm)
    d_start = bench.distance(model, bench.q[ARM_SLICE])
    assert d_start == pytest.approx(0.023, abs=1e-3)
    v = np.zeros(NUM_ARM_JOINTS)
    v[3] = 1.0  # fold the elbow at 1 rad/s ...
    q_c = bench.q[ARM_SLICE] + 0.01 * v  # ... the set-point 10 mrad ahead this tick
    gain = 1.0 + CONFIG.lookahead / 1e-3  # the step extrapolated over the lookahead
    unguarded = bench.distance(model, bench.q[ARM_SLICE] + gain * (q_c - bench.q[ARM_SLICE]))
    assert unguarded < CONFIG.d_min  # where the command leads within the lookahead
    q, v_out, twist, status = bench.tick(q_c, v)
    s = status[GuardStatus.SCALE]
    assert 0.0 < s < 1.0 and status[GuardStatus.SCALED_TICKS] == 1
    np.testing.assert_allclose(q, bench.q[ARM_SLICE] + s * (q_c - bench.q[ARM_SLICE]))
    np.testing.assert_allclose(v_out, s * v)
    assert np.array_equal(twist, [0.3, -0.2])  # the base is not scaled
    # The issued set-point, extrapolated over the lookahead, keeps d_min + margin.
    extrapolated = bench.q[ARM_SLICE] + gain * (q - bench.q[ARM_SLICE])
    assert bench.distance(model, extrapolated) >= CONFIG.d_min + CONFIG.compliance_margin
    assert status[GuardStatus.MIN_DISTANCE] >= CONFIG.d_min
    # The controller keeps running ahead: the set-point approaches the boundary
    # (rate-limited, decelerating) and never crosses it.
    lowest = math.inf
    for k in range(2, 80):
        q, _, _, status = bench.tick(bench.q[ARM_SLICE] + 0.01 * k * v, v)
        lowest = min(lowest, bench.distance(model, q))
    bound = CONFIG.d_min + CONFIG.compliance_margin
    assert bound <= lowest < bound + 5e-4
    assert status[GuardStatus.LOWEST_DISTANCE] >= CONFIG.d_min


def test_guard_holds_when_already_inside_and_lets_the_arm_move_out(model):
    arm = [0.0, 0.6, 0.0, 1.95, 0.0, 0.6, 0.0, 0.0]  # 12 mm: already inside d_min
    bench = GuardBench(model, arm)
    q0 = bench.q[ARM_SLICE].copy()
    fold = np.zeros(NUM_ARM_JOINTS)
    fold[3] = 0.5
    q, v_out, _, status = bench.tick(q0 + fold * 1e-3, fold)
    assert np.array_equal(q, q0) and np.array_equal(v_out, np.zeros(NUM_ARM_JOINTS))
    assert status[GuardStatus.HELD_TICKS] == 1
    assert status[GuardStatus.THRESHOLD] == pytest.approx(bench.distance(model, q0), abs=1e-9)
    # Opening the elbow increases the distance: passed at once.
    q, v_out, _, status = bench.tick(q0 - fold * 1e-3, -fold)
    np.testing.assert_array_equal(q, q0 - fold * 1e-3)
    np.testing.assert_array_equal(v_out, -fold)
    assert status[GuardStatus.SCALE] == 1.0


def test_guard_rejoins_the_controller_rate_limited_after_holding(model):
    arm = [0.0, 0.6, 0.0, 1.85, 0.0, 0.6, 0.0, 0.0]  # 19 mm
    bench = GuardBench(model, arm)
    q0 = bench.q[ARM_SLICE].copy()
    deep = q0.copy()
    deep[3] += 0.05  # the controller's set-point ran 50 mrad ahead
    q, _, _, _ = bench.tick(deep, np.zeros(NUM_ARM_JOINTS))
    np.testing.assert_array_equal(q, q0)  # held
    # The controller comes back to a safe set-point 30 mrad out: rejoined at
    # recovery_speed (0.5 rad/s = 0.5 mrad per tick), never in one jump.
    safe = q0.copy()
    safe[3] -= 0.03
    previous = q0
    for k in range(80):  # noqa: B007 (k is checked after the loop)
        q, _, _, status = bench.tick(safe, np.zeros(NUM_ARM_JOINTS))
        assert np.max(np.abs(q - previous)) <= CONFIG.recovery_speed * 1e-3 + 1e-12
        previous = q
        if np.array_equal(q, safe):
            break
    assert np.array_equal(q, safe) and 55 <= k <= 62
    q, _, _, _ = bench.tick(safe - 1e-3, np.full(NUM_ARM_JOINTS, -1.0))
    np.testing.assert_array_equal(q, safe - 1e-3)  # recovered: pass-through again


def test_guard_stops_on_non_finite_input(model):
    bench = GuardBench(model, DEFAULT_ARM)
    q0 = bench.q[ARM_SLICE].copy()
    bench.tick(q0 + 1e-3, np.ones(NUM_ARM_JOINTS))
    bench.state.GetMutableData().get_mutable_value().SetAtIndex(4, np.nan)
    q, v_out, twist, status = bench.tick(q0 + 2e-3, np.ones(NUM_ARM_JOINTS))
    np.testing.assert_array_equal(q, q0 + 1e-3)  # the last set-point, held
    assert not v_out.any() and not twist.any() and status[GuardStatus.FAULT_TICKS] == 1


# --------------------------------------------------------------------------- diagram


def test_controller_ports_with_and_without_self_collision():
    with_it = build_controller(load_scenario())
    names = {with_it.get_output_port(i).get_name() for i in range(with_it.num_output_ports())}
    assert {PORT_SELF_COLLISION_WRENCHES, PORT_SELF_COLLISION_DISTANCE,
            PORT_SELF_COLLISION_STATUS} <= names
    without = build_controller(load_scenario(overrides="{self_collision: {enabled: false}}"))
    names = {without.get_output_port(i).get_name() for i in range(without.num_output_ports())}
    assert not any(n.startswith("self_collision.") for n in names)
    jt = with_it.GetSubsystemByName("jacobian_transpose")
    assert list(jt.stage.wrench_input_names) == ["skin", "self_collision"]
    assert [jt.get_input_port(i).get_name() for i in range(1, jt.num_input_ports())] == [
        "skin", "self_collision"]
    assert with_it.HasSubsystemNamed("self_collision_guard")
    assert with_it.HasSubsystemNamed("self_collision_wrenches")
    assert not without.HasSubsystemNamed("self_collision_guard")
    assert not without.HasSubsystemNamed("self_collision_wrenches")


def _closed_loop(overrides: str | None) -> dict:
    """Run the bundled self_collision scenario; the smallest distance between any
    two robot links, measured from the station's SceneGraph every 10 ms."""
    scenario = load_scenario("self_collision", overrides=overrides)
    built = build_diagram(scenario)
    diagram = built.diagram
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    plant = built.plant
    robot = plant.GetModelInstanceByName("robot")
    inspector = built.station.GetSubsystemByName("scene_graph").model_inspector()

    def body(g):
        return plant.GetBodyFromFrameId(inspector.GetFrameId(g))

    # Every robot pair the plant does not filter (joint-adjacent ones): the
    # gripper-internal pairs included (4 cm and 6 cm apart here, never < d_min).
    lowest, where = math.inf, None
    query = diagram.GetOutputPort("sim.query_object")
    has_status = diagram.HasOutputPort(PORT_SELF_COLLISION_STATUS)
    largest_force = 0.0
    for t in np.arange(0.01, scenario.duration + 1e-9, 0.01):
        simulator.AdvanceTo(t)
        for r in query.Eval(context).ComputeSignedDistancePairwiseClosestPoints(0.05):
            a, b = body(r.id_A), body(r.id_B)
            if a.model_instance() == robot and b.model_instance() == robot \
                    and r.distance < lowest:
                lowest, where = r.distance, (round(t, 2), {a.name(), b.name()})
        if diagram.HasOutputPort(PORT_SELF_COLLISION_WRENCHES):
            w = diagram.GetOutputPort(PORT_SELF_COLLISION_WRENCHES).Eval(context)
            largest_force = max(largest_force, float(np.abs(w.wrench[:, 3:]).max()))
    status = (np.asarray(diagram.GetOutputPort(PORT_SELF_COLLISION_STATUS).Eval(context))
              if has_status else None)
    x = diagram.GetOutputPort("robot.state_measured").Eval(context)
    return {"lowest": lowest, "where": where, "status": status, "force": largest_force,
            "q_arm": np.asarray(x[ARM_SLICE])}


@pytest.mark.slow
def test_closed_loop_avoidance_keeps_d_min_while_the_hand_pushes():
    result = _closed_loop(None)
    # Measured in the station plant: never closer than d_min (measured 20.7 mm).
    assert result["lowest"] >= CONFIG.d_min, result
    assert result["where"][1] == {"platform", "arm_link3"}
    status = result["status"]
    assert status[GuardStatus.SCALED_TICKS] > 100  # the guard held the arm back ...
    assert result["force"] > 10.0  # ... and the repulsion pushed (14 N measured)
    assert status[GuardStatus.LOWEST_DISTANCE] >= CONFIG.d_min
    # The hand let go: the arm rests clear of the platform again.
    assert 1.5 < result["q_arm"][1] < 1.76


@pytest.mark.slow
def test_closed_loop_without_avoidance_the_push_crosses_d_min():
    result = _closed_loop("{self_collision: {enabled: false}}")
    assert result["lowest"] < CONFIG.d_min - 0.01, result  # measured 6.0 mm
    assert result["where"][1] == {"platform", "arm_link3"}


@pytest.mark.slow
def test_closed_loop_repulsion_alone_cushions_but_does_not_hold():
    result = _closed_loop("{self_collision: {guard: false}}")
    # The saturated skin push (50 N) beats the 40 N repulsion: it needs the guard,
    # but the cushion keeps the arm well clear of the unprotected 6.0 mm.
    assert 0.01 < result["lowest"] < CONFIG.d_min, result  # measured 13.6 mm


# --------------------------------------------------------------------------- Lipschitz bound

_ARM_POSE = st.lists(st.floats(-1.9, 1.9), min_size=8, max_size=8)
_STEP = st.lists(st.floats(-1.0, 1.0), min_size=13, max_size=13)


@settings(max_examples=40, deadline=None)
@given(arm=_ARM_POSE, finger=st.floats(0.0, 0.05), direction=_STEP,
       size=st.sampled_from([1e-4, 1e-3, 1e-2, 0.1]))
def test_pair_levers_bound_every_pair_distance_change(model, arm, finger, direction, size):
    cache = PairDistanceCache(model)
    q0 = robot_q(arm, finger)
    q1 = q0 + size * np.asarray(direction)
    q1[11:] = np.clip(q1[11:], 0.0, 0.05)
    query0 = model._query(cache.context, q0)
    d0 = np.array([query0.ComputeSignedDistancePairClosestPoints(*p).distance
                   for p in model.geometry_pairs])
    query1 = model._query(cache.context, q1)
    d1 = np.array([query1.ComputeSignedDistancePairClosestPoints(*p).distance
                   for p in model.geometry_pairs])
    bound = pair_approach_bound(model.pair_levers, np.tile(q0, (len(d0), 1)), q1)
    # What the cache relies on, with its allowance for Drake's own distance
    # error: distances trusted up to the reference range, less 2 %.
    reach = PairDistanceCache.reference_range
    d0, d1 = np.minimum(d0, reach), np.minimum(d1, reach)
    for a, b in ((d0, d1), (d1, d0)):
        assert np.all(b >= a - DISTANCE_RELATIVE_TOLERANCE * np.abs(a) - bound - 1e-5)


@settings(max_examples=40, deadline=None)
@given(arm=_ARM_POSE, direction=_STEP, size=st.sampled_from([1e-5, 1e-4, 1e-3, 1e-2]),
       max_distance=st.sampled_from([0.02, 0.021, 0.04, 0.06]))
def test_cache_skips_only_what_a_real_query_confirms(model, arm, direction, size,
                                                     max_distance):
    cache = PairDistanceCache(model)
    context = model.create_context()
    q = robot_q(arm)
    for k in range(4):  # a short walk: every step either skipped or queried
        assert cache.min_distance(q, max_distance) == model.min_distance(context, q,
                                                                         max_distance)
        q = q + size * (k + 1) * np.asarray(direction)
        q[11:] = np.clip(q[11:], 0.0, 0.05)
        if not cache.possibly_within(q, max_distance):
            # "Skip": a real query finds no pair within the range (nor near it).
            assert model.min_distance(context, q, max_distance + 1e-6) == math.inf


def test_cache_answers_like_the_pairwise_query(model):
    cache = PairDistanceCache(model)
    context = model.create_context()
    rng = np.random.default_rng(11)
    q = robot_q(OVER_PLATFORM)
    for _ in range(30):
        q = q + rng.normal(scale=2e-3, size=NUM_ROBOT_DOFS)
        for reach in (0.021, 0.04):
            assert cache.min_distance(q, reach) == model.min_distance(context, q, reach)
        a = cache.link_pair_distances(q, 0.04)
        b = model.link_pair_distances(context, q, 0.04)
        order_a = np.lexsort((a.link_b, a.link_a))
        order_b = np.lexsort((b.link_b, b.link_a))
        for name in ("link_a", "link_b", "distance", "point_a", "point_b", "normal"):
            np.testing.assert_array_equal(getattr(a, name)[order_a], getattr(b, name)[order_b])
    assert cache.skipped == 0 or cache.queries < 60  # some answered by pair queries or skips


def test_far_from_everything_the_cache_skips_the_query(model):
    cache = PairDistanceCache(model)
    q = robot_q(DEFAULT_ARM)
    assert cache.min_distance(q, 0.04) == math.inf and cache.queries == 1
    for k in range(20):
        q[ARM_SLICE] += 1e-5 * (-1) ** k
        assert cache.min_distance(q, 0.04) == math.inf
    assert cache.queries == 1 and cache.skipped == 20


def _drake_distances(model, context, q) -> np.ndarray:
    query = model._query(context, q)
    return np.array([query.ComputeSignedDistancePairClosestPoints(*p).distance
                     for p in model.geometry_pairs])


@pytest.fixture(scope="module")
def detailed_model() -> RobotCollisionModel:
    return RobotCollisionModel(ignored_pairs=CONFIG.ignored_pairs, link_hulls=False)


@settings(max_examples=40, deadline=None)
@given(arm=_ARM_POSE, finger=st.floats(0.0, 0.05), base=st.floats(-3.0, 3.0),
       direction=_STEP, size=st.sampled_from([0.0, 1e-3, 1e-2, 0.1]))
def test_separation_bound_never_exceeds_the_distance(model, arm, finger, base, direction,
                                                     size):
    # With the centroid line alone, and with the normals of a query at a pose
    # ``size`` away (the cache's situation): a lower bound of Drake's distance.
    q0 = robot_q(arm, finger)
    q0[2] = base
    q1 = q0 + size * np.asarray(direction)
    q1[11:] = np.clip(q1[11:], 0.0, 0.05)
    cache = PairDistanceCache(model)
    cache.min_distance(q0, math.inf)  # one pairwise query: every pair's normal
    assert np.isfinite(cache.n_ref).all()
    d1 = _drake_distances(model, cache.context, q1)
    assert np.all(model.separation_bounds(q1) <= d1 + 1e-9)
    with_normals = model.separation_bounds(q1, cache.n_ref)
    assert np.all(with_normals <= d1 + 1e-9)
    if size == 0.0:
        # The normal of the very pose makes the bound tight, not exact: along
        # Drake's own normal it has come out 0.02 mm under a 4.1 cm distance and
        # 0.3 mm under a 5.5 mm one (5 %); a useful bound stays within 10 %.
        near = (d1 > 0) & (d1 < 0.05)
        assert np.all(with_normals[near] >= 0.9 * d1[near] - 1e-6), (with_normals, d1)


def test_a_too_large_drake_distance_does_not_become_the_reference(model):
    # At this pose Drake's hull distance of the upper arm / forearm pair comes
    # out 12.5 mm too large (6.51 cm; 5.26 cm at 0.1 mrad from it, where the
    # detailed geometry agrees); the cache keeps the exact separation bound
    # along Drake's own normal instead, a true lower bound.
    q0 = robot_q([0.75, 0.0, 0.0, 0.9284065338694827, 1.40625, 0.0, 0.0, 0.0], 0.0)
    q1 = q0.copy()
    q1[7] += 1e-4  # arm_joint5
    k = next(k for k, (a, b) in enumerate(model.pair_links)
             if {model.body_names[a], model.body_names[b]} == {"arm_link3", "arm_link5"})
    context = model.create_context()
    d0, d1 = _drake_distances(model, context, q0)[k], _drake_distances(model, context, q1)[k]
    if d1 <= d0 + 0.01:
        pytest.skip("this Drake gets the distance at this pose right")
    cache = PairDistanceCache(model)
    assert cache.min_distance(q1, math.inf) <= d1  # the answer is Drake's own
    # The pair moved by at most its lever x 0.1 mrad from where it was d0 away.
    assert cache.d_ref[k] <= d0 + model.pair_levers[k] @ np.abs(q1 - q0)


def test_separation_bound_holds_for_the_detailed_geometry(detailed_model):
    # Each geometry lies in its link's hull: the link pair's bound holds for
    # every geometry pair of the two links.
    rng = np.random.default_rng(3)
    context = detailed_model.create_context()
    for arm in (DEFAULT_ARM, ELBOW_FOLDED, OVER_PLATFORM, *rng.uniform(-1.9, 1.9, (5, 8))):
        q = robot_q(arm)
        assert np.all(detailed_model.separation_bounds(q)
                      <= _drake_distances(detailed_model, context, q) + 1e-9)


def test_separation_bound_is_tight_for_far_pairs(model):
    context = model.create_context()
    ratios = []
    for arm in (DEFAULT_ARM, ELBOW_FOLDED, OVER_PLATFORM, [0.0] * 8):
        q = robot_q(arm)
        d = _drake_distances(model, context, q)
        far = d > 0.1
        ratios.extend(model.separation_bounds(q)[far] / d[far])
    # The centroid line is nearly the separating direction for most far pairs
    # (a few, e.g. a link over the platform's corner, get a loose bound).
    assert np.median(ratios) > 0.95 and np.percentile(ratios, 10) > 0.8


def test_a_swinging_arm_queries_drake_only_for_the_pairs_near_the_range(model):
    # The arm swings 0.05 rad on every joint about the default pose (closest
    # pair 43 mm): the Lipschitz bound alone loses the far pairs (trusted up to
    # 10 cm) every few steps; the separation bound keeps them without a query.
    # Without the compiled kinematics (no_pair_shapes) the cache still answers
    # the same, with the Lipschitz bound alone.
    cache, lipschitz_only = PairDistanceCache(model), PairDistanceCache(model)
    lipschitz_only._shapes = no_pair_shapes()
    context = model.create_context()
    q0 = robot_q(DEFAULT_ARM)
    phase = np.linspace(0.0, np.pi, NUM_ARM_JOINTS)
    for k in range(300):
        q = q0.copy()
        q[ARM_SLICE] += 0.05 * np.sin(0.02 * k + phase)
        for reach in (0.021, 0.04):
            expected = model.min_distance(context, q, reach)
            assert cache.min_distance(q, reach) == expected
            assert lipschitz_only.min_distance(q, reach) == expected
    assert cache.queries <= 30 and cache.skipped >= 570, (cache.queries, cache.skipped)
    assert lipschitz_only.queries > 100
    assert not np.isfinite(lipschitz_only.n_ref).any()


@settings(max_examples=15, deadline=None)
@given(start=st.sampled_from([DEFAULT_ARM, [0.0, 0.6, 0.0, 1.8, 0.0, 0.6, 0.0, 0.0],
                              OVER_PLATFORM]),
       velocity=st.lists(st.floats(-1.0, 1.0), min_size=8, max_size=8),
       noise=st.sampled_from([0.0, 1e-5, 1e-3]))
def test_guard_kernel_path_is_bit_identical_to_the_python_path(model, start, velocity, noise):
    # The kernel path, the Python path (with the cache), neither (pairwise queries only).
    fast, slow, plain = (GuardBench(model, start) for _ in range(3))
    slow.guard.fast_path = False
    plain.guard.fast_path = False
    plain.guard._cache.enabled = False
    v = np.asarray(velocity)
    rng = np.random.default_rng(5)
    q_c = fast.q[ARM_SLICE].copy()
    for k in range(40):
        q_c = q_c + 1e-3 * v
        x = np.concatenate([fast.q, np.zeros(NUM_ROBOT_DOFS)])
        x[ARM_SLICE] += noise * rng.normal(size=NUM_ARM_JOINTS)
        if k == 30:
            x[5] = np.nan  # a fault tick
        for bench in (fast, slow, plain):
            bench.state.GetMutableData().get_mutable_value().SetFromVector(x)
        out_fast, out_slow, out_plain = fast.tick(q_c, v), slow.tick(q_c, v), \
            plain.tick(q_c, v)
        for a, b, c in zip(out_fast, out_slow, out_plain, strict=True):
            np.testing.assert_array_equal(a, c)
            np.testing.assert_array_equal(b, c)
        np.testing.assert_array_equal(fast.system.state_of(fast.context)["command"],
                                      plain.system.state_of(plain.context)["command"])
    assert plain.guard._cache.skipped == 0


def test_repulsion_does_nothing_while_the_bound_proves_nothing_near(model):
    repulsion = SelfCollisionWrenches(model, CONFIG)
    system = StageSystem(repulsion)
    context = system.CreateDefaultContext()
    x = np.concatenate([robot_q(DEFAULT_ARM), np.zeros(NUM_ROBOT_DOFS)])
    fixed = system.GetInputPort(PORT_ROBOT_STATE).FixValue(context, x)
    system.ExecuteInitializationEvents(context)
    queries = repulsion.queries
    simulator = Simulator(system, context)
    for k in range(1, 20):
        x[4] += 1e-5
        fixed.GetMutableData().get_mutable_value().SetFromVector(x)
        simulator.AdvanceTo(k * CONFIG.query_period)
    assert repulsion.queries == queries  # every update skipped the query
    wrenches_output = system.GetOutputPort(PORT_SELF_COLLISION_WRENCHES)
    assert not wrenches_output.Eval(context).active.any()
    # Near: the wrenches equal those of a direct query, the output a LinkWrenches.
    x[ARM_SLICE] = ELBOW_FOLDED
    fixed.GetMutableData().get_mutable_value().SetFromVector(x)
    simulator.AdvanceTo(20 * CONFIG.query_period)
    value = wrenches_output.Eval(context)
    reference, d, n = SelfCollisionWrenches(model, CONFIG).calc_wrenches(x[:NUM_ROBOT_DOFS])
    np.testing.assert_array_equal(value.wrench, reference.wrench)
    np.testing.assert_array_equal(value.point, reference.point)
    np.testing.assert_array_equal(value.active, reference.active)
    assert value.body_names == reference.body_names
    np.testing.assert_array_equal(system.GetOutputPort(PORT_SELF_COLLISION_DISTANCE).Eval(context),
                                  [d, n])


def test_repulsion_query_with_nothing_in_range_matches_calc_wrenches(model):
    # At the default pose the closest pair (43 mm) is just outside the range: a
    # fresh cache must query Drake, which finds nothing.
    x = np.concatenate([robot_q(DEFAULT_ARM), np.zeros(NUM_ROBOT_DOFS)])
    reference, d, n = SelfCollisionWrenches(model, CONFIG).calc_wrenches(x[:NUM_ROBOT_DOFS])
    assert (d, n) == (math.inf, 0)
    numbers = np.concatenate([reference.point.ravel(), reference.wrench.ravel(),
                              reference.active])
    system = SelfCollisionWrenches(model, CONFIG)
    assert system.query(x, np.array([math.inf, 0.0])) is None  # zero already held
    assert system.queries == 1
    held_near = np.array([0.03, 1.0])  # a pair was in range: the update clears it
    numbers_now, distance = SelfCollisionWrenches(model, CONFIG).query(x, held_near)
    np.testing.assert_array_equal(numbers_now, numbers)
    assert distance == [math.inf, 0]


def _numbers(wrenches) -> np.ndarray:
    return np.concatenate([wrenches.point.ravel(), wrenches.wrench.ravel(), wrenches.active])


def _assert_rounding_equal(actual: np.ndarray, reference: np.ndarray) -> None:
    # The kernel sums in pair order; numpy's matrix product (BLAS) may block the
    # sums differently once there are many pairs: equal to rounding (1e-15 of the
    # largest entry; bit-identical in the cases measured with few pairs).
    np.testing.assert_array_equal(np.isnan(actual), np.isnan(reference))
    np.testing.assert_allclose(actual, reference, rtol=0.0,
                               atol=1e-15 * max(1.0, float(np.abs(reference).max(initial=0))))


def _random_rotations(rng, count: int) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(count, 3, 3)))
    return q


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), count=st.integers(0, 8),
       gain=st.sampled_from([0.0, 0.5, 3.0]), special=st.booleans())
def test_wrench_kernel_is_bit_identical_to_the_numpy_reference(seed, count, gain, special):
    rng = np.random.default_rng(seed)
    num_links = 12
    link_a = rng.integers(0, num_links, count)
    link_b = (link_a + rng.integers(1, num_links, count)) % num_links
    distance = rng.uniform(-0.01, 0.06, count)
    normal = rng.normal(size=(count, 3))
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    if special and count:
        distance[0] = 0.0  # contact
        if count > 1:
            normal[1] = np.nan  # an undefined direction
        if count > 2:
            distance[2] = CONFIG.d_influence  # the edge of the zone
        if count > 3:
            distance[3] = 1e-13  # saturated
            link_a[3] = link_a[0]  # two pairs on one link
    pairs = LinkPairDistances(link_a, link_b, distance, rng.normal(size=(count, 3)) * 0.1,
                              rng.normal(size=(count, 3)) * 0.1, normal,
                              _random_rotations(rng, count), _random_rotations(rng, count))
    config = SelfCollisionConfig(gain=gain)
    names = tuple(f"link{k}" for k in range(num_links))
    reference = _numbers(self_collision_wrenches(pairs, names, config))
    _assert_rounding_equal(self_collision_wrench_numbers(pairs, num_links, config), reference)


@pytest.mark.parametrize("arm", [ELBOW_FOLDED, OVER_PLATFORM, DEFAULT_ARM,
                                 [0.0, 1.8, 0.0, 1.9, 0.0, 1.9, 0.0, 2.0]])
def test_wrench_kernel_matches_the_numpy_reference_on_the_robot(model, arm):
    pairs = model.link_pair_distances(model.create_context(), robot_q(arm), 0.06)
    assert len(pairs.distance) > 0
    reference = _numbers(self_collision_wrenches(pairs, model.body_names, CONFIG))
    _assert_rounding_equal(
        self_collision_wrench_numbers(pairs, len(model.body_names), CONFIG), reference)
