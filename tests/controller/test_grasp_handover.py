"""Grasp and hand-over (paper 4.2): the dialogue's logic, the gripper, and one full run."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator

from drake_skin.controller.autonomy.config import HandoverConfig
from drake_skin.controller.autonomy.handover import (
    CLOSING,
    GRASPED,
    IDLE,
    LISTENING,
    RELEASING,
    WRIGGLING,
    HandoverBehaviour,
    HandoverMachine,
    wriggle_profile,
)
from drake_skin.controller.behaviours import GripperBehaviour
from drake_skin.controller.modes import BehaviourCommand, BehaviourCommands
from drake_skin.controller.stage import StageSystem
from drake_skin.run.builder import build_diagram
from drake_skin.scenario import Scenario, load_layout, load_scenario
from drake_skin.signals import NUM_ROBOT_DOFS, SkinContacts

DT = 1e-3
CLOSE = BehaviourCommands((BehaviourCommand(1, "gripper_close", 0.1, "alphabet:grasp"),))


@pytest.fixture(scope="module")
def layout():
    return load_layout(Scenario())


def test_wriggle_profile_is_left_right_left_right_in_one_second():
    A, f, T = 0.08, 2.0, 1.0
    t = np.arange(0.0, T + 1e-9, 1e-4)
    q, v = np.array([wriggle_profile(x, A, f, T) for x in t]).T
    np.testing.assert_allclose(np.gradient(q, t), v, atol=2e-3)  # v is q's derivative
    extremes = [x for x in (0.125, 0.375, 0.625, 0.875)]
    np.testing.assert_allclose([wriggle_profile(x, A, f, T)[0] for x in extremes],
                               [A, -A, A, -A], atol=1e-12)
    assert abs(q).max() == pytest.approx(A, rel=1e-6)
    assert v[0] == 0.0 and abs(v[-1]) < 1e-9 and abs(q[-1]) < 1e-12  # smooth start and end
    assert wriggle_profile(-0.1, A, f, T) == (0.0, 0.0) == wriggle_profile(1.1, A, f, T)


class Dialogue:
    """Drives a HandoverMachine with synthetic pad pressures and a still robot."""

    def __init__(self, layout, **config):
        self.machine = HandoverMachine(HandoverConfig(enabled=True, **config), layout)
        self.state = self.machine.initial_state()
        self.n, self.t = layout.num_segments, 0.0
        self.behaviours = BehaviourCommands()
        self.left, self.right = self.machine.left, self.machine.right

    def step(self, p_left, p_right, seconds=DT, finger_rate=0.0):
        x = np.zeros(2 * NUM_ROBOT_DOFS)
        x[NUM_ROBOT_DOFS + 11] = x[NUM_ROBOT_DOFS + 12] = finger_rate / 2
        velocities = []
        for _ in range(max(1, round(seconds / DT))):
            c = SkinContacts.zeros(self.n)
            c.stale[:] = False
            for i, p in ((self.left, p_left(self.t) if callable(p_left) else p_left),
                         (self.right, p_right(self.t) if callable(p_right) else p_right)):
                c.active[i], c.pressure[i] = p > 0.25, p
            self.machine.advance(self.state, self.t, c, self.behaviours, x)
            velocities.append(self.state.velocity.copy())
            self.t += DT
        return np.array(velocities)

    def kinds(self):
        return [e.kind for e in self.state.events]

    def grasp(self):
        self.step(0, 0, 0.1)
        assert self.state.stage == IDLE
        self.behaviours = CLOSE
        self.step(0, 0, 0.2, finger_rate=-0.1)  # closing, nothing between the pads yet
        assert self.state.stage == CLOSING
        self.step(13, 14, 0.2, finger_rate=-0.1)  # touching, still squeezing
        assert self.state.stage == CLOSING
        self.step(13, 14, 0.45)  # at rest: grasped after settle (0.3 s) + the filter
        assert self.state.stage in (GRASPED, WRIGGLING)


def test_the_dialogue_grasp_wriggle_listen_release(layout):
    d = Dialogue(layout)
    d.grasp()
    v = d.step(13, 14, 0.2 + 1.0)  # ready delay, then the robot's wriggle
    q7 = np.cumsum(v[:, 6]) * DT
    assert d.state.stage == WRIGGLING or d.state.stage == LISTENING
    assert q7.max() == pytest.approx(0.08, abs=0.002) and q7.min() == pytest.approx(-0.08,
                                                                                    abs=0.002)
    assert not np.delete(v, 6, axis=1).any()  # only the wrist roll moves
    d.step(13, 14, 0.35)  # quiet: the baseline (-1 N)
    assert d.state.stage == LISTENING and d.state.baseline == pytest.approx(-1.0, abs=0.05)

    def push(sign):  # the user's wriggle: +-8 N on the pad load difference, 4 Hz
        return lambda t: 13.5 + sign * 4.0 * np.sign(math.sin(2 * math.pi * 2.0 * (t - t0)))

    t0 = d.t
    d.step(push(+1), push(-1), 0.9)
    assert d.kinds()[-3:] == ["load", "user_wriggle", "gripper_open"]
    assert [e.detail.split()[0] for e in d.state.events if e.kind == "load"] == [
        "left", "right", "left", "right"]
    assert d.state.stage == RELEASING
    assert [(c.seq, c.name) for c in d.state.commands] == [(1, "gripper_open")]
    d.step(0, 0, 0.2)
    assert d.kinds()[-1] == "released" and d.state.stage == IDLE


@pytest.mark.parametrize("pattern, why", [
    (lambda t: 1.5 * math.sin(2 * math.pi * 33.0 * t), "chatter within the threshold"),
    (lambda t: 8.0 * np.sign(math.sin(2 * math.pi * 0.6 * t)), "alternations too slow"),
    (lambda t: 8.0 * (math.sin(2 * math.pi * 2.0 * t) > 0), "one pad only"),
])
def test_no_release_without_a_user_wriggle(layout, pattern, why):
    d = Dialogue(layout)
    d.grasp()
    d.step(13, 13, 1.6)
    assert d.state.stage == LISTENING
    d.step(lambda t: 13 + pattern(t) / 2, lambda t: 13 - pattern(t) / 2, 2.5)
    assert d.state.stage == LISTENING, why
    assert "gripper_open" not in d.kinds()


def test_an_outside_gripper_open_aborts_the_dialogue(layout):
    d = Dialogue(layout)
    d.grasp()
    d.behaviours = BehaviourCommands((*CLOSE.commands, BehaviourCommand(
        2, "gripper_open", d.t, "command")))
    d.step(13, 13, 0.01)
    assert d.state.stage == IDLE and d.kinds()[-1] == "aborted"


def test_handover_stage_runs_the_machine_with_outputs_from_state_only(layout):
    config = HandoverConfig(enabled=True)
    system = StageSystem(HandoverBehaviour(config, layout))
    assert [system.get_input_port(i).get_name() for i in range(system.num_input_ports())] == [
        "skin.contacts", "behaviour.command", "robot.state_measured"]
    assert [system.get_output_port(i).get_name() for i in range(system.num_output_ports())] == [
        "handover.velocity", "handover.command", "handover.events", "handover.status"]
    assert not any(system.HasDirectFeedthrough(i, o) for i in range(system.num_input_ports())
                   for o in range(system.num_output_ports()))
    context = system.CreateDefaultContext()
    machine = HandoverMachine(config, layout)
    contacts = SkinContacts.zeros(layout.num_segments)
    contacts.stale[:] = False
    for i, p in ((machine.left, 13.0), (machine.right, 14.0)):
        contacts.active[i], contacts.pressure[i] = True, p
    x = np.zeros(2 * NUM_ROBOT_DOFS)
    system.GetInputPort("skin.contacts").FixValue(context, AbstractValue.Make(contacts))
    system.GetInputPort("behaviour.command").FixValue(context, AbstractValue.Make(CLOSE))
    system.GetInputPort("robot.state_measured").FixValue(context, x)
    simulator = Simulator(system, context)
    simulator.AdvanceTo(0.8)  # ticks at 0, 1 ms, ..., 0.799 s: grasped, then wriggling
    expected = machine.initial_state()
    for k in range(800):
        machine.advance(expected, k * DT, contacts, CLOSE, x)
    state = system.state_of(context)
    handover = state["handover"]
    assert handover.stage == expected.stage == WRIGGLING
    assert [(e.kind, e.detail) for e in handover.events] == [
        (e.kind, e.detail) for e in expected.events]
    assert [e.kind for e in handover.events] == ["grasped", "ready_wriggle"]
    np.testing.assert_allclose(handover.velocity, expected.velocity, rtol=1e-9, atol=1e-12)
    assert np.abs(handover.velocity).max() > 0.01
    np.testing.assert_array_equal(system.GetOutputPort("handover.velocity").Eval(context),
                                  handover.velocity)
    np.testing.assert_array_equal(state["status"], [WRIGGLING, 0])
    np.testing.assert_array_equal(system.GetOutputPort("handover.status").Eval(context),
                                  [WRIGGLING, 0])
    assert system.GetOutputPort("handover.events").Eval(context) == handover.events
    assert system.GetOutputPort("handover.command").Eval(context).commands == ()


def test_gripper_behaviour_acts_on_each_source_once():
    gripper = StageSystem(GripperBehaviour(open_gap=0.09))
    context = gripper.CreateDefaultContext()

    def tick(modes, handover):
        gripper.GetInputPort("behaviour.command").FixValue(
            context, AbstractValue.Make(BehaviourCommands(modes)))
        gripper.GetInputPort("handover.command").FixValue(
            context, AbstractValue.Make(BehaviourCommands(handover)))
        update = gripper.EvalUniquePeriodicDiscreteUpdate(context)
        context.SetDiscreteState(update.get_vector(0).get_value())
        return gripper.GetOutputPort("gripper.request").Eval(context)[0]

    close = (BehaviourCommand(1, "gripper_close", 0.0, "alphabet:grasp"),)
    opened = (BehaviourCommand(1, "gripper_open", 1.0, "handover"),)
    assert tick((), ()) == 0.09
    assert tick(close, ()) == 0.0
    assert tick(close, ()) == 0.0  # acted on once, held
    assert tick(close, opened) == 0.09  # the hand-over's seq 1 is its own
    assert tick(close, opened) == 0.09


@pytest.mark.slow
def test_grasp_and_hand_over_in_one_scenario():
    scenario = load_scenario("grasp_handover")
    built = build_diagram(scenario)
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    plant = built.plant
    bar = plant.GetBodyByName("bar")
    plant_context = plant.GetMyContextFromRoot(context)
    rows = []
    for t in np.arange(0.01, scenario.duration + 1e-9, 0.01):
        simulator.AdvanceTo(t)
        x = built.diagram.GetOutputPort("robot.state_measured").Eval(context)
        rows.append((t, x[11] + x[12], x[9], *plant.EvalBodyPoseInWorld(
            plant_context, bar).translation()))
    rows = np.array(rows)
    t, gap, q7, bar_z = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 5]
    modes_log = built.diagram.GetOutputPort("modes.events").Eval(context)
    log = built.diagram.GetOutputPort("handover.events").Eval(context)

    def when(kind, events=log, detail=""):
        return next(e.time for e in events if e.kind == kind and detail in e.detail)

    steps = {
        "taps recognized, gripper_close": when("behaviour", modes_log, "gripper_close"),
        "grasped": when("grasped"),
        "robot wriggles": when("ready_wriggle"),
        "listening": when("listening"),
        "user wriggle recognized": when("user_wriggle"),
        "gripper_open": when("gripper_open"),
        "released": when("released"),
    }
    times = list(steps.values())
    assert times == sorted(times) and len(set(times[:4])) == 4
    # Measured: 1.88, 3.07, 3.17, 4.37, 5.38, 5.38, 5.70 s.
    assert 1.7 < steps["taps recognized, gripper_close"] < 2.0  # last tap + 0.9 s quiet
    assert steps["robot wriggles"] - steps["grasped"] == pytest.approx(0.1, abs=0.002)
    assert steps["listening"] - steps["robot wriggles"] == pytest.approx(1.2, abs=0.01)
    assert steps["released"] - steps["gripper_open"] < 0.5
    # The gripper closed on the bar (3 cm, minus the contact's give) and opened again.
    k_grasp = int(np.searchsorted(t, steps["grasped"]))
    assert 0.024 < gap[k_grasp] < 0.030
    assert gap[-1] > 0.05 and gap[int(np.searchsorted(t, steps["gripper_open"]))] < 0.03
    # The robot's wriggle: left-right-left-right in one second, +-0.08 rad.
    wriggling = (t >= steps["robot wriggles"]) & (t <= steps["robot wriggles"] + 1.0)
    assert q7[wriggling].max() == pytest.approx(0.08, abs=0.01)
    assert q7[wriggling].min() == pytest.approx(-0.08, abs=0.01)
    signs = np.sign(q7[wriggling][np.abs(q7[wriggling]) > 0.05])
    assert list(signs[np.flatnonzero(np.diff(signs) != 0)]) + [signs[-1]] == [1, -1, 1, -1]
    assert abs(q7[-1]) < 0.005
    # The user's wriggle: four alternating loads within one second.
    loads = [e for e in log if e.kind == "load"]
    assert len(loads) == 4 and loads[-1].time - loads[0].time < 1.0
    assert [e.detail.split()[0] for e in loads] in (["left", "right"] * 2, ["right", "left"] * 2)
    # The bar stayed on its pedestal (top at 0.40 m) and was never dropped.
    assert np.abs(bar_z - 0.415).max() < 0.01


@pytest.mark.parametrize("config, fld", [
    ({"left_pad": 99}, "left_pad"), ({"wriggle": {"joint": "wrist"}}, "wriggle.joint"),
    ({"window": 0.0}, "window"), ({"alternations": 1}, "alternations")])
def test_bad_handover_configs_raise(layout, config, fld):
    from drake_skin.controller.autonomy.config import Wriggle
    from drake_skin.errors import ConfigError

    if "wriggle" in config:
        config = {"wriggle": Wriggle(**config["wriggle"])}
    with pytest.raises(ConfigError, match=fld):
        HandoverMachine(HandoverConfig(**config), layout)
