"""Push that knows time, end to end: the onset of the force laws (force_laws.onset_*)
with Push passing at once.  A lean is answered before its pressure builds up (the
bundled scenario push_onset: first-touch peak under 15 N, its declared checks in
tests/test_bundled_checks.py); here, a knock moves the arm only a little and a
double tap on segments in Push still reads as its symbol."""

import pytest

from drake_skin.run.simulation import run_scenario
from drake_skin.scenario import load_scenario

# A single 150 ms knock on segment 24 (contact time as the skin sees it), 3 mm deep.
KNOCK = """{duration: 1.5, checks: [], hand: {script: [
  {action: approach, segment: 24, lam: 0.5, alpha: 0.5, standoff: 0.02, duration: 0.3},
  {action: tap, taps: [0.15], breaks: [], standoff: 0.005, depth: 0.003}]}}"""


def _law_of_push_onset() -> str:
    """push_onset's Push settings (modes and the onset) as an override of another scenario."""
    scenario = load_scenario("push_onset")
    laws = scenario.force_laws
    return (f"{{modes: {{immediate_modes: {list(scenario.modes.immediate_modes)}}}, "
            f"force_laws: {{onset_time: {laws.onset_time}, onset_gain: {laws.onset_gain}, "
            f"onset_power: {laws.onset_power}}}}}")


def _knock_motion(*overrides: str) -> dict:
    summary = run_scenario(load_scenario("push_onset", overrides=[KNOCK, *overrides]))
    return summary["metrics"]["segment_motion"]["24"]


@pytest.mark.slow
def test_a_knock_moves_the_arm_little_and_much_less_than_without_the_onset():
    with_onset = _knock_motion()
    without = _knock_motion("{force_laws: {onset_time: 0.0}}")
    # The knock is pressed for its whole 150 ms with the onset (the arm stays under
    # the finger), for less without it (the arm flees at once).
    assert with_onset["contact_time_s"] == pytest.approx(0.15, abs=0.005)
    assert with_onset["displacement_m"] <= 0.005  # the bound; 1.56 mm measured
    assert with_onset["displacement_m"] < 0.5 * without["displacement_m"]  # 3.76 mm without


@pytest.mark.slow
def test_double_taps_on_segments_in_push_still_read_as_their_symbols():
    summary = run_scenario(load_scenario("alphabet", overrides=[
        "{modes: {initial: {default: PUSH}}, checks: []}", _law_of_push_onset()]))
    events = summary["mode_events"]
    symbols = [(e["detail"], e["segments"]) for e in events if e["kind"] == "symbol"]
    assert symbols == [("double_tap_short", [24]), ("double_tap_long", [32])], events
    assert [e["segments"] for e in events if e["kind"] == "mode"
            and e["detail"].startswith("PUSH -> PULL")] == [[32]], events
    assert not [e for e in events if e["kind"] == "rejected"], events
    # The knocks moved the arm, a little: the second pattern's taps still landed.
    motion = summary["metrics"]["segment_motion"]
    assert max(m["displacement_m"] for m in motion.values()) < 0.004  # 2.9 mm measured
