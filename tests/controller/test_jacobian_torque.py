"""Tests of drake_skin.controller.jacobian_torque: tau = sum J^T [M; F] from the state input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from oracles.wrench_aggregator_reference import aggregate_link_wrenches
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import DiscreteContactApproximation, MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from drake_skin.controller.jacobian_torque import JacobianTransposeTorque, torque_from_wrenches
from drake_skin.controller.stage import StageSystem
from drake_skin.controller.wrench_aggregator import link_incidence
from drake_skin.signals import (
    NUM_ROBOT_DOFS,
    PORT_JOINT_TORQUES,
    PORT_LINK_WRENCHES,
    PORT_ROBOT_STATE,
    PORT_SKIN_CONTACTS,
    PORT_SKIN_MODES,
    LinkWrenches,
)

ROBOT_SDF = Path(__file__).resolve().parents[2] / "models" / "sdf" / "robot.sdf"

# A 3-joint chain (revolute z, revolute y, prismatic x) named like the robot's
# instance, plus a free box in another instance so the plant has extra columns.
CHAIN_SDF = """<?xml version="1.0"?>
<sdf version="1.9">
  <model name="robot">
    <link name="base"/>
    <link name="link1"><pose>0 0 0.1 0 0 0</pose>
      <inertial><mass>1</mass><inertia><ixx>0.01</ixx><iyy>0.01</iyy><izz>0.01</izz>
      </inertia></inertial></link>
    <link name="link2"><pose>0 0 0.4 0 0 0</pose>
      <inertial><mass>1</mass><inertia><ixx>0.01</ixx><iyy>0.01</iyy><izz>0.01</izz>
      </inertia></inertial></link>
    <link name="link3"><pose>0.3 0 0.4 0 0 0</pose>
      <inertial><mass>1</mass><inertia><ixx>0.01</ixx><iyy>0.01</iyy><izz>0.01</izz>
      </inertia></inertial></link>
    <joint name="j1" type="revolute"><parent>base</parent><child>link1</child>
      <axis><xyz>0 0 1</xyz></axis></joint>
    <joint name="j2" type="revolute"><parent>link1</parent><child>link2</child>
      <axis><xyz>0 1 0</xyz></axis></joint>
    <joint name="j3" type="prismatic"><parent>link2</parent><child>link3</child>
      <axis><xyz>1 0 0</xyz></axis></joint>
  </model>
</sdf>
"""
BOX_SDF = """<?xml version="1.0"?>
<sdf version="1.9"><model name="box"><link name="box">
  <inertial><mass>1</mass><inertia><ixx>0.01</ixx><iyy>0.01</iyy><izz>0.01</izz>
  </inertia></inertial></link></model></sdf>
"""
CHAIN_LINKS = ("link1", "link2", "link3")


def make_chain_plant() -> tuple[MultibodyPlant, object]:
    plant = MultibodyPlant(time_step=0.0)
    parser = Parser(plant)
    parser.AddModelsFromString(BOX_SDF, "sdf")  # first, so its columns come first
    (robot,) = parser.AddModelsFromString(CHAIN_SDF, "sdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base", robot),
                     RigidTransform())
    plant.Finalize()
    return plant, robot


@pytest.fixture(scope="module")
def chain():
    return make_chain_plant()


def state(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q, np.zeros_like(q)])


def reference_torque(plant, robot, q, contacts) -> np.ndarray:
    """sum_n J_v(c_n)^T F_n per contact, with a world-frame Jacobian (independent path)."""
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, robot, q)
    tau = np.zeros(plant.num_velocities())
    for body, c, force in contacts:
        frame = plant.GetBodyByName(body, robot).body_frame()
        J = plant.CalcJacobianTranslationalVelocity(
            context, JacobianWrtVariable.kV, frame, c, plant.world_frame(),
            plant.world_frame())
        R_WB = plant.CalcRelativeTransform(context, plant.world_frame(), frame).rotation()
        tau += J.T @ (R_WB.matrix() @ force)
    return plant.GetVelocitiesFromArray(robot, tau)


def wrenches_from_contacts(links, contacts) -> LinkWrenches:
    incidence = link_incidence(tuple(b for b, _, _ in contacts), links)
    points = np.array([c for _, c, _ in contacts])
    forces = np.array([f for _, _, f in contacts])
    p, wrench, active = aggregate_link_wrenches(incidence, points, forces,
                                                np.ones(len(contacts), bool))
    return LinkWrenches(links, p, wrench, active)


def evaluate(system, x, *wrenches) -> np.ndarray:
    context = system.CreateDefaultContext()
    system.GetInputPort(PORT_ROBOT_STATE).FixValue(context, x)
    for name, value in zip(system.stage.wrench_input_names, wrenches, strict=True):
        system.GetInputPort(name).FixValue(context, value)
    return system.GetOutputPort(PORT_JOINT_TORQUES).Eval(context).copy()


finite = st.floats(-1.0, 1.0, allow_nan=False)


@settings(derandomize=True, max_examples=60, deadline=None)
@given(q=arrays(float, 3, elements=st.floats(-3.0, 3.0)),
       points=arrays(float, (5, 3), elements=finite),
       forces=arrays(float, (5, 3), elements=st.floats(-10.0, 10.0)),
       links=arrays(np.int64, 5, elements=st.integers(0, 2)))
def test_torque_equals_per_contact_jacobian_transpose(chain, q, points, forces, links):
    plant, robot = chain
    system = StageSystem(JacobianTransposeTorque(plant, robot, CHAIN_LINKS))
    contacts = [(CHAIN_LINKS[i], c, f) for i, c, f in zip(links, points, forces, strict=True)]
    tau = evaluate(system, state(q), wrenches_from_contacts(CHAIN_LINKS, contacts))
    assert tau.shape == (3,)
    np.testing.assert_allclose(tau, reference_torque(plant, robot, q, contacts), atol=1e-12)


def test_force_along_a_revolute_lever_gives_the_expected_sign(chain):
    plant, robot = chain
    system = StageSystem(JacobianTransposeTorque(plant, robot))
    # At q = 0, link3's origin is 0.3 m along +x from the j1 (z) axis; a force
    # along +y there turns j1 positively: tau_1 = r x F = 0.3 * 2 = 0.6.
    push = LinkWrenches(("link3",), np.zeros((1, 3)), np.array([[0, 0, 0, 0, 2.0, 0]]))
    tau = evaluate(system, state(np.zeros(3)), push)
    np.testing.assert_allclose(tau, [0.6, 0.0, 0.0], atol=1e-12)
    # A force along -z on link3 at x = 0.3 m turns j2 (axis +y) positively:
    # (r x F)_y = z F_x - x F_z = -0.3 * -1 = 0.3; the prismatic x joint sees F_x = 0.
    down = LinkWrenches(("link3",), np.zeros((1, 3)), np.array([[0, 0, 0, 0, 0, -1.0]]))
    np.testing.assert_allclose(evaluate(system, state(np.zeros(3)), down), [0.0, 0.3, 0.0],
                               atol=1e-12)
    # A pure moment about z on link1 maps to j1 only.
    moment = LinkWrenches(("link1",), np.zeros((1, 3)), np.array([[0, 0, 1.5, 0, 0, 0]]))
    np.testing.assert_allclose(evaluate(system, state(np.zeros(3)), moment), [1.5, 0, 0],
                               atol=1e-12)


def test_uses_the_state_input_not_a_plant_context(chain):
    plant, robot = chain
    system = StageSystem(JacobianTransposeTorque(plant, robot))
    push = LinkWrenches(("link3",), np.zeros((1, 3)), np.array([[0, 0, 0, 0, 2.0, 0]]))
    context = system.CreateDefaultContext()
    system.GetInputPort(system.stage.wrench_input_names[0]).FixValue(context, push)
    system.GetInputPort(PORT_ROBOT_STATE).FixValue(context, state(np.zeros(3)))
    before = system.GetOutputPort(PORT_JOINT_TORQUES).Eval(context).copy()
    # Retract the prismatic joint by 0.2 m: the lever arm about j1 drops to 0.1 m.
    system.GetInputPort(PORT_ROBOT_STATE).FixValue(context, state(np.array([0.0, 0.0, -0.2])))
    after = system.GetOutputPort(PORT_JOINT_TORQUES).Eval(context).copy()
    np.testing.assert_allclose(before, [0.6, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(after, [0.2, 0.0, 0.0], atol=1e-12)


def test_superposition_of_two_sources(chain):
    plant, robot = chain
    system = StageSystem(JacobianTransposeTorque(plant, robot, num_wrench_inputs=2))
    assert list(system.stage.wrench_input_names) == ["link_wrenches_0", "link_wrenches_1"]
    assert system.HasInputPort("link_wrenches_1")
    rng = np.random.default_rng(7)
    q = rng.uniform(-1, 1, 3)
    skin = wrenches_from_contacts(CHAIN_LINKS, [("link2", rng.normal(size=3),
                                                 rng.normal(size=3))])
    # A second source over different (and overlapping) bodies in another order.
    other = LinkWrenches(("link3", "link2"), rng.normal(size=(2, 3)), rng.normal(size=(2, 6)))
    empty_a, empty_b = LinkWrenches.zeros(CHAIN_LINKS), LinkWrenches.zeros(("link3", "link2"))
    both = evaluate(system, state(q), skin, other)
    only_a = evaluate(system, state(q), skin, empty_b)
    only_b = evaluate(system, state(q), empty_a, other)
    np.testing.assert_allclose(both, only_a + only_b, atol=1e-12)
    assert np.linalg.norm(only_a) > 0 and np.linalg.norm(only_b) > 0


def test_inactive_links_are_skipped_and_unknown_bodies_rejected(chain):
    plant, robot = chain
    system = StageSystem(JacobianTransposeTorque(plant, robot, CHAIN_LINKS))
    # An entry marked inactive is ignored even if its wrench is non-zero.
    masked = LinkWrenches(("link3",), np.zeros((1, 3)), np.ones((1, 6)), np.array([False]))
    np.testing.assert_array_equal(evaluate(system, state(np.zeros(3)), masked), 0.0)
    bad = LinkWrenches(("base",), np.zeros((1, 3)), np.ones((1, 6)))
    with pytest.raises(ValueError, match="base"):
        evaluate(system, state(np.zeros(3)), bad)


def test_non_finite_state_gives_nan_torque(chain):
    plant, robot = chain
    system = StageSystem(JacobianTransposeTorque(plant, robot))
    push = LinkWrenches(("link3",), np.zeros((1, 3)), np.array([[0, 0, 0, 0, 2.0, 0]]))
    x = state(np.zeros(3))
    x[1] = np.inf
    assert np.all(np.isnan(evaluate(system, x, push)))


def test_torque_from_wrenches_stacks():
    J = np.arange(2 * 6 * 4, dtype=float).reshape(2, 6, 4)
    W = np.arange(12, dtype=float).reshape(2, 6)
    np.testing.assert_allclose(torque_from_wrenches(J, W), J[0].T @ W[0] + J[1].T @ W[1])


@pytest.mark.skipif(not ROBOT_SDF.exists(), reason="the robot model is not generated yet")
def test_real_robot_matches_per_contact_reference():
    from drake_skin.model.robot_model import ROBOT_BODIES, add_robot

    plant = MultibodyPlant(time_step=0.0)
    robot = add_robot(plant, couple_fingers=False)
    plant.Finalize()
    system = StageSystem(JacobianTransposeTorque(plant, robot))
    rng = np.random.default_rng(3)
    lower = np.nan_to_num(plant.GetPositionLowerLimits(), neginf=-1.0)
    upper = np.nan_to_num(plant.GetPositionUpperLimits(), posinf=1.0)
    q = plant.GetPositionsFromArray(robot, rng.uniform(lower, upper))
    names = ROBOT_BODIES
    contacts = [(names[i], rng.uniform(-0.1, 0.1, 3), rng.normal(size=3))
                for i in rng.integers(0, len(names), 20)]
    tau = evaluate(system, state(q), wrenches_from_contacts(names, contacts))
    assert tau.shape == (NUM_ROBOT_DOFS,)
    np.testing.assert_allclose(tau, reference_torque(plant, robot, q, contacts), atol=1e-12)


@pytest.mark.skipif(not ROBOT_SDF.exists(), reason="the robot model is not generated yet")
def test_real_robot_platform_push_maps_to_world_base_axes():
    """A forward push on the platform at heading theta is (cos, sin) on base_x/base_y."""
    from drake_skin.model.robot_model import add_robot

    plant = MultibodyPlant(time_step=0.0)
    robot = add_robot(plant, couple_fingers=False)
    plant.Finalize()
    system = StageSystem(JacobianTransposeTorque(plant, robot))
    theta = 0.6
    q = np.zeros(NUM_ROBOT_DOFS)
    q[:3] = [1.0, -2.0, theta]
    # 3 N forward (platform +x) at 0.35 m on its left side (+y 0.25 m), 0.2 m up.
    push = LinkWrenches(("platform",), np.array([[0.0, 0.25, 0.2]]),
                        np.array([[0, 0, 0, 3.0, 0, 0]]))
    tau = evaluate(system, state(q), push)
    np.testing.assert_allclose(tau[:3], [3 * np.cos(theta), 3 * np.sin(theta), -0.75],
                               atol=1e-12)
    np.testing.assert_allclose(tau[3:], 0.0, atol=1e-12)


@settings(derandomize=True, max_examples=40, deadline=None)
@given(q=arrays(float, 3, elements=st.floats(-3.0, 3.0)),
       point=arrays(float, 3, elements=finite),
       normal=arrays(float, 3, elements=finite).filter(lambda n: np.linalg.norm(n) > 0.1),
       pressure=st.floats(0.6, 6.0), gains=arrays(float, 3, elements=st.floats(0.1, 5.0)),
       link=st.integers(0, 2), mode=st.sampled_from(["push", "pull"]))
def test_push_evades_and_pull_follows_through_aggregator_and_jt(chain, q, point, normal,
                                                                pressure, gains, link, mode):
    """The force laws of docs/errata.md, end to end: with q_dot = K tau (K > 0) the
    contact point's velocity along n_out is <= 0 for Push; for Pull it is >= 0
    (toward the finger) below p_ref and <= 0 (away) above it."""
    from drake_skin.controller.config import ForceLawConfig
    from drake_skin.controller.wrench_aggregator import LinkWrenchAggregator
    from drake_skin.signals import Mode, SkinContacts
    from drake_skin.skin.layout import SkinLayout

    plant, robot = chain
    normal = normal / np.linalg.norm(normal)
    layout = SkinLayout(
        ids=np.arange(3), can_ids=np.arange(3), links=CHAIN_LINKS,
        geometry_names=("a", "b", "c"), corners=np.zeros((3, 4, 3)),
        normals=np.tile([0.0, 0.0, 1.0], (3, 4, 1)), bulge=np.zeros((3, 2)),
        voltages=np.zeros((3, 4, 2)), k_press=np.ones(3), tare=np.zeros(3))
    aggregator = StageSystem(LinkWrenchAggregator(layout, ForceLawConfig(p_ref=2.5, p_min=0.5)))
    contacts = SkinContacts.zeros(3)
    contacts.stale[:] = False
    contacts.active[link] = True
    contacts.point[link], contacts.normal[link] = point, normal
    contacts.pressure[link] = pressure
    a_ctx = aggregator.CreateDefaultContext()
    aggregator.GetInputPort(PORT_SKIN_CONTACTS).FixValue(a_ctx, contacts)
    aggregator.GetInputPort(PORT_SKIN_MODES).FixValue(
        a_ctx, np.full(3, float(Mode.PUSH if mode == "push" else Mode.PULL)))
    wrenches = aggregator.GetOutputPort(PORT_LINK_WRENCHES).Eval(a_ctx)
    system = StageSystem(JacobianTransposeTorque(plant, robot, CHAIN_LINKS))
    tau = evaluate(system, state(q), wrenches)
    q_dot = gains * tau
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, robot, q)
    frame = plant.GetBodyByName(CHAIN_LINKS[link], robot).body_frame()
    Jv = plant.CalcJacobianTranslationalVelocity(context, JacobianWrtVariable.kV, frame, point,
                                                 plant.world_frame(), frame)
    v_full = np.zeros(plant.num_velocities())
    plant.SetVelocitiesInArray(robot, q_dot, v_full)
    v_normal = normal @ (Jv @ v_full)
    if mode == "push" or pressure > 2.5:
        assert v_normal <= 1e-12  # away from the finger
    else:
        assert v_normal >= -1e-12  # toward the finger


def test_kept_jacobians_never_go_stale(chain):
    """One system, one context, q and the touched links changing or repeating in any
    order: each torque equals a fresh system's (nothing is cached there)."""
    plant, robot = chain
    system = StageSystem(JacobianTransposeTorque(plant, robot, CHAIN_LINKS))
    context = system.CreateDefaultContext()
    rng = np.random.default_rng(4)
    qs = [rng.uniform(-1.0, 1.0, 3) for _ in range(3)]
    for _ in range(40):
        q = qs[rng.integers(0, 3)]
        active = rng.random(3) < 0.6
        value = LinkWrenches(CHAIN_LINKS, rng.normal(0, 0.1, (3, 3)), rng.normal(size=(3, 6)),
                             active)
        system.GetInputPort(PORT_ROBOT_STATE).FixValue(context, state(q))
        system.GetInputPort(system.stage.wrench_input_names[0]).FixValue(context, value)
        got = system.GetOutputPort(PORT_JOINT_TORQUES).Eval(context).copy()
        fresh = StageSystem(JacobianTransposeTorque(plant, robot, CHAIN_LINKS))
        want = evaluate(fresh, state(q), value)
        np.testing.assert_array_equal(got, want)
        if not active.any():
            np.testing.assert_array_equal(got, 0.0)


def _drake_jacobians(plant, robot, names, q) -> np.ndarray:
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, robot, q)
    columns = plant.GetVelocitiesFromArray(
        robot, np.arange(plant.num_velocities(), dtype=float)).astype(int)
    stack = []
    for name in names:
        frame = plant.GetBodyByName(name, robot).body_frame()
        J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame,
                                              np.zeros(3), plant.world_frame(), frame)
        stack.append(J[:, columns])
    return np.array(stack)


@pytest.mark.skipif(not ROBOT_SDF.exists(), reason="the robot model is not generated yet")
@pytest.mark.parametrize("couple_fingers", [False, True])
def test_own_kinematics_match_drake_jacobians_on_the_robot(couple_fingers):
    """The kernel's J_B(Bo) (expressed in B, kV) equals CalcJacobianSpatialVelocity's
    for every body of models/sdf/robot.sdf at random q."""
    from drake_skin.controller.jacobian_torque import kinematic_tree, tree_jacobians, tree_torque
    from drake_skin.model.robot_model import add_robot

    plant = MultibodyPlant(time_step=1e-3 if couple_fingers else 0.0)
    if couple_fingers:
        plant.set_discrete_contact_approximation(DiscreteContactApproximation.kSap)
    robot = add_robot(plant, couple_fingers=couple_fingers)
    plant.Finalize()
    names = [plant.get_body(i).name() for i in plant.GetBodyIndices(robot)]
    tree = kinematic_tree(plant, robot, names)
    assert tree is not None
    rng = np.random.default_rng(11)
    for _ in range(25):
        q = rng.uniform(-3.0, 3.0, plant.num_positions(robot))
        want = _drake_jacobians(plant, robot, names, q)
        np.testing.assert_allclose(tree_jacobians(tree, q), want, rtol=0, atol=1e-10)
        wrench = rng.normal(size=(len(names), 6))
        hit = rng.random(len(names)) < 0.7
        np.testing.assert_allclose(tree_torque(tree, q, wrench, hit),
                                   torque_from_wrenches(want[hit], wrench[hit]), atol=1e-10)


@pytest.mark.skipif(not ROBOT_SDF.exists(), reason="the robot model is not generated yet")
def test_own_body_poses_match_drakes_on_the_robot():
    """tree_body_poses equals EvalBodyPoseInWorld for every body at random q."""
    from drake_skin.controller.jacobian_torque import kinematic_tree, tree_body_poses
    from drake_skin.model.robot_model import add_robot

    plant = MultibodyPlant(time_step=0.0)
    robot = add_robot(plant, couple_fingers=False)
    plant.Finalize()
    names = [plant.get_body(i).name() for i in plant.GetBodyIndices(robot)]
    tree = kinematic_tree(plant, robot, names)
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(12)
    for _ in range(25):
        q = rng.uniform(-3.0, 3.0, plant.num_positions(robot))
        plant.SetPositions(context, robot, q)
        want = [plant.EvalBodyPoseInWorld(context, plant.GetBodyByName(name, robot))
                .GetAsMatrix34() for name in names]
        np.testing.assert_allclose(tree_body_poses(tree, q), want, rtol=0, atol=1e-12)


@settings(derandomize=True, max_examples=30, deadline=None)
@given(q=arrays(float, 3, elements=st.floats(-3.0, 3.0)))
def test_own_kinematics_match_drake_jacobians_on_the_chain(chain, q):
    from drake_skin.controller.jacobian_torque import kinematic_tree, tree_jacobians

    plant, robot = chain
    tree = kinematic_tree(plant, robot, ("base",) + CHAIN_LINKS)
    np.testing.assert_allclose(tree_jacobians(tree, q),
                               _drake_jacobians(plant, robot, ("base",) + CHAIN_LINKS, q),
                               rtol=0, atol=1e-10)


def test_a_floating_body_keeps_drakes_jacobians():
    """A body on a joint the kernel does not model (here a free body) takes Drake's path."""
    from drake_skin.controller.jacobian_torque import kinematic_tree

    plant = MultibodyPlant(time_step=0.0)
    (robot,) = Parser(plant).AddModelsFromString(BOX_SDF, "sdf")
    plant.Finalize()
    assert kinematic_tree(plant, robot, ("box",)) is None
    system = StageSystem(JacobianTransposeTorque(plant, robot))
    q = np.array([1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3])
    push = LinkWrenches(("box",), np.zeros((1, 3)), np.array([[0.5, 0, 0, 0, 2.0, 0]]))
    tau = evaluate(system, np.concatenate([q, np.zeros(6)]), push)
    np.testing.assert_allclose(tau, [0.5, 0, 0, 0, 2.0, 0], atol=1e-12)
