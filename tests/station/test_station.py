"""The simulated station: ports, holding still, and the differential-drive base."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, VectorLogSink
from support.refusal import assert_refused

from drake_skin.errors import ConfigError
from drake_skin.scenario import load_scenario
from drake_skin.signals import (
    ARM_SLICE,
    PORT_ARM_DESIRED_STATE,
    PORT_BASE_TWIST,
    PORT_GRIPPER_COMMAND,
    PORT_ROBOT_STATE,
    SIM_PREFIX,
)
from drake_skin.station.build import build_station, initial_robot_positions


def _port_names(system):
    inputs = {system.get_input_port(i).get_name() for i in range(system.num_input_ports())}
    outputs = {system.get_output_port(i).get_name() for i in range(system.num_output_ports())}
    return inputs, outputs


def _drive(scenario, twist, duration, gap=0.06):
    builder = DiagramBuilder()
    station = builder.AddSystem(build_station(scenario))
    q0 = initial_robot_positions(scenario)
    arm = builder.AddSystem(ConstantVectorSource(np.concatenate([q0[ARM_SLICE], np.zeros(8)])))
    base = builder.AddSystem(ConstantVectorSource(np.asarray(twist, float)))
    grip = builder.AddSystem(ConstantVectorSource([gap]))
    builder.Connect(arm.get_output_port(), station.GetInputPort(PORT_ARM_DESIRED_STATE))
    builder.Connect(base.get_output_port(), station.GetInputPort(PORT_BASE_TWIST))
    builder.Connect(grip.get_output_port(), station.GetInputPort(PORT_GRIPPER_COMMAND))
    log = builder.AddSystem(VectorLogSink(26, publish_period=0.01))
    builder.Connect(station.GetOutputPort(PORT_ROBOT_STATE), log.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(duration)
    data = log.FindLog(simulator.get_context())
    return data.sample_times(), data.data(), q0


@pytest.fixture(scope="module")
def scenario():
    return load_scenario()


def test_ports_are_named_and_sim_only_ones_prefixed(scenario):
    inputs, outputs = _port_names(build_station(scenario))
    assert inputs == {PORT_ARM_DESIRED_STATE, PORT_BASE_TWIST, PORT_GRIPPER_COMMAND}
    assert PORT_ROBOT_STATE in outputs
    assert all(name.startswith(SIM_PREFIX) for name in outputs - {PORT_ROBOT_STATE,
                                                                  "skin.frames"})


def test_robot_holds_still_under_gravity(scenario):
    t, x, q0 = _drive(scenario, [0.0, 0.0], 1.0)
    q, v = x[:13], x[13:]
    assert np.max(np.abs(q[:, -1] - q0)) < 5e-3  # rad / m: initial sag only
    assert np.max(np.abs(q[:, -1] - q[:, len(t) // 2])) < 1e-4  # settled: no drift
    assert np.max(np.abs(v[:, -1])) < 1e-3


def test_base_follows_unicycle_without_sliding(scenario):
    v_cmd, w_cmd = 0.3, 0.5
    t, x, q0 = _drive(scenario, [v_cmd, w_cmd], 2.0)
    xdot, ydot, thdot = x[13], x[14], x[15]
    th = x[2]
    lateral = -xdot * np.sin(th) + ydot * np.cos(th)
    forward = xdot * np.cos(th) + ydot * np.sin(th)
    late = t > 0.5
    assert np.max(np.abs(lateral[late])) < 1e-3  # lateral slip below 1 mm/s
    np.testing.assert_allclose(forward[late], v_cmd, atol=0.01)
    np.testing.assert_allclose(thdot[late], w_cmd, atol=0.01)
    # The path is the unicycle's circle of radius v/ω about (0, v/ω).
    r = v_cmd / w_cmd
    radius = np.hypot(x[0], x[1] - r)
    np.testing.assert_allclose(radius[late], r, atol=5e-3)


def test_gripper_fingers_follow_the_gap_symmetrically(scenario):
    t, x, _ = _drive(scenario, [0.0, 0.0], 1.0, gap=0.02)
    left, right = x[11, -1], x[12, -1]
    assert left == pytest.approx(0.01, abs=1e-3)
    assert right == pytest.approx(left, abs=1e-4)


def test_command_mux_packs_set_points_in_actuator_order():
    from drake_skin.signals import ARM_JOINTS, BASE_JOINTS, FINGER_JOINTS
    from drake_skin.station.build import ActuatorCommandMux

    names = [*ARM_JOINTS[::-1], FINGER_JOINTS[0], *BASE_JOINTS]  # any actuator order
    mux = ActuatorCommandMux(names)
    context = mux.CreateDefaultContext()
    rng = np.random.default_rng(1)
    base, arm, gap = rng.normal(size=6), rng.normal(size=16), 0.05
    mux.base_input.FixValue(context, base)
    mux.arm_input.FixValue(context, arm)
    mux.gripper_input.FixValue(context, [gap])
    q = dict(zip([*BASE_JOINTS, *ARM_JOINTS, FINGER_JOINTS[0]],
                 [*base[:3], *arm[:8], 0.5 * gap], strict=True))
    v = dict(zip([*BASE_JOINTS, *ARM_JOINTS, FINGER_JOINTS[0]],
                 [*base[3:], *arm[8:], 0.0], strict=True))
    expected = [q[name] for name in names] + [v[name] for name in names]
    np.testing.assert_array_equal(mux.output.Eval(context), expected)
    assert mux.output.get_name() == "plant.desired_state"
    with pytest.raises(ConfigError):
        ActuatorCommandMux(["no_such_joint"])


@pytest.mark.parametrize("overrides, message", [
    ("{hand: {radius: -0.01}}", "hand.radius: must be a finite number > 0, got -0.01"),
    ("{hand: {damping: .nan}}", "hand.damping: must be a number, got nan"),
    ("{hand: {skin_stiffness: 0}}", "hand.skin_stiffness: must be a finite number > 0, got 0.0"),
    ("{hand: {park: [1, .nan, 0]}}", "hand.park[1]: must be a number, got nan"),
    ("{hand: {script: [{action: approach, segment: -3}]}}",
     "hand.script[0].segment: must be a whole number >= 0, got -3"),
    ("{hand: {script: [{action: approach, segment: 24, alpha: -0.1}]}}",
     "hand.script[0].alpha: must be a finite number in [0, 1], got -0.1"),
    ("{hand: {script: [{action: approach, segment: 24}, {action: press, force: -2}]}}",
     "hand.script[1].force: must be a finite number >= 0, got -2.0"),
    ("{hand: {script: [{action: advance, distance: .nan}]}}",
     "hand.script[0].distance: must be a number, got nan"),
])
def test_bad_hand_settings_fail_at_load_naming_the_field(overrides, message):
    assert_refused(overrides, message)


def test_a_hand_built_in_code_is_checked_by_the_same_rules():
    from drake_skin.station.config import HandConfig, HandStep, check_hand_script

    check_hand_script(HandConfig(script=[HandStep(action="tap", taps=[0.1])]))
    with pytest.raises(ConfigError, match=r"hand\.stiffness: must be a finite number > 0"):
        check_hand_script(HandConfig(stiffness=-1.0))
    with pytest.raises(ConfigError, match=r"hand\.script\[0\]\.lam: must be a finite number in"):
        check_hand_script(HandConfig(script=[HandStep(lam=2.0)]))
    with pytest.raises(ConfigError, match="needs 1 breaks for 2 taps"):  # the structure after
        check_hand_script(HandConfig(script=[HandStep(action="tap", taps=[0.1, 0.1])]))


def test_a_carried_box_rides_on_its_body_and_bad_carriers_are_refused():
    from pydrake.systems.framework import DiagramBuilder

    from drake_skin.station.build import add_robot_and_scene

    scenario = load_scenario("carry_and_guide")
    builder = DiagramBuilder()
    plant, _, robot = add_robot_and_scene(builder, scenario)
    box = plant.GetBodyByName("carried_box")
    palm = plant.GetBodyByName("gripper_palm", robot)
    context = plant.CreateDefaultContext()
    X_PB = palm.EvalPoseInWorld(context).inverse().multiply(box.EvalPoseInWorld(context))
    np.testing.assert_allclose(X_PB.translation(), [0.0, 0.0, 0.09], atol=1e-12)
    assert plant.num_positions() == len(initial_robot_positions(scenario)) + 3  # + the hand
    for change, message in (
            ("attached_to: palm", "obstacles\\[0\\] \\(carried_box\\): attached_to: the robot "
                                  "has no body 'palm'"),
            ("mass: 0", "obstacles\\[0\\] \\(carried_box\\): mass: a carried box needs a mass")):
        bad = load_scenario("carry_and_guide", overrides=(
            f"{{obstacles: [{{name: carried_box, attached_to: gripper_palm, mass: 0.3, "
            f"{change}}}]}}"))
        with pytest.raises(ConfigError, match=message):
            add_robot_and_scene(DiagramBuilder(), bad)
