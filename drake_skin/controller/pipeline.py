"""The controller's stage table: which stages a scenario needs and how they connect.

.. code-block:: text

    skin.frames ─► segment_mapper ─► mode_manager ─► wrench_aggregator ─┐ skin
                                      │    │                            ▼
               autonomous_motion ◄────┘    └─► gripper_behaviour   jacobian_transpose
               (phase motions, obstacle,       (+ handover)             │  ▲ self_collision
                exploration)                        │                   ▼  │ (repulsion)
                 │  └─► environment_model           │    (task_hold: null space)
                 │                                  │    reactive_controller (limits)
                 └────── autonomy.velocity ─────────┴──────►  │
                                                              ▼
                                       self_collision_guard ─► arm / base / gripper commands

Every stage that needs kinematics reads ``robot.state_measured``.
:func:`controller_table` lists the stages of a scenario (each configured from
it, the self-collision ones and the hand-over only when enabled) and their
connections; :func:`drake_skin.controller.stage.build_stage_diagram` builds the
Diagram, one LeafSystem per stage (the default of
:func:`drake_skin.run.builder.build_controller`), and
:class:`drake_skin.controller.fused.FusedStages` runs the same table in one
system (``controller: {fused: true}``).
"""

from __future__ import annotations

import typing

import numpy as np
from pydrake.multibody.plant import MultibodyPlant

from drake_skin.controller.autonomy.environment_model import EnvironmentModelSystem
from drake_skin.controller.autonomy.handover import HandoverBehaviour
from drake_skin.controller.autonomy.state import NUM_AUTONOMY_VELOCITY
from drake_skin.controller.autonomy.system import AutonomousMotion
from drake_skin.controller.behaviours import GripperBehaviour
from drake_skin.controller.jacobian_torque import JacobianTransposeTorque
from drake_skin.controller.modes import ModeManager
from drake_skin.controller.p_controller import ReactiveController
from drake_skin.controller.segment_mapper import SegmentMapper
from drake_skin.controller.self_collision.guard import SelfCollisionGuard
from drake_skin.controller.self_collision.repulsion import SelfCollisionWrenches
from drake_skin.controller.stage import Input, Output, Stage, StageTable
from drake_skin.controller.task_hold import TaskHold
from drake_skin.controller.wrench_aggregator import LinkWrenchAggregator
from drake_skin.errors import ConfigError
from drake_skin.signals import (
    PORT_ARM_DESIRED_STATE,
    PORT_AUTONOMY_VELOCITY,
    PORT_BASE_TWIST,
    PORT_BEHAVIOUR_COMMAND,
    PORT_GRIPPER_REQUEST,
    PORT_HANDOVER_COMMAND,
    PORT_HANDOVER_VELOCITY,
    PORT_JOINT_TORQUES,
    PORT_LINK_WRENCHES,
    PORT_MODES_COMMAND,
    PORT_MODES_MOTION,
    PORT_MODES_PHASE,
    PORT_MOTION_CONTACTS,
    PORT_RECORDED_CONTACTS,
    PORT_ROBOT_STATE,
    PORT_SELF_COLLISION_WRENCHES,
    PORT_SKIN_CONTACTS,
    PORT_SKIN_FRAMES,
    PORT_SKIN_MODES,
    PORT_TASK_TORQUES,
    ROBOT_INSTANCE,
)
from drake_skin.skin.layout import SkinLayout

if typing.TYPE_CHECKING:  # the stages read their settings from it
    from drake_skin.scenario import Scenario

#: The Jacobian-transpose stage's wrench inputs: the skin's and the repulsion's.
WRENCH_INPUT_SKIN, WRENCH_INPUT_SELF_COLLISION = "skin", "self_collision"
#: The outputs a stage makes that the controller diagram keeps to itself.
_INTERNAL = (PORT_GRIPPER_REQUEST, PORT_MODES_MOTION)


class VectorSum(Stage):
    """``sum = u0 + u1``: two vectors of one size added (no state)."""

    def __init__(self, size: int, *, name: str = "sum"):
        self.name = name
        self.inputs = (Input("u0", size=size), Input("u1", size=size))
        self.outputs = (Output("sum", size=size, reads=("u0", "u1"),
                               calc=lambda state, inputs, out: np.add(
                                   inputs["u0"], inputs["u1"], out=out)),)


def check_phase_motions(scenario: Scenario) -> None:
    """Every task phase's ``motion`` must be one of ``autonomy.motions`` (ConfigError)."""
    motions = scenario.autonomy.motions
    for k, phase in enumerate(scenario.modes.phases):
        if phase.motion and phase.motion not in motions:
            raise ConfigError(f"names motion {phase.motion!r}, which autonomy.motions does not "
                              f"define ({', '.join(motions) or 'none defined'})",
                              item=f"modes.phases[{k}] ({phase.name})", field="motion")


def controller_table(scenario: Scenario, layout: SkinLayout, plant: MultibodyPlant,
                     collision_model=None) -> StageTable:
    """The controller's stages for ``scenario`` and their connections.

    ``plant``: the controller's own model of the robot (kinematics, limits);
    ``collision_model``: the self-collision model the repulsion and the guard
    share (needed when ``scenario.self_collision`` enables either).  The
    diagram's inputs are ``skin.frames``, ``robot.state_measured`` and
    ``modes.command`` (optional); its outputs are the commands and every
    stage output but the internal ``gripper.request`` and ``modes.motion``
    (the guard's commands in place of the controller's when it is on).  Every
    entry is a :class:`~drake_skin.controller.stage.Stage`, so both forms can
    run the table (the stage diagram and
    :class:`~drake_skin.controller.fused.FusedStages`).
    """
    check_phase_motions(scenario)
    period = scenario.controller.period
    avoid, auto = scenario.self_collision, scenario.autonomy
    repulsion = avoid.enabled and avoid.repulsion
    guarded = avoid.enabled and avoid.guard
    if (repulsion or guarded) and collision_model is None:
        raise ValueError("self-collision avoidance is enabled: give its collision_model")
    table = StageTable()
    add, connect = table.add, table.connect
    # 1. Frames -> per-segment contacts.
    mapper = add(SegmentMapper(layout, scenario.mapper))
    # 2. Modes, the alphabet and the hold-back of young presses.
    modes = add(ModeManager(layout, scenario.modes))
    connect(mapper, PORT_SKIN_CONTACTS, modes)
    # 3. Force laws and per-link wrenches (eqs. 10-14), and the repulsion's.
    aggregator = add(LinkWrenchAggregator(layout, scenario.force_laws, period=period))
    connect(modes, PORT_MOTION_CONTACTS, aggregator, PORT_SKIN_CONTACTS)
    connect(modes, PORT_SKIN_MODES, aggregator)
    sources = [WRENCH_INPUT_SKIN]
    if repulsion:
        repel = add(SelfCollisionWrenches(collision_model, avoid))
        sources.append(WRENCH_INPUT_SELF_COLLISION)
    # 4. Jacobian transpose (eq. 15), the superposition of every wrench source.
    jt = add(JacobianTransposeTorque(plant, ROBOT_INSTANCE, wrench_input_names=sources))
    connect(aggregator, PORT_LINK_WRENCHES, jt, WRENCH_INPUT_SKIN)
    if repulsion:
        connect(repel, PORT_SELF_COLLISION_WRENCHES, jt, WRENCH_INPUT_SELF_COLLISION)
    # 5. The autonomy: the phase's motion, Obstacle Detection, Exploration; the
    #    hand-over; the environment model of the recorded contacts.
    autonomy = add(AutonomousMotion(plant, layout, auto,
                                    pulse_max=scenario.modes.alphabet.pulse[1]))
    for port in (PORT_MODES_MOTION, PORT_MODES_PHASE, PORT_SKIN_MODES):
        connect(modes, port, autonomy)
    connect(mapper, PORT_SKIN_CONTACTS, autonomy)
    environment = add(EnvironmentModelSystem(auto.environment))
    connect(autonomy, PORT_RECORDED_CONTACTS, environment)
    velocity = (autonomy, PORT_AUTONOMY_VELOCITY)
    handover = total_name = None
    if auto.handover.enabled:
        handover = add(HandoverBehaviour(auto.handover, layout, period=auto.period),
                       name="handover")
        connect(mapper, PORT_SKIN_CONTACTS, handover)
        connect(modes, PORT_BEHAVIOUR_COMMAND, handover)
        total = total_name = add(VectorSum(NUM_AUTONOMY_VELOCITY, name="autonomy_sum"))
        connect(autonomy, PORT_AUTONOMY_VELOCITY, total, "u0")
        connect(handover, PORT_HANDOVER_VELOCITY, total, "u1")
        velocity = (total, "sum")
    # 6. The P-controller with limits, and the gripper behaviour.
    controller = add(ReactiveController(plant, scenario.controller,
                                        model_instance=ROBOT_INSTANCE))
    if scenario.task.enabled:
        # The task held: the skin's motion in its null space (task_hold).
        task = add(TaskHold(plant, scenario.task, scenario.controller,
                            model_instance=ROBOT_INSTANCE,
                            phase_names=tuple(p.name for p in scenario.modes.phases)))
        connect(jt, PORT_JOINT_TORQUES, task)
        if scenario.task.phases:
            connect(modes, PORT_MODES_PHASE, task)
        connect(task, PORT_TASK_TORQUES, controller, PORT_JOINT_TORQUES)
    else:
        connect(jt, PORT_JOINT_TORQUES, controller)
    connect(*velocity, controller, PORT_AUTONOMY_VELOCITY)
    gripper = add(GripperBehaviour(open_gap=scenario.controller.gripper_initial_gap,
                                   period=period))
    connect(modes, PORT_BEHAVIOUR_COMMAND, gripper)
    if handover is not None:
        connect(handover, PORT_HANDOVER_COMMAND, gripper)
    connect(gripper, PORT_GRIPPER_REQUEST, controller)
    # 7. The self-collision check of the controller's command before it leaves.
    commands = controller
    if guarded:
        guard = add(SelfCollisionGuard(collision_model, avoid, period=period))
        for port in (PORT_ARM_DESIRED_STATE, PORT_BASE_TWIST):
            connect(controller, port, guard)
        commands = guard
    # 8. The diagram's inputs and outputs.
    table.export_input(PORT_SKIN_FRAMES, (mapper, PORT_SKIN_FRAMES))
    table.export_input(PORT_ROBOT_STATE, *(
        (name, PORT_ROBOT_STATE) for name, stage in table.systems.items()
        if any(spec.name == PORT_ROBOT_STATE for spec in stage.inputs)))
    table.export_input(PORT_MODES_COMMAND, (modes, PORT_MODES_COMMAND))
    for name in (PORT_ARM_DESIRED_STATE, PORT_BASE_TWIST):
        table.export_output(commands, name)
    for name in table.systems:
        if name not in (gripper, total_name):
            table.export_all_outputs(name, skip=(*_INTERNAL, *table.outputs))
    return table


__all__ = ["WRENCH_INPUT_SELF_COLLISION", "WRENCH_INPUT_SKIN", "VectorSum",
           "check_phase_motions", "controller_table"]
