"""The mode manager: modes from the alphabet, commands and phases; the motion hold-back."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from drake_skin.controller.config import (
    ModeAssignment,
    ModeManagerConfig,
    PhaseConfig,
    load_mode_config,
)
from drake_skin.controller.modes import (
    EVENT_BEHAVIOUR,
    EVENT_COMMAND_REJECTED,
    EVENT_MODE,
    EVENT_OVERFLOW,
    EVENT_PHASE,
    EVENT_REJECTED,
    EVENT_SYMBOL,
    BehaviourCommands,
    ModeMachine,
    ModeManager,
    SetMode,
    events_to_dicts,
    hold_back,
    resolve_phase_starts,
)
from drake_skin.controller.stage import StageSystem
from drake_skin.errors import ConfigError
from drake_skin.signals import Mode, SkinContacts
from drake_skin.skin.layout import SkinLayout

DT = 1e-3
QUIET = 0.9
LINKS = ("platform", "platform", "arm_link1", "arm_link2", "finger_left", "finger_right")
IDS = (10, 11, 12, 13, 14, 15)  # ids differ from layout indices on purpose
LEFT, RIGHT = 14, 15  # pad segment ids


def make_layout(links=LINKS, ids=IDS) -> SkinLayout:
    n = len(links)
    return SkinLayout(ids=np.asarray(ids), can_ids=np.asarray(ids) + 0x100, links=tuple(links),
                      geometry_names=tuple(f"skin_{i}" for i in ids),
                      corners=np.zeros((n, 4, 3)), normals=np.tile([0.0, 0.0, 1.0], (n, 4, 1)),
                      bulge=np.zeros((n, 2)), voltages=np.zeros((n, 4, 2)),
                      k_press=np.ones(n), tare=np.zeros(n), source="<test layout>")


def contacts_at(t, presses, layout) -> SkinContacts:
    """Contacts at time t for presses [(segment id, t_press, t_release), ...]."""
    c = SkinContacts.zeros(layout.num_segments)
    c.stale[:] = False
    c.stamp[:] = t
    for seg_id, a, b in presses:
        if a - 1e-9 <= t < b - 1e-9:
            i = layout.index_of_id(seg_id)
            c.active[i] = True
            c.pressure[i] = 2.0
            c.normal[i] = [0.0, 0.0, 1.0]
            c.point[i] = [0.01, 0.02, 0.0]
            c.force[i] = [0.0, 0.0, -2.0]
    return c


def taps(seg_ids, *, start=0.1, pulse=0.1, gap=0.15):
    out, t = [], start
    for seg in seg_ids:
        out.append((seg, t, t + pulse))
        t += pulse + gap
    return out


def run_machine(machine, presses, duration, commands=None, probe=None):
    """Step the pure machine; ``commands``: {tick: port value}; ``probe(t, state)``."""
    state = machine.initial_state()
    value = None
    for k in range(int(round(duration / DT)) + 1):
        t = k * DT
        if commands and k in commands:
            value = commands[k]
        machine.advance(state, t, contacts_at(t, presses, machine.layout), value)
        if probe:
            probe(t, state)
    return state


def mode_of(machine, state, seg_id):
    return Mode(state.modes[machine.layout.index_of_id(seg_id)])


# --------------------------------------------------------------------------- pure machine


def test_initial_modes_push_everywhere_but_the_pads():
    machine = ModeMachine(make_layout())
    state = machine.initial_state()
    assert [Mode(m) for m in state.modes] == [Mode.PUSH] * 4 + [Mode.OFF] * 2
    assert state.phase == -1 and state.events == ()


@pytest.mark.parametrize("gap, before, after", [(0.15, Mode.PULL, Mode.PUSH),
                                                (0.6, Mode.PUSH, Mode.PULL)])
def test_double_taps_set_the_mode_of_the_tapped_segment_only(gap, before, after):
    config = ModeManagerConfig(initial=ModeAssignment(default=before.name))
    machine = ModeMachine(make_layout(), config)
    presses = taps([12, 12], gap=gap)
    last_release = presses[-1][2]
    seen = {}
    state = run_machine(machine, presses, 2.5,
                        probe=lambda t, s: seen.setdefault(Mode(s.modes[2]), t))
    assert mode_of(machine, state, 12) == after
    assert [mode_of(machine, state, i) for i in (10, 11, 13, 14, 15)] == [before] * 5
    assert seen[after] == pytest.approx(last_release + QUIET + DT, abs=1e-6)
    kinds = [(e.kind, e.segments) for e in state.events]
    assert kinds == [(EVENT_SYMBOL, (12,)), (EVENT_MODE, (12,))]
    assert state.events[1].detail == f"{before.name} -> {after.name} (alphabet:" + (
        "double_tap_short)" if after == Mode.PUSH else "double_tap_long)")


def test_grasp_pattern_sets_grasp_on_the_pads_and_closes_the_gripper():
    machine = ModeMachine(make_layout())
    state = run_machine(machine, taps([LEFT, RIGHT, LEFT, RIGHT]), 2.5)
    assert mode_of(machine, state, LEFT) == mode_of(machine, state, RIGHT) == Mode.GRASP
    assert [mode_of(machine, state, i) for i in (10, 11, 12, 13)] == [Mode.PUSH] * 4
    [command] = state.behaviours
    assert (command.seq, command.name, command.source, command.segments) == (
        1, "gripper_close", "alphabet:grasp", (LEFT, RIGHT))
    kinds = [e.kind for e in state.events]
    assert kinds == [EVENT_SYMBOL, EVENT_MODE, EVENT_BEHAVIOUR]
    assert state.events[1].segments == (LEFT, RIGHT)
    assert state.events[1].detail == "OFF -> GRASP (alphabet:grasp)"


@pytest.mark.parametrize("presses", [
    taps([LEFT, LEFT, RIGHT, RIGHT]),  # wrong order
    taps([LEFT, RIGHT, LEFT, RIGHT], pulse=0.15, gap=0.25),  # too slow
    taps([LEFT, RIGHT, 12, LEFT, RIGHT], gap=0.1),  # third segment in between
    taps([12, 12], gap=0.35),  # break between the windows
    taps([12, 12], pulse=0.3),  # presses too long
], ids=["wrong order", "too slow", "third segment", "gap break", "long presses"])
def test_near_misses_change_no_mode(presses):
    machine = ModeMachine(make_layout())
    state = run_machine(machine, presses, 3.0)
    assert [Mode(m) for m in state.modes] == [Mode.PUSH] * 4 + [Mode.OFF] * 2
    assert state.behaviours == ()
    assert all(e.kind == EVENT_REJECTED for e in state.events)


def test_hold_back_passes_a_sustained_press_after_the_pulse_length_and_never_a_tap():
    machine = ModeMachine(make_layout())
    presses = [(13, 0.1, 1.0)] + taps([12, 12], gap=0.15)  # a push and a double tap
    passed = {12: [], 13: []}

    def probe(t, state):
        for seg in passed:
            i = machine.layout.index_of_id(seg)
            if state.motion.active[i]:
                passed[seg].append(round(t, 6))
                assert state.motion.pressure[i] == 2.0
                np.testing.assert_array_equal(state.motion.point[i], [0.01, 0.02, 0.0])
            else:
                assert state.motion.pressure[i] == 0.0
                assert not state.motion.force[i].any()

    run_machine(machine, presses, 1.5, probe=probe)
    assert passed[12] == []
    assert passed[13][0] == pytest.approx(0.1 + 0.25 + DT)
    assert passed[13][-1] == pytest.approx(1.0 - DT)
    assert len(passed[13]) == round((1.0 - 0.351) / DT)  # continuous until release


def test_obstacle_mode_contacts_are_not_held_back():
    config = ModeManagerConfig(initial=ModeAssignment(default="PUSH",
                                                      links={"platform": "OBSTACLE"}))
    machine = ModeMachine(make_layout(), config)
    first = {}
    run_machine(machine, [(10, 0.1, 0.2), (12, 0.1, 0.2)], 0.3,
                probe=lambda t, s: [first.setdefault(i, t) for i in np.flatnonzero(
                    s.motion.active)])
    assert first == {0: pytest.approx(0.1)}  # the platform segment at once, the arm never


def test_hold_back_blanks_only_held_segments():
    c = contacts_at(0.5, [(10, 0.0, 1.0), (12, 0.0, 1.0)], make_layout())
    c.stale[5] = True
    out = hold_back(c, np.array([True, False, False, False, False, False]))
    assert out.active.tolist() == [True, False, False, False, False, False]
    assert out.pressure.tolist() == [2.0, 0, 0, 0, 0, 0]
    assert out.stale[5] and not c.active[1]
    assert c.active[2], "the input is not modified"


def test_commands_set_modes_once_and_log_them():
    machine = ModeMachine(make_layout())
    commands = {
        10: [SetMode(Mode.PULL, link="arm_link1")],
        20: [SetMode("obstacle", segments=[10, 11]), ("gripper_close",)],
        30: [SetMode(Mode.EXPLORE, link="gripper_pads")],
    }
    # The value stays fixed after tick 30 and a double tap later resets segment 12.
    state = run_machine(machine, taps([12, 12], start=0.1), 2.0, commands=commands)
    assert [Mode(m).name for m in state.modes] == [
        "OBSTACLE", "OBSTACLE", "PUSH", "PUSH", "EXPLORE", "EXPLORE"]
    details = [(round(e.time, 6), e.kind, e.segments, e.detail) for e in state.events]
    assert details[:4] == [
        (0.01, "command", (12,), "set_mode PULL link arm_link1"),
        (0.01, "mode", (12,), "PUSH -> PULL (command)"),
        (0.02, "command", (10, 11), "set_mode OBSTACLE segments [10, 11]"),
        (0.02, "mode", (10, 11), "PUSH -> OBSTACLE (command)"),
    ]
    assert [c.name for c in state.behaviours] == ["gripper_close"]
    assert details[-1][1:] == ("mode", (12,), "PULL -> PUSH (alphabet:double_tap_short)")


def test_an_equal_command_value_applies_once_and_again_after_an_empty_one():
    machine = ModeMachine(make_layout())
    close = [("gripper_close",)]
    state = run_machine(machine, [], 0.01, commands={0: close, 3: list(close), 5: [], 7: close})
    assert [c.seq for c in state.behaviours] == [1, 2]
    assert BehaviourCommands(state.behaviours).since(1)[0].time == pytest.approx(0.007)


@pytest.mark.parametrize("command, why", [
    (SetMode(Mode.PULL, segments=[99]), "no segment with id 99"),
    (SetMode(Mode.PULL, link="elbow"), "'elbow' is neither"),
    (("dance",), "not a SetMode"),
    (42, "not a SetMode"),
])
def test_bad_commands_are_logged_not_raised(command, why):
    machine = ModeMachine(make_layout())
    state = run_machine(machine, [], 0.002, commands={1: [command]})
    [event] = state.events
    assert event.kind == EVENT_COMMAND_REJECTED and why in event.detail
    assert [Mode(m) for m in state.modes] == [Mode.PUSH] * 4 + [Mode.OFF] * 2


def test_set_mode_validates_its_arguments():
    assert SetMode("pull", segments="all").mode == Mode.PULL
    assert SetMode(2, segments=np.array([10, 11])).segments == (10, 11)
    with pytest.raises(ValueError):
        SetMode(Mode.PULL)
    with pytest.raises(ValueError):
        SetMode("fly", link="all")


PHASES_YAML = """
phases:
  - name: drive
    start: 0.0
    duration: 0.5
    motion: drive_to_table
    modes: {default: PUSH, links: {platform: OBSTACLE}}
  - name: work
    duration: 0.5
    modes: {default: PULL, segments: {"12": EXPLORE}}
  - name: rest
    start: 1.5
    duration: 0.2
    modes: {links: {gripper_pads: OFF}}
"""


def test_phases_switch_modes_at_their_times():
    config = load_mode_config(data=PHASES_YAML)
    machine = ModeMachine(make_layout(), config)
    np.testing.assert_allclose(machine.phase_starts, [0.0, 0.5, 1.5])
    assert machine.phase_end == pytest.approx(1.7)
    log = {}
    state = run_machine(machine, [], 2.0,
                        probe=lambda t, s: log.setdefault((s.phase, tuple(s.modes)), t))
    names = {key: [Mode(m).name for m in key[1]] for key in log}
    timeline = [(round(t, 6), key[0], names[key]) for key, t in sorted(log.items(),
                                                                       key=lambda kv: kv[1])]
    assert timeline == [
        (0.0, 0, ["OBSTACLE", "OBSTACLE", "PUSH", "PUSH", "PUSH", "PUSH"]),
        (0.5, 1, ["PULL", "PULL", "EXPLORE", "PULL", "PULL", "PULL"]),
        (1.5, 2, ["PULL", "PULL", "EXPLORE", "PULL", "OFF", "OFF"]),
        (1.7, -1, ["PULL", "PULL", "EXPLORE", "PULL", "OFF", "OFF"]),
    ]
    phase_events = [(round(e.time, 6), e.detail) for e in state.events if e.kind == EVENT_PHASE]
    assert phase_events == [(0.0, "0 drive, motion drive_to_table"), (0.5, "1 work"),
                            (1.5, "2 rest"), (1.7, "end of 2 rest")]


def test_phase_zero_is_entered_in_the_initial_state():
    config = ModeManagerConfig(phases=[PhaseConfig(name="p", modes=ModeAssignment("PULL"))])
    state = ModeMachine(make_layout(), config).initial_state()
    assert state.phase == 0 and set(state.modes.tolist()) == {int(Mode.PULL)}
    assert [e.kind for e in state.events] == [EVENT_PHASE, EVENT_MODE, EVENT_MODE]


@pytest.mark.parametrize("phases, field", [
    ([PhaseConfig(name="a"), PhaseConfig(name="b")], "start"),
    ([PhaseConfig(name="a", start=1.0), PhaseConfig(name="b", start=0.5)], "start"),
    ([PhaseConfig(name="a", duration=-1.0)], "duration"),
])
def test_bad_phase_timelines_raise(phases, field):
    with pytest.raises(ConfigError) as info:
        resolve_phase_starts(phases, where="task.yaml")
    assert info.value.field == field and info.value.where == "task.yaml"


@pytest.mark.parametrize("config, field", [
    (ModeManagerConfig(initial=ModeAssignment(links={"elbow": "PUSH"})), "links.elbow"),
    (ModeManagerConfig(initial=ModeAssignment(segments={"99": "PUSH"})), "segments.99"),
    (ModeManagerConfig(initial=ModeAssignment(default="SLEEP")), "default"),
    (ModeManagerConfig(immediate_modes=["FAST"]), "immediate_modes"),
    (ModeManagerConfig(period=0.0), "period"),
])
def test_bad_mode_configs_raise(config, field):
    with pytest.raises(ConfigError) as info:
        ModeMachine(make_layout(), config, where="scenario.yaml")
    assert info.value.field == field and "scenario.yaml" in str(info.value)


def test_a_bare_off_in_yaml_means_off_and_on_is_an_error():
    config = load_mode_config(data="{initial: {default: PUSH, links: {platform: OFF}}}")
    state = ModeMachine(make_layout(), config).initial_state()
    assert [Mode(m) for m in state.modes] == [Mode.OFF] * 2 + [Mode.PUSH] * 4
    with pytest.raises(ConfigError, match="true/ON is not a mode"):
        ModeMachine(make_layout(), load_mode_config(data="{initial: {default: ON}}"))


def test_load_mode_config_rejects_unknown_fields():
    with pytest.raises(ConfigError, match="unknown"):
        load_mode_config(data="{phases: [], colour: red}")


def test_event_log_is_capped():
    machine = ModeMachine(make_layout(), ModeManagerConfig(max_events=3))
    value = [SetMode(Mode.PULL, segments="all")]
    state = run_machine(machine, [], 0.01, commands={1: value})
    assert [e.kind for e in state.events] == ["command", "mode", EVENT_OVERFLOW]


# --------------------------------------------------------------------------- the LeafSystem


class ScriptedContacts(LeafSystem):
    """Test source: skin.contacts from a press script, as a function of time."""

    def __init__(self, layout, presses):
        super().__init__()
        self._layout, self._presses = layout, presses
        self.DeclareAbstractOutputPort(
            "skin.contacts", lambda: AbstractValue.Make(SkinContacts.zeros(layout.num_segments)),
            self._calc, prerequisites_of_calc={self.time_ticket()})

    def _calc(self, context, output):
        output.set_value(contacts_at(context.get_time(), self._presses, self._layout))


def build(presses, config=None, layout=None):
    layout = layout or make_layout()
    builder = DiagramBuilder()
    source = builder.AddSystem(ScriptedContacts(layout, presses))
    manager = builder.AddSystem(StageSystem(ModeManager(layout, config)))
    builder.Connect(source.get_output_port(), manager.GetInputPort("skin.contacts"))
    builder.ExportInput(manager.GetInputPort("modes.command"), "modes.command")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    return diagram, manager, simulator


def mode_state(manager, context):
    """The manager's ModeState in a context (the manager's or the root's)."""
    return manager.state_of(context)["mode_state"]


def events_of(manager, context):
    """The ``modes.events`` output as dicts (``context``: the manager's or the root's)."""
    try:
        manager.ValidateContext(context)
    except RuntimeError:
        context = manager.GetMyContextFromRoot(context)
    return events_to_dicts(manager.GetOutputPort("modes.events").Eval(context))


def test_system_ports_and_no_direct_feedthrough():
    manager = StageSystem(ModeManager(make_layout()))
    names = {manager.get_output_port(i).get_name() for i in range(manager.num_output_ports())}
    assert names == {"skin.modes", "skin.motion_contacts", "behaviour.command",
                     "modes.events", "modes.phase", "modes.motion"}
    assert {manager.get_input_port(i).get_name() for i in range(manager.num_input_ports())} == {
        "skin.contacts", "modes.command"}
    assert not manager.HasAnyDirectFeedthrough()


def test_system_grasp_with_unconnected_command_port():
    diagram, manager, simulator = build(taps([LEFT, RIGHT, LEFT, RIGHT]))
    simulator.AdvanceTo(2.0)
    context = manager.GetMyContextFromRoot(simulator.get_context())
    np.testing.assert_array_equal(manager.GetOutputPort("skin.modes").Eval(context),
                                  [1, 1, 1, 1, int(Mode.GRASP), int(Mode.GRASP)])
    behaviour = manager.GetOutputPort("behaviour.command").Eval(context)
    assert behaviour.latest.name == "gripper_close" and behaviour.latest.seq == 1
    events = events_of(manager, simulator.get_context())
    assert [(e["kind"], e["segments"]) for e in events] == [
        ("symbol", [LEFT, RIGHT]), ("mode", [LEFT, RIGHT]), ("behaviour", [LEFT, RIGHT])]
    assert events[0]["time"] == pytest.approx(0.1 + 4 * 0.1 + 3 * 0.15 + QUIET + DT, abs=1e-6)
    assert manager.GetOutputPort("modes.events").Eval(context)[0].kind == EVENT_SYMBOL


def test_system_commands_phases_and_hold_back():
    config = load_mode_config(data=PHASES_YAML)
    diagram, manager, simulator = build([(13, 0.6, 1.2)], config)
    root = simulator.get_context()
    diagram.get_input_port(0).FixValue(root, [SetMode(Mode.OFF, segments=[11])])
    context = manager.GetMyContextFromRoot(root)
    simulator.AdvanceTo(0.1)
    assert manager.GetOutputPort("modes.phase").Eval(context)[0] == 0
    assert manager.GetOutputPort("modes.motion").Eval(context) == "drive_to_table"
    assert manager.GetOutputPort("skin.modes").Eval(context).tolist() == [3, 0, 1, 1, 1, 1]
    simulator.AdvanceTo(0.7)  # phase "work"; segment 13 pressed for 0.1 s: held back
    assert manager.GetOutputPort("modes.phase").Eval(context)[0] == 1
    assert manager.GetOutputPort("modes.motion").Eval(context) == ""
    assert not manager.GetOutputPort("skin.motion_contacts").Eval(context).active.any()
    simulator.AdvanceTo(0.9)  # pressed 0.3 s: passed
    motion = manager.GetOutputPort("skin.motion_contacts").Eval(context)
    assert motion.active.tolist() == [False, False, False, True, False, False]
    assert motion.pressure[3] == 2.0
    events = [(round(e["time"], 6), e["kind"], e["segments"], e["detail"])
              for e in events_of(manager, context)]
    assert events == [
        (0.0, "phase", [], "0 drive, motion drive_to_table"),
        (0.0, "mode", [10, 11], "PUSH -> OBSTACLE (phase:drive)"),
        (0.0, "mode", [14, 15], "OFF -> PUSH (phase:drive)"),
        (0.0, "command", [11], "set_mode OFF segments [11]"),
        (0.0, "mode", [11], "OBSTACLE -> OFF (command)"),
        (0.5, "phase", [], "1 work"),
        (0.5, "mode", [10], "OBSTACLE -> PULL (phase:work)"),
        (0.5, "mode", [11], "OFF -> PULL (phase:work)"),
        (0.5, "mode", [12], "PUSH -> EXPLORE (phase:work)"),
        (0.5, "mode", [13, 14, 15], "PUSH -> PULL (phase:work)"),
    ]


def test_bundled_45_segment_layout_double_tap_and_grasp():
    from drake_skin.skin.layout import load_skin_layout

    layout = load_skin_layout()
    machine = ModeMachine(layout)
    pads = [int(i) for i, link in zip(layout.ids, layout.links, strict=True)
            if link in ("finger_left", "finger_right")]
    left = int(layout.ids[layout.links.index("finger_left")])
    right = int(layout.ids[layout.links.index("finger_right")])
    platform = int(layout.ids[layout.links.index("platform")])
    presses = taps([left, right, left, right]) + taps([platform, platform], start=2.5, gap=0.6)
    state = run_machine(machine, presses, 4.5)
    modes = {int(i): Mode(m) for i, m in zip(layout.ids, state.modes, strict=True)}
    assert {modes[i] for i in pads} == {Mode.GRASP}
    assert modes[platform] == Mode.PULL
    assert sum(m == Mode.PUSH for m in modes.values()) == layout.num_segments - 3
    assert [c.name for c in state.behaviours] == ["gripper_close"]


# --------------------------------------------------------------------------- sharing, copies


def test_mode_state_is_shared_by_drake_copies_and_contexts_stay_independent():
    import copy

    diagram, manager, simulator = build(taps([12, 12], gap=0.6))  # long break: PULL
    root = simulator.get_context()
    state = mode_state(manager, manager.GetMyContextFromRoot(root))
    assert copy.deepcopy(state) is state and copy.copy(state) is state
    simulator.AdvanceTo(0.3)  # the first tap is in the open sequence
    clone = root.Clone()
    before = mode_state(manager, manager.GetMyContextFromRoot(clone))
    assert len(before.recognizer.sequence) == 1
    simulator.AdvanceTo(2.0)  # the original context goes on: the symbol is decided
    kinds = [e["kind"] for e in events_of(manager, root)]
    assert kinds == ["symbol", "mode"]
    # The clone's state is untouched (copy-on-write), and it goes on from there alike.
    assert mode_state(manager, manager.GetMyContextFromRoot(clone)) is before
    assert len(before.recognizer.sequence) == 1 and not before.events
    Simulator(diagram, clone).AdvanceTo(2.0)
    assert [e["kind"] for e in events_of(manager, clone)] == kinds
    assert events_of(manager, clone) == events_of(manager, root)


def test_motion_contacts_share_read_only_inputs_and_copy_writable_ones():
    layout = make_layout()
    machine = ModeMachine(layout, ModeManagerConfig(immediate_modes=["PUSH", "OFF"]))
    state = machine.initial_state()
    contacts = contacts_at(0.5, [(seg, 0.0, 1.0) for seg in IDS], layout)
    machine.advance(state, 0.5, contacts)
    assert state.motion is not contacts  # a caller's writable contacts are copied
    assert state.motion.active.all() and not state.motion.active.flags.writeable
    for array in contacts.__dict__.values():
        array.setflags(write=False)  # like the mapper's outputs
    machine.advance(state, 0.501, contacts)
    assert state.motion is contacts  # nothing held back: shared, not copied
    contacts = contacts_at(0.502, [(10, 0.0, 1.0)], layout)
    for array in contacts.__dict__.values():
        array.setflags(write=False)
    machine.advance(state, 0.502, contacts)
    assert state.motion is not contacts and state.motion.active.tolist() == [
        True, False, False, False, False, False]


def test_a_quiet_tick_gives_the_full_update_s_result():
    # All pressed past the hold-back: the machine's quiet path (no recognizer
    # update) gives what the full path gives.
    layout = make_layout()
    machine = ModeMachine(layout)
    presses = [(seg, 0.0, 10.0) for seg in IDS]
    state = machine.initial_state()
    for k in range(400):
        machine.advance(state, k * DT, contacts_at(k * DT, presses, layout))
    contacts = contacts_at(0.4, presses, layout)
    assert machine.quiet(state, 0.4, contacts)
    fast = machine.step(state, 0.4, contacts)
    full = state.copy()
    full.passed = None  # not quiet: the full path
    machine.advance(full, 0.4, contacts)
    assert fast.passed.tolist() == full.passed.tolist() and fast.all_passed == full.all_passed
    for name, array in fast.motion.__dict__.items():
        np.testing.assert_array_equal(array, getattr(full.motion, name))
    assert fast.events == full.events and fast.modes.tolist() == full.modes.tolist()
    # A press released, a command, or a phase start is not quiet.
    assert not machine.quiet(state, 0.4, contacts_at(0.4, presses[1:], layout))
    assert not machine.quiet(state, 0.4, contacts, [SetMode(Mode.PULL, segments="all")])


@settings(max_examples=25, deadline=None, derandomize=True, database=None)
@given(st.lists(st.tuples(st.sampled_from(IDS), st.integers(0, 1200), st.integers(5, 700)),
                max_size=6))
def test_quiet_ticks_change_nothing_the_full_path_would(presses):
    """A machine that takes its quiet path and one that never does agree at every
    tick on modes, events, behaviours and motion contacts: taps, chatter, young
    and sustained presses (in ms) on the segments of several links."""
    layout = make_layout()
    machine = ModeMachine(layout)
    always_full = ModeMachine(layout)
    always_full.quiet = lambda *args, **kwargs: False
    fast, full = machine.initial_state(), always_full.initial_state()
    full.recognizer._is_steady = lambda young: False  # nor its recognizer's (copies keep it)
    spans = [(seg, a * 1e-3, (a + d) * 1e-3) for seg, a, d in presses]
    for k in range(2000):
        t = k * DT
        contacts = contacts_at(t, spans, layout)
        for array in contacts.__dict__.values():
            array.setflags(write=False)  # like the mapper's outputs
        fast = machine.step(fast, t, contacts)
        full = always_full.step(full, t, contacts)
        assert fast.modes.tolist() == full.modes.tolist(), t
        assert fast.events == full.events, t
        assert fast.behaviours == full.behaviours, t
        for name, array in fast.motion.__dict__.items():
            np.testing.assert_array_equal(array, getattr(full.motion, name), err_msg=f"{t}")


def test_the_outputs_follow_the_state_through_discrete_mirrors():
    diagram, manager, simulator = build(taps([12, 12], gap=0.6))  # long break: PULL
    simulator.AdvanceTo(2.0)
    context = manager.GetMyContextFromRoot(simulator.get_context())
    state = mode_state(manager, context)
    assert (manager.GetOutputPort("skin.modes").Eval(context).tolist()
            == state.modes.astype(float).tolist())
    assert manager.GetOutputPort("modes.phase").Eval(context).tolist() == [float(state.phase)]
    assert manager.GetOutputPort("modes.motion").Eval(context) == ""
