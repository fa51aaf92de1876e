"""The hand taps by contact time: what the skin feels and the mapper reports is the script.

The closed loop is the real station (plant, simulated skin, the scripted hand;
the robot held still) with the real segment mapper on its frames, as in
``test_sim_skin.py``.  Each diagram runs one long script once per module
(``scope="module"``): durations are measured on every contact it makes, and
each tap step of it is one pattern for the alphabet (``models/skin/alphabet.yaml``),
fed to a fresh :class:`TapRecognizer` from the mapper's contacts.  The plan's
model (:func:`tracking_lag`, :func:`release_time`) is checked against a direct
integration of the same equations.
"""

from dataclasses import dataclass

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from drake_skin.controller.alphabet import TapRecognizer, load_alphabet
from drake_skin.controller.segment_mapper import SegmentMapper
from drake_skin.controller.stage import StageSystem
from drake_skin.errors import ConfigError
from drake_skin.scenario import Scenario, load_layout, load_scenario
from drake_skin.signals import PORT_SKIN_CONTACTS, PORT_SKIN_FRAMES, SIM_PREFIX, SkinContacts
from drake_skin.skin.layout import SkinLayout
from drake_skin.station.build import build_station, hold_robot
from drake_skin.station.config import TAP_RAMP, HandConfig, HandStep
from drake_skin.station.sim_hand import (
    compile_hand_script,
    plan_taps,
    release_time,
    tracking_lag,
)
from drake_skin.station.sim_skin import SkinTruth

ALPHABET = load_alphabet()
FRAME = 0.010  # the pressed segment's frame period, sim_skin.min_interval (checked below)
TICK = 0.001  # the skin's and the mapper's tick
EDGE = 2 * FRAME  # patterns this far inside and outside each window edge
TAP, BREAK = 0.12, 0.15  # a plain tap and a plain short break, well inside their windows
EPS = 1e-6


# --------------------------------------------------------------------------- the plan's model


def _integrate(config: HandConfig, *, depth: float, speed: float, t_end: float,
               dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The fingertip's height x(t) [m] above the skin under its PD, by semi-implicit
    Euler, the oracle of the plan's closed forms: the reference from rest at
    -depth moves at ``speed`` (out: > 0); depth 0 is free motion (no skin), else
    the skin is a spring of skin_stiffness below x = 0 and the fingertip starts
    pressed at rest."""
    k, d, m, kc = config.stiffness, config.damping, config.mass, config.skin_stiffness
    x = -k * depth / (k + kc)
    v = 0.0
    n = int(round(t_end / dt))
    xs = np.empty(n)
    for i in range(n):
        r = -depth + speed * i * dt
        f = k * (r - x) + d * (speed - v) - (kc * x if depth > 0 and x < 0 else 0.0)
        v += f / m * dt
        x += v * dt
        xs[i] = x
    return np.arange(1, n + 1) * dt, xs


def test_tracking_lag_is_the_pd_error_over_the_speed():
    config = HandConfig()
    t, x = _integrate(config, depth=0.0, speed=-0.3, t_end=0.02, dt=1e-6)
    error = (-0.3 * t - x) / -0.3  # how far behind, in seconds of reference motion
    for when in (0.002, 0.0141, 0.02):
        assert tracking_lag(config, when) == pytest.approx(np.interp(when, t, error), abs=2e-6)
    assert 0.5e-3 < tracking_lag(config, TAP_RAMP) < 1.5e-3  # the default hand: about 0.9 ms


@pytest.mark.parametrize("stiffness, depth, speed", [
    (3000.0, 0.003, 0.36), (3000.0, 0.0005, 0.36), (8000.0, 0.002, 0.36), (3000.0, 0.004, 1.4)])
def test_release_time_is_when_the_pressed_fingertip_leaves_the_skin(stiffness, depth, speed):
    config = HandConfig(stiffness=stiffness)
    t, x = _integrate(config, depth=depth, speed=speed, t_end=depth / speed, dt=1e-7)
    leaves = t[np.flatnonzero(x >= 0)[0]]
    assert release_time(config, depth, speed) == pytest.approx(leaves, abs=2e-5)
    assert release_time(config, depth, speed) < depth / speed  # before the reference is out


def test_a_plan_crosses_the_surface_early_by_the_lag_and_leaves_by_the_release_time():
    config = HandConfig()
    taps, breaks = [0.12, 0.005, 0.25], [0.08, 0.3]
    plan = plan_taps(config, taps, breaks, standoff=0.005, depth=0.003)
    lag = TAP_RAMP - 0.005 / plan.speed
    assert lag == pytest.approx(tracking_lag(config, TAP_RAMP - lag), abs=1e-9)
    starts = TAP_RAMP + np.cumsum([0.0] + [a + b for a, b in zip(taps, breaks, strict=False)])
    np.testing.assert_allclose(plan.contacts, np.c_[starts, starts + taps], atol=1e-12)

    def height(t):
        return np.interp(t, plan.times, plan.heights, left=0.005)

    for (on, off), length in zip(plan.contacts, taps, strict=True):
        assert height(on - lag) == pytest.approx(0.0, abs=1e-12)  # the surface, lag early
        assert height(on - lag - 1e-4) > 0 > height(on - lag + 1e-4)
        if length > 0.05:  # a long tap reaches the depth and starts out release_time early
            out = off - release_time(config, 0.003, plan.speed)
            assert height(out) == pytest.approx(-0.003, abs=1e-12)
            assert height(out + 1e-4) > -0.003
    assert -0.003 < plan.heights[(plan.times > plan.contacts[1][0] - lag)
                                 & (plan.times < plan.contacts[1][1])].min() < -0.001
    assert plan.heights.min() == pytest.approx(-0.003) and plan.heights.max() == 0.005
    assert (plan.times[-1], plan.heights[-1]) == (pytest.approx(plan.contacts[-1][1] + TAP_RAMP),
                                                 0.005)
    assert np.all(np.diff(plan.times) > 0)


def test_a_plan_rejects_what_the_hand_cannot_do():
    config = HandConfig()
    with pytest.raises(ConfigError, match="breaks.*break 1 of 0.002 s is too short"):
        plan_taps(config, [0.1, 0.1], [0.002], standoff=0.005, depth=0.003, item="step 1 (tap)")
    with pytest.raises(ConfigError, match="standoff.*a tap needs a standoff > 0"):
        plan_taps(config, [0.1], [], standoff=0.0, depth=0.003)
    with pytest.raises(ConfigError, match="taps.*at least one tap"):
        plan_taps(config, [], [], standoff=0.005, depth=0.003)
    # The shortest break is what the hand needs to come up and go down again.
    need = 0.003 / 0.36 - release_time(config, 0.003, 0.36) + tracking_lag(config, TAP_RAMP)
    plan_taps(config, [0.1, 0.1], [need + 0.001], standoff=0.005, depth=0.003)
    with pytest.raises(ConfigError, match="too short"):
        plan_taps(config, [0.1, 0.1], [need - 0.001], standoff=0.005, depth=0.003)


def test_a_scripts_timeline_is_the_documented_one():
    # A flat skin at z = 0 facing +z; the fingertip's radius above a spot is its touch.
    config = HandConfig(enabled=True, park=[0.0, 0.0, 0.3], script=[
        HandStep(action="approach", segment=1, standoff=0.02, duration=0.4),
        HandStep(action="tap", taps=[0.1, 0.05], breaks=[0.2], standoff=0.005, depth=0.003),
        HandStep(action="tap", segment=2, duration=0.1, taps=[0.08], standoff=0.005, force=4.0),
        HandStep(action="press", depth=0.002, duration=0.2),
        HandStep(action="hold", duration=0.3)])
    spots = {1: [0.0, 0.0, 0.0], 2: [0.05, 0.0, 0.0]}
    trajectory = compile_hand_script(
        config, lambda seg, lam, alpha: (np.array(spots[seg]), np.array([0.0, 0.0, 1.0])))
    tap_1 = 0.4 + 0.05  # after the approach and 0.05 s to the tap's standoff
    tap_2 = tap_1 + 0.1 + 0.2 + 0.05 + 2 * TAP_RAMP + 0.1  # after the jump
    press = tap_2 + 0.08 + 2 * TAP_RAMP
    assert trajectory.end_time() == pytest.approx(press + 0.2 + 0.3 + 0.5)  # + the rest
    out, pressed = config.radius + 0.005, config.radius - 0.002  # the fingertip's centre
    for t, spot, height in ((tap_1, spots[1], out), (tap_2, spots[2], out),
                            (press, spots[2], out), (press + 0.2, spots[2], pressed)):
        np.testing.assert_allclose(trajectory.value(t).ravel(), [spot[0], 0.0, height],
                                   atol=1e-12)


# --------------------------------------------------------------------------- the closed loop


class _ContactLog(LeafSystem):
    """Every control tick: the mapper's active and unusable masks and the skin's truth."""

    def __init__(self, num_segments: int, period: float):
        super().__init__()
        n = num_segments
        self.contacts_input = self.DeclareAbstractInputPort(
            PORT_SKIN_CONTACTS, AbstractValue.Make(SkinContacts.zeros(n)))
        self.truth_input = self.DeclareAbstractInputPort(
            SIM_PREFIX + "skin_truth", AbstractValue.Make(SkinTruth(
                np.zeros(n, bool), np.zeros(n), np.zeros((n, 3)), np.zeros((n, 2)))))
        self.rows: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []
        self.DeclarePeriodicPublishEvent(period, 0.0, self._on_publish)

    def _on_publish(self, context) -> None:
        c = self.contacts_input.Eval(context)
        self.rows.append((context.get_time(), c.active.copy(), c.stale | c.fault,
                          self.truth_input.Eval(context).pressed.copy()))


@dataclass
class Run:
    """One simulated script: the scenario, its layout and the log of every tick."""

    scenario: Scenario
    layout: SkinLayout
    t: np.ndarray  # (T,) tick times
    active: np.ndarray  # (T, N) the mapper's contacts
    unusable: np.ndarray  # (T, N) stale or faulted
    pressed: np.ndarray  # (T, N) the skin's truth: force above its press threshold


def _simulate(scenario: Scenario, until: float) -> Run:
    builder = DiagramBuilder()
    station = builder.AddSystem(build_station(scenario))
    hold_robot(builder, station, scenario)
    layout = load_layout(scenario)
    mapper = builder.AddSystem(StageSystem(SegmentMapper(layout, scenario.mapper)))
    builder.Connect(station.GetOutputPort(PORT_SKIN_FRAMES), mapper.GetInputPort(PORT_SKIN_FRAMES))
    log = builder.AddSystem(_ContactLog(layout.num_segments, scenario.mapper.period))
    builder.Connect(mapper.GetOutputPort(PORT_SKIN_CONTACTS), log.contacts_input)
    builder.Connect(station.GetOutputPort(SIM_PREFIX + "skin_truth"), log.truth_input)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(until)
    t, active, unusable, pressed = (np.array(column) for column in zip(*log.rows, strict=True))
    return Run(scenario, layout, t, active, unusable, pressed)


def _script(steps: list[dict]) -> str:
    return "[" + ", ".join("{" + ", ".join(f"{k}: {v}" for k, v in s.items()) + "}"
                           for s in steps) + "]"


def _scripted(script: list[HandStep]) -> list[tuple[int, int, float, float]]:
    """(step, segment, start, end) of every contact, by the documented timeline."""
    t, segment, standoff, contacts = 0.0, 0, None, []
    for i, step in enumerate(script):
        if step.action == "approach":
            t, segment, standoff = t + step.duration, step.segment, step.standoff
        elif step.action == "hold":
            t += step.duration
        elif step.action == "tap":
            if step.segment:
                t, segment, standoff = t + step.duration, step.segment, step.standoff
            if step.standoff != standoff:
                t, standoff = t + 0.05, step.standoff
            start = t + TAP_RAMP
            for k, length in enumerate(step.taps):
                contacts.append((i, segment, start, start + length))
                start += length + (step.breaks[k] if k < len(step.breaks) else 0.0)
            t = contacts[-1][3] + TAP_RAMP
        else:
            raise AssertionError(f"the oracle has no timeline for {step.action}")
    return contacts


def _runs(t: np.ndarray, on: np.ndarray) -> list[tuple[float, float]]:
    """(first sample on, first sample off) of every run of True."""
    d = np.diff(np.r_[False, on, False].astype(int))
    ends = np.flatnonzero(d == -1)
    return [(t[a], t[b] if b < len(t) else np.inf)
            for a, b in zip(np.flatnonzero(d == 1), ends, strict=True)]


def _symbols(run: Run, t0: float, t1: float) -> list[tuple[str, tuple[int, ...]]]:
    """The alphabet's symbols from the mapper's contacts in [t0, t1), then quiet."""
    recognizer = TapRecognizer(ALPHABET, run.layout.links)
    keep = (run.t >= t0) & (run.t < t1)
    symbols = []
    for t, active, unusable in zip(run.t[keep], run.active[keep], run.unusable[keep],
                                   strict=True):
        symbols += recognizer.update(t, active, unusable)
    idle = np.zeros(run.layout.num_segments, bool)
    for t in t1 + TICK * np.arange(int((recognizer.alphabet.quiet + 0.05) / TICK)):
        symbols += recognizer.update(t, idle)
    return [(s.pattern, s.segments) for s in symbols]


def _window_cases() -> list[tuple[str, list[float], list[float], str | None]]:
    """(name, taps, breaks, expected symbol) just inside and just outside every edge."""
    pulse, short, long_ = ALPHABET.pulse, ALPHABET.short_break, ALPHABET.long_break
    assert pulse[0] + EDGE < TAP < pulse[1] - EDGE and short[0] + EDGE < BREAK < short[1] - EDGE
    cases = []
    for edge, inward in ((pulse[0], 1), (pulse[1], -1)):
        for side, sign in (("inside", inward), ("outside", -inward)):
            cases.append((f"tap {side} {edge:g} s", [round(edge + sign * EDGE, 6), TAP], [BREAK],
                          "double_tap_short" if side == "inside" else None))
    for window, symbol in ((short, "double_tap_short"), (long_, "double_tap_long")):
        for edge, inward in ((window[0], 1), (window[1], -1)):
            for side, sign in (("inside", inward), ("outside", -inward)):
                cases.append((f"break {side} {edge:g} s", [TAP, TAP],
                              [round(edge + sign * EDGE, 6)],
                              symbol if side == "inside" else None))
    return cases


WINDOW_CASES = _window_cases()
# Besides the patterns: other depths, forces and standoffs, a jump to another segment.
OTHER_TAPS = [
    {"action": "tap", "segment": 32, "duration": 0.3, "taps": [0.04, 0.2, 0.08],
     "breaks": [0.1, 0.5], "force": 4.0, "standoff": 0.005},
    {"action": "tap", "taps": [0.125, 0.065], "breaks": [0.155], "depth": 0.004,
     "standoff": 0.02},
]


@pytest.fixture(scope="module")
def arm_run() -> Run:
    steps = [{"action": "approach", "segment": 24, "standoff": 0.02, "duration": 0.4}]
    for _, taps, breaks, _ in WINDOW_CASES:
        steps += [{"action": "tap", "taps": taps, "breaks": breaks, "depth": 0.003,
                   "standoff": 0.005}, {"action": "hold", "duration": 0.05}]
    steps += OTHER_TAPS + [{"action": "hold", "duration": 0.05}]
    scenario = load_scenario("alphabet", overrides=f"{{hand: {{script: {_script(steps)}}}}}")
    assert scenario.sim_skin.min_interval == FRAME and scenario.sim_skin.period == TICK
    return _simulate(scenario, _scripted(scenario.hand.script)[-1][3] + TAP_RAMP + 0.05)


def _check_durations(run: Run) -> list[str]:
    """Every scripted contact against the skin's truth and the mapper: the failures.

    The truth (force above the skin's press threshold, at its tick) starts a few
    ticks after the script (the plant's step, the skin's tick, the arm's sag) and
    lasts the scripted time to 3 ticks (measured: 0-2 ms short on the arm, 3 ms
    on a gripper pad, which yields on its drive).  The mapper's contact starts a tick after
    the truth's, or up to a frame period later when a keep-alive frame has just
    gone (the rate limit holds the first pressed frame back); it ends with the
    first frame after the release: within one frame period of the script.
    """
    scripted = _scripted(run.scenario.hand.script)
    failures = []
    for segment in sorted({c[1] for c in scripted}):
        mine = [c for c in scripted if c[1] == segment]
        i = run.layout.index_of_id(segment)
        truth, mapper = _runs(run.t, run.pressed[:, i]), _runs(run.t, run.active[:, i])
        if not len(truth) == len(mapper) == len(mine):
            failures.append(f"segment {segment}: {len(mine)} contacts scripted, the truth has "
                            f"{truth}, the mapper {mapper}")
            continue
        for k, (step, _, start, end) in enumerate(mine):
            where = f"segment {segment}, step {step}, contact at {start:.3f} s"
            if not 0 <= truth[k][0] - start <= 5 * TICK + EPS:
                failures.append(f"{where}: the truth starts {truth[k][0] - start:+.4f} s off")
            if not 0 <= mapper[k][0] - truth[k][0] <= FRAME + TICK + EPS:
                failures.append(f"{where}: the mapper starts {mapper[k][0] - truth[k][0]:+.4f} s "
                                f"after the truth")
            for name, seen, tolerance in (("truth", truth, 3 * TICK), ("mapper", mapper, FRAME)):
                length = seen[k][1] - seen[k][0]
                if abs(length - (end - start)) > tolerance + EPS:
                    failures.append(f"{where}: {name} {length:.3f} s, scripted {end - start:.3f}")
                if k + 1 < len(mine) and mine[k + 1][0] == step:
                    gap, scripted_gap = seen[k + 1][0] - seen[k][1], mine[k + 1][2] - end
                    if abs(gap - scripted_gap) > tolerance + EPS:
                        failures.append(f"{where}: {name} break {gap:.3f} s, scripted "
                                        f"{scripted_gap:.3f}")
    return failures


@pytest.mark.slow
def test_every_contact_lasts_what_the_script_says(arm_run):
    failures = _check_durations(arm_run)
    assert not failures, "\n".join(failures)


@pytest.mark.slow
@pytest.mark.parametrize("case", range(len(WINDOW_CASES)),
                         ids=[name for name, *_ in WINDOW_CASES])
def test_the_alphabet_takes_taps_just_inside_its_windows_and_no_more(arm_run, case):
    name, taps, breaks, expected = WINDOW_CASES[case]
    step = 1 + 2 * case  # the approach, then a tap step and a hold per case
    contacts = [c for c in _scripted(arm_run.scenario.hand.script) if c[0] == step]
    t0, t1 = contacts[0][2] - TAP_RAMP, contacts[-1][3] + TAP_RAMP
    symbols = _symbols(arm_run, t0, t1)
    segment = arm_run.layout.index_of_id(24)
    assert symbols == ([(expected, (segment,))] if expected else []), (name, taps, breaks)


# --------------------------------------------------------------------------- the grasp's 1 s


def _grasp_steps(total: float) -> list[dict]:
    """Left-right-left-right on the gripper pads, first press to last release ``total``."""
    pulse = 0.08
    jump = (total - 4 * pulse) / 3 - 2 * TAP_RAMP  # the break is the jump + 2 TAP_RAMP
    return [{"action": "tap", "segment": 44 + k % 2, "lam": 0.5, "alpha": 0.15,
             "standoff": 0.005, "depth": 0.002, "duration": 0.3 if k == 0 else jump,
             "taps": [pulse]} for k in range(4)]


@pytest.fixture(scope="module")
def grasp_run() -> Run:
    window = next(p.max_duration for p in ALPHABET.patterns if p.name == "grasp")
    steps = (_grasp_steps(window - EDGE) + [{"action": "hold", "duration": 0.2}]
             + _grasp_steps(window + EDGE) + [{"action": "hold", "duration": 0.05}])
    scenario = load_scenario("grasp_handover",
                             overrides=f"{{hand: {{script: {_script(steps)}}}}}")
    return _simulate(scenario, _scripted(scenario.hand.script)[-1][3] + TAP_RAMP + 0.05)


@pytest.mark.slow
def test_the_grasp_takes_four_taps_just_within_one_second_and_no_slower(grasp_run):
    failures = _check_durations(grasp_run)
    assert not failures, "\n".join(failures)
    contacts = _scripted(grasp_run.scenario.hand.script)
    pads = tuple(grasp_run.layout.index_of_id(s) for s in (44, 45))
    window = next(p.max_duration for p in ALPHABET.patterns if p.name == "grasp")
    for pattern, total, expected in ((contacts[:4], window - EDGE, [("grasp", pads)]),
                                     (contacts[4:], window + EDGE, [])):
        assert pattern[-1][3] - pattern[0][2] == pytest.approx(total)
        t0, t1 = pattern[0][2] - TAP_RAMP, pattern[-1][3] + TAP_RAMP
        assert _symbols(grasp_run, t0, t1) == expected
