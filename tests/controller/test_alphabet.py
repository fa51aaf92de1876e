"""The tactile alphabet: synthetic active-mask time series into TapRecognizer (no plant)."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drake_skin.controller.alphabet import (
    BUNDLED_ALPHABET,
    TapRecognizer,
    compile_alphabet,
    load_alphabet,
    usable_equals,
)
from drake_skin.controller.config import ActionConfig, AlphabetConfig, PatternConfig
from drake_skin.errors import ConfigError
from drake_skin.signals import Mode

# Six segments: four on other links, the two gripper pads last.
LINKS = ("platform", "platform", "arm_link1", "arm_link2", "finger_left", "finger_right")
LEFT, RIGHT = 4, 5
DT = 1e-3
QUIET = 0.9  # the bundled alphabet's long_break max


def run(presses, *, config=None, duration=None, dt=DT, unusable=None):
    """Feed presses [(segment, t_press, t_release), ...] tick by tick.

    Returns (symbols, rejections, recognizer), each symbol/rejection as decided.
    ``unusable``: optional [(segment, t_from, t_to)] of stale/faulted data.
    """
    recognizer = TapRecognizer(config or AlphabetConfig(), LINKS)
    end = max(b for _, _, b in presses) if presses else 0.0
    duration = end + QUIET + 0.2 if duration is None else duration
    symbols, rejections = [], []
    for k in range(int(round(duration / dt)) + 1):
        t = k * dt
        active = np.zeros(len(LINKS), bool)
        for seg, a, b in presses:
            active[seg] |= a - 1e-9 <= t < b - 1e-9
        bad = None
        if unusable:
            bad = np.zeros(len(LINKS), bool)
            for seg, a, b in unusable:
                bad[seg] |= a - 1e-9 <= t < b - 1e-9
        symbols += recognizer.update(t, active, bad)
        rejections += recognizer.last_rejections
    return symbols, rejections, recognizer


def taps(segments, *, start=0.1, pulse=0.1, breaks=0.15):
    """Presses for taps on ``segments``; ``breaks`` a number or one per gap."""
    if np.isscalar(breaks):
        breaks = [breaks] * (len(segments) - 1)
    out, t = [], start
    for k, seg in enumerate(segments):
        out.append((seg, t, t + pulse))
        t += pulse + (breaks[k] if k < len(breaks) else 0.0)
    return out


# --------------------------------------------------------------------------- config


def test_bundled_file_equals_embedded_defaults():
    assert load_alphabet(BUNDLED_ALPHABET) == AlphabetConfig()


def test_quiet_time_is_the_longest_admissible_break():
    alphabet = compile_alphabet(AlphabetConfig(), LINKS)
    assert alphabet.quiet == pytest.approx(0.9)
    short_only = AlphabetConfig(patterns=[AlphabetConfig().patterns[0]])
    assert compile_alphabet(short_only, LINKS).quiet == pytest.approx(0.3)


@pytest.mark.parametrize("text, field", [
    ("{pulse: [0.03, 0.25], colour: red}", "colour"),
    ("{short_break: [0.1, 0.5]}", "long_break"),
    ("{pulse: [0.0, 0.25]}", "pulse"),
    ("{pulse: [0.3]}", "pulse"),
    ("{patterns: [{name: p, taps: [same, any], breaks: [short], "
     "action: {set_mode: PUSH}}]}", "taps[0]"),
    ("{patterns: [{name: p, taps: [any, any], breaks: [medium], "
     "action: {set_mode: PUSH}}]}", "breaks[0]"),
    ("{patterns: [{name: p, taps: [any, any], breaks: [], action: {set_mode: PUSH}}]}",
     "breaks"),
    ("{patterns: [{name: p, taps: [any], breaks: [], action: {set_mode: PUSH}}]}", "taps"),
    ("{patterns: [{name: p, taps: [any, same], breaks: [short], "
     "action: {set_mode: FLY}}]}", "action.set_mode"),
    ("{patterns: [{name: p, taps: [any, same], breaks: [short], "
     "action: {command: dance}}]}", "action.command"),
    ("{patterns: [{name: p, taps: [any, same], breaks: [short], action: {}}]}", "action"),
])
def test_bad_alphabet_files_raise_config_error_naming_the_field(text, field):
    with pytest.raises(ConfigError) as info:
        load_alphabet(data=text)
    assert info.value.where == "<string>"
    assert field in str(info.value)


def test_duplicate_patterns_and_unknown_links_are_rejected():
    base = AlphabetConfig()
    twice = dataclasses.replace(base, patterns=[base.patterns[0], dataclasses.replace(
        base.patterns[0], name="again")])
    with pytest.raises(ConfigError, match="repeats pattern 'double_tap_short'"):
        compile_alphabet(twice, LINKS)
    typo = AlphabetConfig(patterns=[PatternConfig(
        name="p", taps=["finger_lefft", "same"], breaks=["short"],
        action=ActionConfig(set_mode="PUSH"))])
    with pytest.raises(ConfigError, match="finger_lefft"):
        compile_alphabet(typo, LINKS)
    # A group may name links this layout lacks: the pattern just never matches.
    compile_alphabet(AlphabetConfig(), ("platform", "arm_link1"))


def test_set_mode_off_may_be_written_bare():
    config = load_alphabet(data="{patterns: [{name: mute, taps: [any, same], breaks: [short], "
                                "action: {set_mode: OFF}}]}")
    [s] = run(taps([1, 1]), config=config)[0]
    assert s.action.set_mode == Mode.OFF


def test_missing_file_is_a_config_error():
    with pytest.raises(ConfigError, match="file not found"):
        load_alphabet("/nonexistent/alphabet.yaml")


# --------------------------------------------------------------------------- default words


def test_double_tap_short_break_sets_push_on_that_segment():
    presses = taps([2, 2], breaks=0.15)  # releases at 0.2 and 0.45
    symbols, rejections, _ = run(presses)
    assert rejections == []
    [symbol] = symbols
    assert symbol.pattern == "double_tap_short"
    assert symbol.action.set_mode == Mode.PUSH
    assert symbol.targets == (2,)
    assert symbol.segments == (2,)
    # Decided once the sequence can no longer grow: quiet > 0.9 s after the last release.
    assert symbol.time == pytest.approx(0.45 + QUIET + DT, abs=1e-6)


def test_double_tap_long_break_sets_pull_on_that_segment():
    symbols, rejections, _ = run(taps([3, 3], breaks=0.6))
    assert rejections == []
    [symbol] = symbols
    assert (symbol.pattern, symbol.action.set_mode, symbol.targets) == (
        "double_tap_long", Mode.PULL, (3,))


@pytest.mark.parametrize("gap, pattern", [(0.08, "double_tap_short"), (0.30, "double_tap_short"),
                                          (0.40, "double_tap_long"), (0.89, "double_tap_long")])
def test_window_edges_are_inclusive(gap, pattern):
    symbols, _, _ = run(taps([0, 0], breaks=gap))
    assert [s.pattern for s in symbols] == [pattern]


def test_a_tap_starting_just_before_the_quiet_time_ends_still_counts():
    # Second press begins 0.9 s after the first release and is held past the
    # quiet deadline: the sequence waits for it.
    symbols, rejections, _ = run([(0, 0.1, 0.2), (0, 1.1, 1.3)])
    assert rejections == []
    assert [s.pattern for s in symbols] == ["double_tap_long"]


def test_grasp_left_right_left_right_in_one_second():
    presses = taps([LEFT, RIGHT, LEFT, RIGHT], pulse=0.1, breaks=0.15)  # 0.85 s
    symbols, rejections, _ = run(presses)
    assert rejections == []
    [symbol] = symbols
    assert symbol.pattern == "grasp"
    assert symbol.action.command == "gripper_close"
    assert symbol.action.set_mode == Mode.GRASP
    assert symbol.targets == (LEFT, RIGHT)
    assert [tap.segment for tap in symbol.taps] == [LEFT, RIGHT, LEFT, RIGHT]


def test_sequences_on_different_segments_one_after_another():
    first = taps([0, 0], start=0.1, breaks=0.15)
    second = taps([3, 3], start=1.8, breaks=0.6)
    symbols, rejections, _ = run(first + second)
    assert rejections == []
    assert [(s.pattern, s.targets) for s in symbols] == [
        ("double_tap_short", (0,)), ("double_tap_long", (3,))]


# --------------------------------------------------------------------------- near misses


NEAR_MISSES = {
    "press too long for a tap": [(0, 0.1, 0.4), (0, 0.55, 0.65)],
    "both presses a bit too long": taps([0, 0], pulse=0.27, breaks=0.15),
    "break between the windows": taps([0, 0], breaks=0.35),
    "break too short": taps([0, 0], breaks=0.05),
    "break longer than the long window": taps([0, 0], breaks=0.95),
    "overlapping presses": [(0, 0.1, 0.2), (1, 0.15, 0.25)],
    "three taps": taps([0, 0, 0], breaks=0.15),
    "a single tap": taps([0]),
    "two taps on two segments": taps([0, 1], breaks=0.15),
    "third segment in between": taps([0, 1, 0], breaks=0.15),
    "grasp in the wrong order": taps([LEFT, LEFT, RIGHT, RIGHT], breaks=0.15),
    "grasp starting right": taps([RIGHT, LEFT, RIGHT, LEFT], breaks=0.15),
    "grasp with a third segment in between": taps([LEFT, RIGHT, 2, LEFT, RIGHT], breaks=0.1),
    "grasp too slow": taps([LEFT, RIGHT, LEFT, RIGHT], pulse=0.15, breaks=0.25),  # 1.35 s
    "grasp with a long break": taps([LEFT, RIGHT, LEFT, RIGHT], pulse=0.05,
                                    breaks=[0.1, 0.45, 0.1]),
    "grasp with only three taps": taps([LEFT, RIGHT, LEFT], breaks=0.15),
}


@pytest.mark.parametrize("name", NEAR_MISSES)
def test_near_misses_are_not_recognised(name):
    symbols, rejections, _ = run(NEAR_MISSES[name])
    assert symbols == []
    assert all(r.reason for r in rejections)
    # Two motion presses, or a tap that resumes guiding right after a sustained
    # press (AlphabetConfig.motion_resume): no sequence at all.
    if name not in ("both presses a bit too long", "press too long for a tap"):
        assert rejections, "a near miss is reported as a rejection"


def test_rejection_reasons_name_the_problem():
    _, [rejection], _ = run(taps([0, 0], breaks=0.35))
    assert "outside the short" in rejection.reason
    _, [rejection], _ = run(taps([LEFT, RIGHT, LEFT, RIGHT], pulse=0.15, breaks=0.25))
    assert "grasp: took 1.350 s" in rejection.reason
    _, [rejection], _ = run(taps([0, 1, 0], breaks=0.15))
    assert rejection.reason == "no pattern has 3 taps"
    assert rejection.segments == (0, 1)


# --------------------------------------------------------------------------- sustained, chatter


def test_a_sustained_push_is_never_a_symbol():
    symbols, rejections, recognizer = run([(1, 0.1, 2.1)])
    assert symbols == [] and rejections == []
    assert not recognizer.motion_mask.any()  # released


def test_a_sustained_press_cancels_the_sequence_on_its_segment_at_once():
    presses = [(0, 0.1, 0.2), (0, 0.35, 1.5)]  # tap, then press and hold
    symbols, rejections, _ = run(presses)
    assert symbols == []
    [rejection] = rejections
    assert rejection.reason.startswith("cancelled")
    assert rejection.time == pytest.approx(0.35 + 0.25 + DT, abs=1e-6)


def test_a_sustained_press_elsewhere_does_not_disturb_a_sequence():
    presses = [(3, 0.0, 2.0)] + taps([0, 0], breaks=0.15)
    symbols, rejections, _ = run(presses, duration=2.5)
    assert rejections == []
    assert [s.targets for s in symbols] == [(0,)]


def test_chatter_shorter_than_a_pulse_is_ignored():
    presses = taps([0, 0], breaks=0.2) + [(1, 0.25, 0.26), (5, 0.05, 0.07)]
    symbols, rejections, _ = run(presses)
    assert rejections == []
    assert [s.pattern for s in symbols] == ["double_tap_short"]
    symbols, rejections, _ = run([(2, 0.1, 0.115)])
    assert symbols == [] and rejections == []


def test_motion_mask_marks_presses_longer_than_a_pulse():
    recognizer = TapRecognizer(AlphabetConfig(), LINKS)
    active = np.zeros(len(LINKS), bool)
    active[2] = True
    seen = {}
    for k in range(400):
        t = k * DT
        recognizer.update(t, active)
        seen[k] = bool(recognizer.motion_mask[2])
    assert not seen[250]  # exactly one pulse length: still a possible tap
    assert seen[251] and seen[399]
    assert recognizer.pressed[2]


def test_stale_data_aborts_a_press_and_cancels_its_sequence():
    presses = taps([0, 0], breaks=0.15)  # second press 0.35-0.45
    symbols, rejections, _ = run(presses, unusable=[(0, 0.4, 0.5)])
    assert symbols == []
    [rejection] = rejections
    assert "stale" in rejection.reason


def test_time_must_not_go_backwards_and_masks_must_fit():
    recognizer = TapRecognizer(AlphabetConfig(), LINKS)
    recognizer.update(1.0, np.zeros(6, bool))
    with pytest.raises(ValueError, match="backwards"):
        recognizer.update(0.5, np.zeros(6, bool))
    with pytest.raises(ValueError, match="6 entries"):
        recognizer.update(2.0, np.zeros(5, bool))


def test_copy_is_independent():
    recognizer = TapRecognizer(AlphabetConfig(), LINKS)
    active = np.zeros(6, bool)
    active[0] = True
    recognizer.update(0.0, active)
    clone = recognizer.copy()
    recognizer.update(0.1, np.zeros(6, bool))
    assert len(recognizer.sequence) == 1 and clone.sequence == ()
    assert clone.pressed[0] and not recognizer.pressed[0]


# --------------------------------------------------------------------------- custom words


def test_custom_patterns_with_groups_targets_and_commands():
    config = AlphabetConfig(
        groups={"pads": ["finger_left", "finger_right"], "base": ["platform"]},
        patterns=[
            PatternConfig(name="open", taps=["pads", "same", "same"],
                          breaks=["short", "short"],
                          action=ActionConfig(command="gripper_open", set_mode="OFF",
                                              target="pads")),
            PatternConfig(name="base_obstacle", taps=["arm_link2", "same"], breaks=["any"],
                          action=ActionConfig(set_mode="OBSTACLE", target="base")),
            PatternConfig(name="all_pull", taps=["any", "any"], breaks=["long"],
                          max_duration=1.0, action=ActionConfig(set_mode="pull",
                                                                target="all")),
        ])
    [s] = run(taps([RIGHT, RIGHT, RIGHT], breaks=0.1), config=config)[0]
    assert (s.pattern, s.action.command, s.targets) == ("open", "gripper_open", (LEFT, RIGHT))
    [s] = run(taps([3, 3], breaks=0.5), config=config)[0]
    assert (s.pattern, s.action.set_mode, s.targets) == ("base_obstacle", Mode.OBSTACLE, (0, 1))
    [s] = run(taps([0, 2], breaks=0.5), config=config)[0]
    assert (s.pattern, s.action.set_mode, s.targets) == ("all_pull", Mode.PULL,
                                                         tuple(range(6)))


# --------------------------------------------------------------------------- properties


press_lists = st.lists(
    st.tuples(st.integers(0, len(LINKS) - 1), st.floats(0.0, 2.0), st.floats(0.0, 1.0)),
    max_size=6)


@settings(max_examples=40, deadline=None)
@given(press_lists)
def test_property_presses_longer_than_a_pulse_never_make_symbols(raw):
    presses = [(seg, round(a, 3), round(a, 3) + 0.26 + round(extra, 3))
               for seg, a, extra in raw]
    symbols, _, _ = run(presses, dt=2e-3)
    assert symbols == []


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.integers(0, len(LINKS) - 1), st.floats(0.0, 2.0),
                          st.floats(0.0, 0.25)), max_size=8))
def test_property_short_presses_never_reach_the_motion_mask(raw):
    # Without the guiding rule (a press soon after a sustained press on the same link
    # is motion at once, tested on its own below) no tap-length press ever moves.
    recognizer = TapRecognizer(AlphabetConfig(motion_resume=0.0), LINKS)
    presses = [(seg, round(a, 3), round(a, 3) + round(d, 3)) for seg, a, d in raw]
    for k in range(1600):
        t = k * 2e-3
        active = np.zeros(len(LINKS), bool)
        for seg, a, b in presses:
            active[seg] |= a - 1e-9 <= t < b - 1e-9
        recognizer.update(t, active)
        # Overlapping presses on one segment merge into a longer press: only a
        # segment held continuously beyond a pulse may be in the mask.
        for seg in np.flatnonzero(recognizer.motion_mask):
            assert any(a <= t - 0.25 and b > t for s, a, b in _merged(presses) if s == seg)


def _merged(presses):
    out = []
    for seg in {p[0] for p in presses}:
        spans = sorted((a, b) for s, a, b in presses if s == seg and b > a)
        for a, b in spans:
            if out and out[-1][0] == seg and a <= out[-1][2] + 2e-3:  # gaps below a tick
                out[-1] = (seg, out[-1][1], max(b, out[-1][2]))
            else:
                out.append((seg, a, b))
    return out


def test_sustained_press_survives_a_short_dropout_but_not_a_long_one():
    recognizer = TapRecognizer(AlphabetConfig(), LINKS)

    def run(t0, t1, on):
        for k in range(round((t1 - t0) / 1e-3)):
            active = np.zeros(len(LINKS), bool)
            active[0] = on
            recognizer.update(t0 + k * 1e-3, active)

    run(0.0, 0.4, True)
    assert recognizer.motion_mask[0]
    run(0.4, 0.43, False)  # a 30 ms bounce: shorter than the 50 ms debounce
    assert not recognizer.motion_mask[0]  # not pressed during the dropout ...
    run(0.43, 0.45, True)
    assert recognizer.motion_mask[0]  # ... and motion again at once, no new hold-back
    run(0.45, 1.20, False)  # a real release, longer than motion_resume
    run(1.20, 1.22, True)
    assert not recognizer.motion_mask[0]  # a new press: held back again


def test_a_new_press_soon_after_guiding_the_same_link_is_motion_at_once():
    links = ["arm_link3", "arm_link3", "arm_link5"]
    recognizer = TapRecognizer(AlphabetConfig(), links)

    def run(t0, t1, mask):
        for k in range(round((t1 - t0) / 1e-3)):
            recognizer.update(t0 + k * 1e-3, np.array(mask, bool))

    run(0.0, 0.4, [1, 0, 0])  # guiding arm_link3 through segment 0
    run(0.4, 0.6, [0, 0, 0])  # released for 200 ms
    run(0.6, 0.61, [0, 1, 0])  # the finger lands on its neighbour on the same link
    assert recognizer.motion_mask.tolist() == [False, True, False]
    run(0.61, 0.7, [0, 0, 0])
    run(0.7, 0.71, [0, 0, 1])  # another link: held back as usual
    assert not recognizer.motion_mask[2]
    run(0.71, 2.0, [0, 0, 0])  # long after: a press on arm_link3 is held back again
    run(2.0, 2.01, [1, 0, 0])
    assert not recognizer.motion_mask[0]


# --------------------------------------------------------------------------- the steady fast path


def _observe(recognizer, t, active, bad):
    symbols = recognizer.update(t, active, bad)
    return ([(s.pattern, s.taps) for s in symbols],
            [(r.reason, r.taps) for r in recognizer.last_rejections],
            recognizer.pressed.tolist(), recognizer.motion_mask.tolist(), recognizer.sequence)


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(st.lists(st.tuples(st.integers(0, 5), st.integers(0, 2500), st.integers(1, 900)),
                max_size=8),
       st.lists(st.tuples(st.integers(0, 5), st.integers(0, 2500), st.integers(1, 300)),
                max_size=2))
def test_the_steady_fast_path_changes_nothing(presses, dropouts):
    """A recognizer with the fast path and one without agree at every tick (presses in
    ms, with short dropouts and stale spells), and the caller may reuse its arrays."""
    fast = TapRecognizer(AlphabetConfig(), LINKS)
    full = TapRecognizer(AlphabetConfig(), LINKS)
    full._is_steady = lambda young: False  # never take the fast path
    active = np.zeros(len(LINKS), bool)  # one array, changed in place every tick
    bad = np.zeros(len(LINKS), bool)
    for k in range(3500):
        active[:] = False
        bad[:] = False
        for seg, a, d in presses:
            active[seg] |= a <= k < a + d
        for seg, a, d in dropouts:
            if k % 7 == 0:
                active[seg] &= not (a <= k < a + d)  # a flickering contact
            bad[seg] |= a + 2 * d <= k < a + 2 * d + 20  # and a short stale spell
        assert _observe(fast, k * DT, active, bad) == _observe(full, k * DT, active, bad), k
    assert full._steady_on is None


def test_a_held_press_takes_the_steady_fast_path_but_at_its_start_and_when_sustained():
    """Held still, a press is steady from its first tick: young until the 0.25 s
    pulse has passed (the tick it becomes sustained takes the full path), then
    sustained.  The fast path's ticks are those that never reach _is_steady."""
    recognizer = TapRecognizer(AlphabetConfig(), LINKS)
    full_path = []
    is_steady = recognizer._is_steady
    recognizer._is_steady = lambda young: full_path.append(k) or is_steady(young)
    active = np.zeros(len(LINKS), bool)
    active[2] = True
    motion = []
    for k in range(600):
        recognizer.update(k * DT, active)
        assert recognizer.steady_with(active, ~active & False, ~active & False, k * DT)
        motion.append(bool(recognizer.motion_mask[2]))
    assert full_path == [0, 251]  # the press starts; it passes the pulse (0.251 s > 0.25 s)
    assert not any(motion[:251]) and all(motion[251:])
    assert recognizer.motion_mask.tolist() == [False, False, True, False, False, False]
    # Asked about the sustaining tick before it, the recognizer is not steady then.
    young = TapRecognizer(AlphabetConfig(), LINKS)
    young.update(0.0, active)
    quiet = np.zeros(len(LINKS), bool)
    assert young.steady_with(active, quiet, quiet, 0.25)
    assert not young.steady_with(active, quiet, quiet, 0.251)
    assert not young.steady_with(active, quiet, quiet)  # no time given: a young press counts


def test_an_idle_recognizer_takes_the_steady_fast_path():
    """Nothing pressed: steady from the first tick, so a mode machine's quiet tick
    applies; a new press is a change (one full update), and so is its release."""
    recognizer = TapRecognizer(AlphabetConfig(), LINKS)
    none = np.zeros(len(LINKS), bool)
    recognizer.update(0.0, none)
    assert recognizer.steady_with(none, none, none)
    press = none.copy()
    press[1] = True
    assert not recognizer.steady_with(press, none, none)
    full_path = []
    is_steady = recognizer._is_steady
    recognizer._is_steady = lambda young: full_path.append(k) or is_steady(young)
    for k in range(1, 60):  # a 10 ms press (chatter: shorter than a pulse), then idle
        recognizer.update(k * DT, press if k < 11 else none)
        assert recognizer._steady_on is not None, k
    assert full_path == [1, 11]
    assert recognizer.steady_with(none, none, none)


def test_a_second_press_on_a_link_being_guided_is_motion_at_once():
    links = ["platform", "platform", "arm_link5"]
    recognizer = TapRecognizer(AlphabetConfig(), links)

    def run(t0, t1, mask):
        for k in range(round((t1 - t0) / 1e-3)):
            recognizer.update(t0 + k * 1e-3, np.array(mask, bool))

    run(0.0, 0.4, [1, 0, 0])  # guiding the platform through segment 0
    run(0.4, 0.41, [1, 1, 0])  # a second contact on the platform while it is guided
    assert recognizer.motion_mask.tolist() == [True, True, False]
    run(0.41, 0.42, [1, 1, 1])  # a press on another link is held back as usual
    assert not recognizer.motion_mask[2]


@settings(max_examples=200)
@given(st.lists(st.tuples(st.booleans(), st.booleans(), st.booleans(), st.booleans()),
                min_size=0, max_size=50))
def test_usable_equals_matches_numpy(rows):
    active, stale, fault, mask = (np.array([r[k] for r in rows], bool).reshape(-1)
                                  for k in range(4))
    assert usable_equals(active, stale, fault, mask) == np.array_equal(
        active & ~stale & ~fault, mask)
    assert not usable_equals(active, stale, fault, np.ones(len(rows) + 1, bool))


def test_steady_with_is_true_exactly_when_an_update_only_takes_the_time():
    recognizer = TapRecognizer(AlphabetConfig(), ["a", "a", "b", "b", "pad_l", "pad_r"])
    active, quiet = np.array([1, 0, 1, 0, 0, 0], bool), np.zeros(6, bool)
    assert not recognizer.steady_with(active, quiet, quiet)  # never updated
    for k in range(400):  # past the pulse length: both presses sustained
        recognizer.update(k * 1e-3, active)
    assert recognizer.steady_with(active, quiet, quiet)
    assert not recognizer.steady_with(~active, quiet, quiet)
    stale = np.array([1, 0, 0, 0, 0, 0], bool)
    assert not recognizer.steady_with(active, stale, quiet)
    assert recognizer.steady_with(active | stale, quiet, quiet)
