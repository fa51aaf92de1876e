"""The robot side of the diagram: ``build_station(scenario, hardware=False)``.

The simulated station holds the MultibodyPlant and SceneGraph of the robot and
the scenario's obstacles, plus the drivers that turn the controller's commands
into the plant's PD set-points.  It exports, by name:

=====================================  =====  ====================================
port                                   size   meaning
=====================================  =====  ====================================
input  ``arm.desired_state``           16     [q_d (8); v_d (8)] of the arm joints
input  ``base.twist_command``          2      [v (m/s); ω (rad/s)] of the platform
input  ``gripper.position_command``    1      gap between the fingers [m]
output ``robot.state_measured``        26     [q (13); v (13)] in signals.ROBOT_JOINTS order
output ``sim.*``                       —      simulation-only ("cheat") ports
=====================================  =====  ====================================

The hardware station (``hardware=True``) exposes exactly the same non-``sim.``
ports; the controller never reads a ``sim.`` port.
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import AddContactMaterial, Box, ProximityProperties
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlant,
)
from pydrake.multibody.tree import SpatialInertia, UnitInertia
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    Gain,
    Selector,
    SelectorParams,
    TrajectorySource,
)

from drake_skin.errors import ConfigError
from drake_skin.model import robot_model
from drake_skin.resources import built_from_files
from drake_skin.scenario import BoxObstacle, Scenario, load_layout, resolve_model_path
from drake_skin.signals import (
    ARM_JOINTS,
    ARM_SLICE,
    BASE_JOINTS,
    FINGER_JOINTS,
    PORT_ARM_DESIRED_STATE,
    PORT_BASE_DESIRED_STATE,
    PORT_BASE_TWIST,
    PORT_GRIPPER_COMMAND,
    PORT_PLANT_DESIRED_STATE,
    PORT_ROBOT_STATE,
    PORT_SIM_BASE_POSE_REFERENCE,
    PORT_SIM_BODY_POSES,
    PORT_SIM_CONTACT_RESULTS,
    PORT_SIM_HAND_REFERENCE,
    PORT_SIM_HAND_STATE,
    PORT_SIM_PLANT_STATE,
    PORT_SIM_QUERY_OBJECT,
    PORT_SKIN_FRAMES,
    PORT_SKIN_STATE,
    PORT_SKIN_TRUTH,
    ROBOT_INSTANCE,
    ROBOT_JOINTS,
)
from drake_skin.skin.layout import SkinLayout, validate_against_plant
from drake_skin.station.base_driver import UnicycleBaseDriver
from drake_skin.station.sim_hand import add_hand, compile_hand_script, make_spot_resolver
from drake_skin.station.sim_skin import SimulatedSkin


class ActuatorCommandMux(Diagram):
    """Packs base, arm and gripper set-points into the plant's desired-state port.

    .. code-block:: text

        base.desired_state (6) ────────►┌────────────────────┐
        arm.desired_state (16) ────────►│ ActuatorCommandMux ├─► plant desired state
        gripper.position_command (1) ──►└────────────────────┘   (2 × actuators)

    The output is ordered by increasing JointActuatorIndex, as the plant wants.
    The gripper gap g becomes the left finger's set-point g / 2 (the right one
    follows through the coupler constraint), with desired velocity 0.

    Built from Drake primitives (a Gain of 1/2 on the gap, a zero source and a
    Selector that picks each output element), so it costs no Python per tick.
    """

    def __init__(self, actuated_joint_names: list[str]):
        super().__init__()
        # Stack [base q(3), arm q(8), finger q(1)] then the same for v.
        stacked = [*BASE_JOINTS, *ARM_JOINTS, FINGER_JOINTS[0]]
        try:
            index = np.array([stacked.index(name) for name in actuated_joint_names])
        except ValueError as exc:
            raise ConfigError(f"actuated joint not driven by the station: {exc}",
                              item="robot model", field="actuators") from None
        self._q_index = index
        self._v_index = index + len(stacked)
        builder = DiagramBuilder()
        params = SelectorParams()
        params.inputs = [SelectorParams.InputPortParams(name=name, size=size) for name, size in
                         (("base", 6), ("arm", 16), ("half_gap", 1), ("zero", 1))]
        # Where each element of the stacked vector comes from: (input port, offset).
        source = ([(0, k) for k in range(3)] + [(1, k) for k in range(8)] + [(2, 0)]
                  + [(0, 3 + k) for k in range(3)] + [(1, 8 + k) for k in range(8)] + [(3, 0)])
        params.outputs = [SelectorParams.OutputPortParams(name="y0", selections=[
            SelectorParams.OutputSelection(input_port_index=source[k][0],
                                           input_offset=source[k][1])
            for k in (*self._q_index, *self._v_index)])]
        selector = builder.AddNamedSystem("selector", Selector(params))
        half = builder.AddNamedSystem("half_gap", Gain(0.5, 1))
        zero = builder.AddNamedSystem("zero", ConstantVectorSource(np.zeros(1)))
        builder.Connect(half.get_output_port(), selector.get_input_port(2))
        builder.Connect(zero.get_output_port(), selector.get_input_port(3))
        inputs = [builder.ExportInput(selector.get_input_port(0), PORT_BASE_DESIRED_STATE),
                  builder.ExportInput(selector.get_input_port(1), PORT_ARM_DESIRED_STATE),
                  builder.ExportInput(half.get_input_port(), PORT_GRIPPER_COMMAND)]
        output = builder.ExportOutput(selector.get_output_port(0), PORT_PLANT_DESIRED_STATE)
        builder.BuildInto(self)
        self.base_input, self.arm_input, self.gripper_input = (
            self.get_input_port(i) for i in inputs)
        self.output = self.get_output_port(output)


def _add_box(plant: MultibodyPlant, box: BoxObstacle, robot, where: str) -> None:
    X = RigidTransform(RollPitchYaw(np.radians(box.rpy_deg)), np.asarray(box.position, float))
    carrier = None
    if box.attached_to:
        if not plant.HasBodyNamed(box.attached_to, robot):
            raise ConfigError(f"the robot has no body {box.attached_to!r}", item=where,
                              field="attached_to")
        if not box.mass > 0:
            raise ConfigError("a carried box needs a mass > 0", item=where, field="mass")
        carrier = plant.GetBodyByName(box.attached_to, robot)
    shape = Box(*box.size)
    props = ProximityProperties()

    AddContactMaterial(dissipation=5.0, point_stiffness=2e4,
                       friction=CoulombFriction(box.friction, box.friction), properties=props)
    if box.mass > 0:
        instance = plant.AddModelInstance(box.name)
        inertia = SpatialInertia(box.mass, np.zeros(3), UnitInertia.SolidBox(*box.size))
        body = plant.AddRigidBody(box.name, instance, inertia)
        X_body = RigidTransform()
    else:
        body = plant.world_body()
        X_body = X
    plant.RegisterCollisionGeometry(body, X_body, shape, box.name, props)
    plant.RegisterVisualGeometry(body, X_body, shape, box.name, np.asarray(box.color, float))
    if carrier is not None:
        plant.WeldFrames(carrier.body_frame(), body.body_frame(), X)
    elif box.mass > 0:
        plant.SetDefaultFloatingBaseBodyPose(body, X)


def initial_robot_positions(scenario: Scenario) -> np.ndarray:
    """The robot's q (13, signals.ROBOT_JOINTS order) at the start of the scenario."""
    r = scenario.robot
    half = 0.5 * r.gripper_opening
    return np.concatenate([r.base_pose, r.arm_positions, [half, half]])


def add_robot_and_scene(builder: DiagramBuilder, scenario: Scenario):
    """Adds plant, SceneGraph, robot, obstacles and the hand; returns (plant, scene_graph, robot).

    The plant is finalized and its default positions are the scenario's initial ones.
    """
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    robot = robot_model.add_robot(plant, model_file=resolve_model_path(scenario.robot.model))
    for k, box in enumerate(scenario.obstacles):
        _add_box(plant, box, robot, f"obstacles[{k}] ({box.name})")
    if scenario.hand.enabled:
        add_hand(plant, scenario.hand)
    plant.Finalize()
    names = [plant.get_joint(j).name() for j in plant.GetJointIndices(robot)
             if plant.get_joint(j).num_velocities() > 0]
    if tuple(names) != ROBOT_JOINTS:
        raise ConfigError(f"joints are {names}, expected {list(ROBOT_JOINTS)}",
                          where=scenario.robot.model, field="joints")
    plant.SetDefaultPositions(robot, initial_robot_positions(scenario))
    return plant, scene_graph, robot


def build_station(scenario: Scenario, *, hardware: bool = False, meshcat=None,
                  layout: SkinLayout | None = None) -> Diagram:
    """The robot side: simulated (MultibodyPlant) or, with ``hardware``, the real robot.

    ``layout``: the scenario's skin layout when the caller has loaded it already
    (default: loaded here, see :func:`load_layout`)."""
    if hardware:
        from drake_skin.station.hardware import build_hardware_station

        return build_hardware_station(scenario)
    builder = DiagramBuilder()
    # 1. Plant, scene graph, robot model, obstacles, hand; finalize; initial pose.
    plant, scene_graph, robot = add_robot_and_scene(builder, scenario)
    plant.set_name("plant")
    layout = layout if layout is not None else load_layout(scenario)
    # The check depends on the layout and the robot's file only: once per pair.
    built_from_files(lambda: validate_against_plant(layout, plant, scene_graph),
                     (resolve_model_path(scenario.robot.model),), key=layout.fingerprint())
    # 2. Drivers: the unicycle base reference and the set-point mux.
    base = builder.AddNamedSystem(
        "base_driver", UnicycleBaseDriver(scenario.robot.base_pose, plant.time_step()))
    actuated = [plant.get_joint(plant.get_joint_actuator(a).joint().index()).name()
                for a in plant.GetJointActuatorIndices(robot)]
    mux = builder.AddNamedSystem("command_mux", ActuatorCommandMux(actuated))
    builder.Connect(base.desired_state_output, mux.base_input)
    builder.Connect(mux.output, plant.get_desired_state_input_port(robot))
    # 3. The simulated skin: plant contacts to CAN frames.
    skin = builder.AddNamedSystem("sim_skin", SimulatedSkin(
        plant, scene_graph, layout, scenario.sim_skin, seed=scenario.random_seed))
    builder.Connect(plant.get_contact_results_output_port(), skin.contact_input)
    builder.Connect(plant.get_body_poses_output_port(), skin.poses_input)
    builder.Connect(plant.get_state_output_port(robot), skin.robot_state_input)  # its FK
    # 4. The scripted hand.
    if scenario.hand.enabled:
        hand = plant.GetModelInstanceByName("hand")
        trajectory = compile_hand_script(scenario.hand, make_spot_resolver(plant, layout, robot))
        script = builder.AddNamedSystem("hand_script", TrajectorySource(
            trajectory, output_derivative_order=1))
        builder.Connect(script.get_output_port(), plant.get_desired_state_input_port(hand))
        builder.ExportOutput(plant.get_state_output_port(hand), PORT_SIM_HAND_STATE)
        builder.ExportOutput(script.get_output_port(), PORT_SIM_HAND_REFERENCE)
    # 5. Visualization, when asked for.
    if meshcat is not None:
        from pydrake.visualization import AddDefaultVisualization

        AddDefaultVisualization(builder, meshcat=meshcat)
    # 6. Exported ports: the hardware-compatible ones, then the sim-only ones.
    builder.ExportInput(mux.arm_input, PORT_ARM_DESIRED_STATE)
    builder.ExportInput(base.twist_input, PORT_BASE_TWIST)
    builder.ExportInput(mux.gripper_input, PORT_GRIPPER_COMMAND)
    builder.ExportOutput(plant.get_state_output_port(robot), PORT_ROBOT_STATE)
    builder.ExportOutput(skin.frames_output, PORT_SKIN_FRAMES)
    builder.ExportOutput(skin.truth_output, PORT_SKIN_TRUTH)
    builder.ExportOutput(skin.state_output, PORT_SKIN_STATE)
    builder.ExportOutput(plant.get_contact_results_output_port(), PORT_SIM_CONTACT_RESULTS)
    builder.ExportOutput(scene_graph.get_query_output_port(), PORT_SIM_QUERY_OBJECT)
    builder.ExportOutput(plant.get_body_poses_output_port(), PORT_SIM_BODY_POSES)
    builder.ExportOutput(plant.get_state_output_port(), PORT_SIM_PLANT_STATE)
    builder.ExportOutput(base.pose_output, PORT_SIM_BASE_POSE_REFERENCE)
    diagram = builder.Build()
    diagram.set_name("station")
    return diagram


def hold_robot(builder: DiagramBuilder, station: Diagram, scenario: Scenario,
               gripper: float | None = None) -> None:
    """Feed ``station`` (already in ``builder``) constant commands: the arm held at
    the scenario's initial positions, the base at rest, the gripper at
    ``gripper`` (default the scenario's opening) -- a station without a controller."""
    q0 = initial_robot_positions(scenario)
    gap = scenario.robot.gripper_opening if gripper is None else gripper
    for port, value in ((PORT_ARM_DESIRED_STATE, np.concatenate([q0[ARM_SLICE], np.zeros(8)])),
                        (PORT_BASE_TWIST, np.zeros(2)), (PORT_GRIPPER_COMMAND, [gap])):
        source = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(source.get_output_port(), station.GetInputPort(port))


def station_plant(station: Diagram) -> MultibodyPlant:
    """The MultibodyPlant inside a simulated station."""
    return station.GetSubsystemByName("plant")


def robot_instance(plant: MultibodyPlant):
    return plant.GetModelInstanceByName(ROBOT_INSTANCE)
