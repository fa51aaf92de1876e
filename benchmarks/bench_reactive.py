"""Reactive back half: aggregator + J^T + P-controller + gripper behaviour, cost per
1 kHz control tick.

The real robot (``models/sdf/robot.sdf``) with the bundled 45-segment layout
(``models/skin/layout.yaml``; a synthetic 45-segment layout over the robot's
links if it cannot be loaded).  Every segment is active and touched at its patch
centre, alternately in Push and Pull, so every skin link carries a wrench.  The
measured q alternates between two configurations so the J^T system recomputes
its kinematics every tick.  Each stage is timed on its own (inputs marked
changed so nothing comes from the cache), then the three systems as one diagram
stepped by a Simulator one tick at a time.  The gripper behaviour holds a few
commands it has already acted on (the usual tick).
"""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from benchmarks.runner import Row, median_time
from drake_skin.controller.behaviours import GripperBehaviour
from drake_skin.controller.config import ForceLawConfig
from drake_skin.controller.jacobian_torque import JacobianTransposeTorque
from drake_skin.controller.modes import BehaviourCommand, BehaviourCommands
from drake_skin.controller.p_controller import ReactiveController
from drake_skin.controller.stage import StageSystem
from drake_skin.controller.wrench_aggregator import LinkWrenchAggregator
from drake_skin.signals import (
    NUM_ROBOT_DOFS,
    PORT_ARM_DESIRED_STATE,
    PORT_BEHAVIOUR_COMMAND,
    PORT_GRIPPER_REQUEST,
    PORT_JOINT_TORQUES,
    PORT_LINK_WRENCHES,
    PORT_ROBOT_STATE,
    PORT_SKIN_CONTACTS,
    PORT_SKIN_MODES,
    Mode,
    SkinContacts,
)
from drake_skin.skin.layout import SkinLayout

NUMBER = 200  # ticks per sample
TICK_GOAL_US = 300.0  # the whole back half in under 30 % of the 1 ms control period


def _robot() -> tuple[MultibodyPlant, object]:
    from drake_skin.model.robot_model import add_robot

    plant = MultibodyPlant(time_step=0.001)
    robot = add_robot(plant)
    plant.Finalize()
    return plant, robot


def _layout() -> tuple[SkinLayout, str]:
    try:
        from drake_skin.skin.layout import load_skin_layout

        return load_skin_layout(), "bundled layout"
    except Exception:  # any load problem: fall back to a synthetic layout
        from drake_skin.model.robot_model import ROBOT_BODIES

        n = 45
        links = tuple(ROBOT_BODIES[i % len(ROBOT_BODIES)] for i in range(n))
        square = np.array([[0, 0, 0], [0, 0.05, 0], [0.05, 0.05, 0], [0.05, 0, 0]], float)
        layout = SkinLayout(
            ids=np.arange(n), can_ids=np.arange(0x100, 0x100 + n), links=links,
            geometry_names=tuple(f"segment_{i}" for i in range(n)),
            corners=np.tile(square, (n, 1, 1)) + np.arange(n)[:, None, None] * 0.01,
            normals=np.tile([0.0, 0.0, 1.0], (n, 4, 1)), bulge=np.zeros((n, 2)),
            voltages=np.zeros((n, 4, 2)), k_press=np.ones(n), tare=np.zeros(n))
        return layout, "synthetic layout"


def _touch_everything(layout: SkinLayout) -> tuple[SkinContacts, np.ndarray]:
    n = layout.num_segments
    contacts = SkinContacts.zeros(n)
    normal = layout.normals.mean(axis=1)
    contacts.normal[:] = normal / np.linalg.norm(normal, axis=1, keepdims=True)
    contacts.point[:] = layout.corners.mean(axis=1)
    contacts.pressure[:] = np.linspace(1.0, 4.0, n)
    contacts.force[:] = -contacts.pressure[:, None] * contacts.normal
    contacts.active[:] = True
    contacts.stale[:] = False
    contacts.stamp[:] = 0.0
    modes = np.where(np.arange(n) % 2 == 0, Mode.PUSH, Mode.PULL).astype(float)
    return contacts, modes


def _states() -> list[np.ndarray]:
    q_a = np.zeros(NUM_ROBOT_DOFS)
    q_a[3:11] = [0.3, 0.5, -0.2, 0.8, 0.1, -0.6, 0.4, 0.2]
    q_b = q_a.copy()
    q_b[3:11] += 0.01
    return [np.concatenate([q, np.zeros(NUM_ROBOT_DOFS)]) for q in (q_a, q_b)]


def bench_reactive() -> list[Row]:
    plant, robot = _robot()
    layout, layout_note = _layout()
    contacts, modes = _touch_everything(layout)
    states = _states()
    note = f"{layout.num_segments} segments on {len(layout.link_names)} links, {layout_note}"
    rows: list[Row] = []

    # Stage 1: the aggregator (output + Pull latch update).
    aggregator = StageSystem(LinkWrenchAggregator(layout, ForceLawConfig()))
    a_ctx = aggregator.CreateDefaultContext()
    aggregator.GetInputPort(PORT_SKIN_CONTACTS).FixValue(a_ctx, contacts)
    a_modes = aggregator.GetInputPort(PORT_SKIN_MODES).FixValue(a_ctx, modes)

    def aggregator_tick():
        a_modes.GetMutableData()  # mark the input changed: no cached output
        aggregator.GetOutputPort(PORT_LINK_WRENCHES).Eval(a_ctx)
        update = aggregator.EvalUniquePeriodicDiscreteUpdate(a_ctx)
        a_ctx.get_mutable_discrete_state().SetFrom(update)

    wrenches = aggregator.GetOutputPort(PORT_LINK_WRENCHES).Eval(a_ctx)
    assert wrenches.active.all()
    t_agg = median_time(aggregator_tick, number=NUMBER)
    rows.append(Row("reactive/aggregator", t_agg * 1e6, "us", note=f"output + update; {note}"))

    # Stage 2: J^T over all skin links, kinematics recomputed each tick.
    jt = StageSystem(JacobianTransposeTorque(plant, robot))
    j_ctx = jt.CreateDefaultContext()
    jt.GetInputPort(jt.stage.wrench_input_names[0]).FixValue(j_ctx, wrenches)
    j_state = jt.GetInputPort(PORT_ROBOT_STATE).FixValue(j_ctx, states[0])
    flip = [0]

    def jacobian_tick():
        flip[0] ^= 1
        j_state.GetMutableData().get_mutable_value().SetFromVector(states[flip[0]])
        jt.GetOutputPort(PORT_JOINT_TORQUES).Eval(j_ctx)

    t_jt = median_time(jacobian_tick, number=NUMBER)
    tau = jt.GetOutputPort(PORT_JOINT_TORQUES).Eval(j_ctx).copy()
    rows.append(Row("reactive/jacobian_transpose", t_jt * 1e6, "us",
                    note=f"{len(layout.link_names)} links active, new q each tick"))

    # Stage 3: the controller's periodic update (outputs are state reads).
    controller = StageSystem(ReactiveController(plant))
    c_ctx = controller.CreateDefaultContext()
    c_tau = controller.GetInputPort(PORT_JOINT_TORQUES).FixValue(c_ctx, tau)
    controller.GetInputPort(PORT_ROBOT_STATE).FixValue(c_ctx, states[0])
    controller.ExecuteInitializationEvents(c_ctx)

    def controller_tick():
        c_tau.GetMutableData()
        update = controller.EvalUniquePeriodicDiscreteUpdate(c_ctx)
        c_ctx.get_mutable_discrete_state().SetFrom(update)
        controller.GetOutputPort(PORT_ARM_DESIRED_STATE).Eval(c_ctx)

    t_ctrl = median_time(controller_tick, number=NUMBER)
    rows.append(Row("reactive/controller", t_ctrl * 1e6, "us", note="update + output"))

    # Stage 4: the gripper behaviour's periodic update (no new command) and output.
    gripper = StageSystem(GripperBehaviour(open_gap=0.06))
    g_ctx = gripper.CreateDefaultContext()
    g_cmd = gripper.GetInputPort(PORT_BEHAVIOUR_COMMAND).FixValue(g_ctx, BehaviourCommands(tuple(
        BehaviourCommand(i, name, 0.0, "command")
        for i, name in enumerate(["gripper_close", "gripper_open", "gripper_close"], 1))))
    update = gripper.EvalUniquePeriodicDiscreteUpdate(g_ctx)  # act on them once
    g_ctx.get_mutable_discrete_state().SetFrom(update)

    def gripper_tick():
        g_cmd.GetMutableData()
        update = gripper.EvalUniquePeriodicDiscreteUpdate(g_ctx)
        g_ctx.get_mutable_discrete_state().SetFrom(update)
        gripper.GetOutputPort(PORT_GRIPPER_REQUEST).Eval(g_ctx)

    t_grip = median_time(gripper_tick, number=NUMBER)
    assert gripper.GetOutputPort(PORT_GRIPPER_REQUEST).Eval(g_ctx)[0] == 0.0
    rows.append(Row("reactive/gripper_behaviour", t_grip * 1e6, "us",
                    note="update + output, nothing new"))
    total = t_agg + t_jt + t_ctrl + t_grip
    rows.append(Row("reactive/sum_of_stages", total * 1e6, "us",
                    note="the four rows above, each stage's system alone"))

    # The three wired as one diagram, stepped one 1 ms tick at a time.
    builder = DiagramBuilder()
    agg = builder.AddSystem(StageSystem(LinkWrenchAggregator(layout, ForceLawConfig())))
    jts = builder.AddSystem(StageSystem(JacobianTransposeTorque(plant, robot)))
    ctrl = builder.AddSystem(StageSystem(ReactiveController(plant)))
    builder.Connect(agg.GetOutputPort(PORT_LINK_WRENCHES),
                    jts.GetInputPort(jts.stage.wrench_input_names[0]))
    builder.Connect(jts.GetOutputPort(PORT_JOINT_TORQUES), ctrl.GetInputPort(PORT_JOINT_TORQUES))
    builder.ExportInput(agg.GetInputPort(PORT_SKIN_CONTACTS), "skin.contacts")
    builder.ExportInput(agg.GetInputPort(PORT_SKIN_MODES), "skin.modes")
    state_in = builder.ExportInput(jts.GetInputPort(PORT_ROBOT_STATE), "robot.state_measured")
    builder.ConnectInput(state_in, ctrl.GetInputPort(PORT_ROBOT_STATE))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    d_ctx = simulator.get_mutable_context()
    diagram.GetInputPort("skin.contacts").FixValue(d_ctx, contacts)
    diagram.GetInputPort("skin.modes").FixValue(d_ctx, modes)
    d_state = diagram.GetInputPort("robot.state_measured").FixValue(d_ctx, states[0])
    simulator.Initialize()
    step = [0]

    def diagram_tick():
        step[0] += 1
        d_state.GetMutableData().get_mutable_value().SetFromVector(states[step[0] % 2])
        simulator.AdvanceTo(step[0] * 1e-3)

    t_diagram = median_time(diagram_tick, number=NUMBER)
    assert np.any(ctrl.GetOutputPort(PORT_ARM_DESIRED_STATE).Eval(
        ctrl.GetMyContextFromRoot(d_ctx))[8:] != 0.0)
    rows.append(Row("reactive/diagram_tick", t_diagram * 1e6, "us", f"<= {TICK_GOAL_US:g} us",
                    t_diagram * 1e6 <= TICK_GOAL_US,
                    note="Simulator.AdvanceTo one 1 ms tick, no plant"))
    return rows
