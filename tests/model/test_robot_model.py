"""The bundled robot model (models/sdf/robot.sdf) and drake_skin.model.robot_model."""

import importlib.util
import itertools
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import PrismaticJoint, RevoluteJoint
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_skin.model import robot_model
from drake_skin.signals import (
    ARM_JOINTS,
    BASE_JOINTS,
    FINGER_JOINTS,
    NUM_ROBOT_DOFS,
    ROBOT_INSTANCE,
    ROBOT_JOINTS,
)

REPO = Path(__file__).resolve().parents[2]
# A bent arm (the scenario default): gravity loads every pitch joint.
HOLD_Q = np.array([0.3, -0.2, 0.4, 0.0, 0.6, 0.0, 1.2, 0.0, 0.6, 0.0, 0.0, 0.03, 0.03])


def _make_plant(approximation: str = "lagged", contact_model: str = "point"):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=1e-3, discrete_contact_approximation=approximation,
                             contact_model=contact_model), builder)
    robot = robot_model.add_robot(plant)
    plant.Finalize()
    return builder, plant, scene_graph, robot


@pytest.fixture(scope="module")
def model():
    builder, plant, scene_graph, robot = _make_plant()
    return plant, scene_graph, robot


def _hold(q0: np.ndarray, q_cmd: np.ndarray, duration: float, approximation: str = "lagged",
          contact_model: str = "point", samples: int = 4):
    """Simulate from q0 with the actuators commanded to hold q_cmd (v = 0).

    Returns [q; v] at ``samples`` equally spaced times, and the last contact results
    with the SceneGraph inspector.
    """
    builder, plant, scene_graph, robot = _make_plant(approximation, contact_model)
    plant.SetDefaultPositions(robot, q0)
    q_act = np.array([q_cmd[ROBOT_JOINTS.index(j)] for j in robot_model.ACTUATED_JOINTS])
    source = builder.AddSystem(ConstantVectorSource(np.concatenate([q_act, 0 * q_act])))
    builder.Connect(source.get_output_port(), plant.get_desired_state_input_port(robot))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    out = []
    for t in np.linspace(0.0, duration, samples + 1)[1:]:
        simulator.AdvanceTo(t)
        context = plant.GetMyContextFromRoot(simulator.get_context())
        out.append(np.concatenate([plant.GetPositions(context, robot),
                                   plant.GetVelocities(context, robot)]))
    contacts = plant.get_contact_results_output_port().Eval(context)
    return np.array(out), contacts, scene_graph.model_inspector()


@pytest.mark.parametrize("approximation", ["lagged", "sap"])
def test_parses_with_the_joint_order_of_signals(approximation):
    _, plant, _, robot = _make_plant(approximation)
    assert plant.GetModelInstanceName(robot) == ROBOT_INSTANCE
    assert plant.num_positions(robot) == plant.num_velocities(robot) == NUM_ROBOT_DOFS
    # Give each joint a distinct value through its own API; GetPositions must list
    # them in signals.ROBOT_JOINTS order.
    context = plant.CreateDefaultContext()
    for k, name in enumerate(ROBOT_JOINTS):
        plant.GetJointByName(name, robot).set_default_positions([0.001 * (k + 1)])
    context = plant.CreateDefaultContext()
    np.testing.assert_allclose(plant.GetPositions(context, robot),
                               0.001 * np.arange(1, NUM_ROBOT_DOFS + 1))


def test_joint_types_and_axes(model):
    plant, _, robot = model
    expected_axes = {"base_x": [1, 0, 0], "base_y": [0, 1, 0], "base_yaw": [0, 0, 1],
                     "finger_left_joint": [0, 1, 0], "finger_right_joint": [0, -1, 0]}
    for i, name in enumerate(ARM_JOINTS):
        expected_axes[name] = [0, 0, 1] if i % 2 == 0 else [0, 1, 0]  # yaw, pitch, ...
    prismatic = set(BASE_JOINTS[:2]) | set(FINGER_JOINTS)
    for name in ROBOT_JOINTS:
        joint = plant.GetJointByName(name, robot)
        assert isinstance(joint, PrismaticJoint if name in prismatic else RevoluteJoint), name
        axis = joint.translation_axis() if name in prismatic else joint.revolute_axis()
        np.testing.assert_allclose(axis, expected_axes[name], atol=1e-12, err_msg=name)
    assert plant.GetJointByName("world_anchor_weld", robot).num_velocities() == 0
    assert plant.GetJointByName("gripper_palm_weld", robot).num_velocities() == 0


def test_every_joint_has_finite_limits_and_actuators_have_gains(model):
    plant, _, robot = model
    for name in ROBOT_JOINTS:
        joint = plant.GetJointByName(name, robot)
        lower, upper = joint.position_lower_limits()[0], joint.position_upper_limits()[0]
        vel = joint.velocity_upper_limits()[0]
        assert np.isfinite([lower, upper, vel]).all() and lower < upper and vel > 0, name
        assert joint.velocity_lower_limits()[0] == -vel
    np.testing.assert_allclose(
        [plant.GetJointByName(j, robot).position_upper_limits()[0] for j in FINGER_JOINTS],
        robot_model.FINGER_TRAVEL[1])
    actuators = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices(robot)]
    assert [a.joint().name() for a in actuators] == list(robot_model.ACTUATED_JOINTS)
    assert [a.name() for a in actuators] == [f"{j}_motor" for j in robot_model.ACTUATED_JOINTS]
    assert "finger_right_joint" not in robot_model.ACTUATED_JOINTS
    for a in actuators:
        assert np.isfinite(a.effort_limit()) and a.effort_limit() > 0, a.name()
        assert a.has_controller(), a.name()
        gains = a.get_controller_gains()
        assert gains.p > 0 and gains.d > 0, a.name()
    # Values of the model, so a change to them is deliberate.
    motor = plant.GetJointActuatorByName("arm_joint2_motor", robot)
    assert motor.effort_limit() == 250.0
    assert motor.get_controller_gains().p == 30000.0


def test_masses_inertias_and_reach(model):
    plant, _, robot = model
    context = plant.CreateDefaultContext()
    for index in plant.GetBodyIndices(robot):
        body = plant.get_body(index)
        M = body.CalcSpatialInertiaInBodyFrame(context)
        assert M.get_mass() > 0 and M.IsPhysicallyValid(), body.name()
    masses = [plant.GetBodyByName(f"arm_link{i}", robot).default_mass() for i in range(1, 9)]
    assert np.all(np.diff(masses) < 0)  # lighter toward the wrist
    assert plant.GetBodyByName("platform", robot).default_mass() == 60.0
    # Solid cylinder inertia of arm_link3 (r = 5.5 cm, 28 cm, 3 kg) about its centre.
    inertia = plant.GetBodyByName("arm_link3", robot).default_rotational_inertia()
    I_com = inertia.ShiftToCenterOfMass(3.0, [0, 0, 0.14]).CopyToFullMatrix3()
    np.testing.assert_allclose(np.diag(I_com), [3 * (3 * 0.055**2 + 0.28**2) / 12] * 2
                               + [3 * 0.055**2 / 2], rtol=1e-9)
    # Reach: arm straight up, fingertips above the arm mount.
    plant.SetPositions(context, robot, np.zeros(NUM_ROBOT_DOFS))
    tip = plant.GetBodyByName("finger_left", robot).EvalPoseInWorld(context).translation()
    mount = plant.GetBodyByName("arm_link1", robot).EvalPoseInWorld(context).translation()
    np.testing.assert_allclose(tip[:2], [0.15, 0.0], atol=1e-12)
    assert 1.0 < tip[2] + 0.08 - mount[2] < 1.4  # fingertip 8 cm above the finger frame


def test_every_link_has_collision_geometry(model):
    plant, _, robot = model
    for name in robot_model.ROBOT_BODIES:
        assert plant.GetCollisionGeometriesForBody(plant.GetBodyByName(name, robot)), name
    for name in robot_model.DUMMY_BODIES:
        assert not plant.GetCollisionGeometriesForBody(plant.GetBodyByName(name, robot))


def test_only_adjacent_bodies_are_collision_filtered(model):
    plant, scene_graph, robot = model
    inspector = scene_graph.model_inspector()
    adjacent = set()
    for index in plant.GetJointIndices(robot):
        joint = plant.get_joint(index)
        adjacent.add(frozenset((joint.parent_body().name(), joint.child_body().name())))
    geometries = {name: plant.GetCollisionGeometriesForBody(plant.GetBodyByName(name, robot))
                  for name in robot_model.ROBOT_BODIES}
    filtered_pairs = 0
    for a, b in itertools.combinations(robot_model.ROBOT_BODIES, 2):
        is_adjacent = frozenset((a, b)) in adjacent
        for ga, gb in itertools.product(geometries[a], geometries[b]):
            assert inspector.CollisionFiltered(ga, gb) == is_adjacent, (a, b)
        filtered_pairs += is_adjacent
    assert filtered_pairs == 11  # platform-link1, 7 arm pairs, link8-palm, palm-2 fingers
    link3 = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("arm_link3", robot))
    platform = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("platform", robot))
    assert not inspector.CollisionFiltered(link3[0], platform[0])


@pytest.mark.parametrize("approximation", ["lagged", "sap"])
def test_holds_still_under_gravity(approximation):
    samples, contacts, _ = _hold(HOLD_Q, HOLD_Q, 1.0, approximation)
    q, v = samples[:, :NUM_ROBOT_DOFS], samples[:, NUM_ROBOT_DOFS:]
    sag = q[-1] - HOLD_Q
    assert np.max(np.abs(sag[:2])) < 1e-3  # base x, y [m]
    assert np.max(np.abs(sag[2:11])) < 0.01  # yaw and arm [rad]
    assert np.max(np.abs(sag[11:])) < 1e-3  # fingers [m]
    assert np.max(np.abs(q[-1] - q[-3])) < 1e-5  # no drift over the last 0.5 s
    assert np.max(np.abs(v[-1])) < 1e-4
    assert contacts.num_point_pair_contacts() == 0  # the bent arm touches nothing


def test_fingers_move_symmetrically():
    q_cmd = HOLD_Q.copy()
    q_cmd[11:] = 0.01  # close from a 6 cm to a 2 cm gap
    samples, _, _ = _hold(HOLD_Q, q_cmd, 0.6)
    left, right = samples[:, 11], samples[:, 12]
    np.testing.assert_allclose(left, right, atol=1e-5)
    assert left[0] < 0.03 - 1e-3  # moving after 0.15 s
    np.testing.assert_allclose(left[-1], 0.01, atol=5e-4)
    assert robot_model.opening_for_finger_position(left[-1], right[-1]) == pytest.approx(
        0.02, abs=1e-3)


@pytest.mark.parametrize("contact_model", ["point", "hydroelastic_with_fallback"])
def test_self_contact_reaches_the_skin_geometries(contact_model):
    """Folding the upper arm onto the platform presses its skin onto the platform's."""
    q = np.zeros(NUM_ROBOT_DOFS)
    q[[4, 6]] = [1.95, 1.2]  # shoulder pitched down, elbow bent
    q[11:] = 0.03
    _, contacts, inspector = _hold(q, q, 0.05, contact_model=contact_model, samples=1)
    pairs = set()
    for i in range(contacts.num_point_pair_contacts()):
        pair = contacts.point_pair_contact_info(i).point_pair()
        pairs.add(frozenset((inspector.GetName(pair.id_A), inspector.GetName(pair.id_B))))
    for i in range(contacts.num_hydroelastic_contacts()):
        surface = contacts.hydroelastic_contact_info(i).contact_surface()
        pairs.add(frozenset((inspector.GetName(surface.id_M()),
                             inspector.GetName(surface.id_N()))))
    # Platform front patches 1, 2 against the upper arm's lower front patch 19.
    assert frozenset(("robot::skin_01", "robot::skin_19")) in pairs
    assert frozenset(("robot::skin_02", "robot::skin_19")) in pairs
    if contact_model != "point":  # compliant foam against compliant foam
        assert contacts.num_hydroelastic_contacts() >= 2


def test_add_robot_rejects_bad_plants(tmp_path):
    with pytest.raises(ValueError, match="discrete"):
        robot_model.add_robot(MultibodyPlant(0.0))
    finalized = MultibodyPlant(1e-3)
    finalized.Finalize()
    with pytest.raises(ValueError, match="finalized"):
        robot_model.add_robot(finalized)
    other = tmp_path / "other.sdf"
    other.write_text(robot_model.default_model_path().read_text()
                     .replace('model name="robot"', 'model name="bot"')
                     .replace("meshes/", f"{robot_model.default_model_path().parent}/meshes/"))
    with pytest.raises(ValueError, match="must be named 'robot'"):
        robot_model.add_robot(MultibodyPlant(1e-3), model_file=other)
    # Without the coupler, a continuous plant is fine.
    plant = MultibodyPlant(0.0)
    robot_model.add_robot(plant, couple_fingers=False)
    assert plant.num_constraints() == 0


def test_default_finger_positions_and_opening_helpers(model):
    plant, _, robot = model
    context = plant.CreateDefaultContext()
    q = plant.GetPositions(context, robot)
    np.testing.assert_allclose(q[11:], [0.03, 0.03])
    assert plant.num_constraints() == 1  # the finger coupler
    np.testing.assert_allclose(robot_model.finger_position_for_opening([0.06, 0.5, -1.0]),
                               [0.03, 0.05, 0.0])
    assert robot_model.opening_for_finger_position(0.02) == pytest.approx(0.04)
    assert robot_model.actuator_name("arm_joint3") == "arm_joint3_motor"


def test_generated_files_are_up_to_date():
    spec = importlib.util.spec_from_file_location("make_robot", REPO / "tools" / "make_robot.py")
    make_robot = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("make_robot", make_robot)  # dataclasses look their module up
    spec.loader.exec_module(make_robot)
    assert make_robot.stale_files() == [], "run: python tools/make_robot.py"
    assert make_robot.main(["--check"]) == 0
    files = make_robot.generated_files()
    assert sum(p.endswith(".obj") for p in files) == 32  # one per curved arm patch
    # The package's models/ is the repository's (a link in the checkout).
    assert robot_model.default_model_path().resolve() == REPO / make_robot.SDF_RELPATH
    assert robot_model.default_layout_path().resolve() == REPO / make_robot.LAYOUT_RELPATH
