"""Declared checks (drake_skin.expectations): each operator, missing metrics, validation."""

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drake_skin.errors import ConfigError
from drake_skin.expectations import (
    EVENT_LOGS,
    Expectation,
    contact_regions,
    evaluate,
    metric_value,
    validate_checks,
)
from drake_skin.iso15066 import BODY_REGIONS, DEFAULT_REGION, REGIONS
from drake_skin.scenario import Scenario, bundled_scenarios, load_scenario

#: A summary as run_scenario writes it (the numbers of a push run), trimmed.
SUMMARY = {
    "scenario": "push",
    "environment_model": {"vertices": 7, "triangles": 5, "patches": 1},
    "metrics": {
        "contact": {"segments": {"24": {"link": "arm_link3", "peak_contact_force": 34.73}},
                    "peak_contact_force": {"segment": 24, "time_s": 0.761, "value": 34.73},
                    "peak_pressure": {"segment": 24, "time_s": 0.765, "value": 34.70}},
        "joint_limits": {"position_violations": 0, "velocity_violations": 2},
        "segment_motion": {"24": {"normal_displacement_m": -0.0926, "spot": [0.5, 0.25]}},
        "base": {"peak_speed": "inf", "unknown": None},
    },
    "mode_events": [
        {"time": 1.736, "kind": "symbol", "segments": [24], "detail": "double_tap_short"},
        {"time": 1.736, "kind": "mode", "segments": [24],
         "detail": "OFF -> PUSH (alphabet:double_tap_short)"},
        {"time": 4.025, "kind": "symbol", "segments": [32], "detail": "double_tap_long"},
        {"time": 4.025, "kind": "mode", "segments": [32],
         "detail": "OFF -> PULL (alphabet:double_tap_long)"},
    ],
    "autonomy_events": [],
}


def verdict(**check):
    (result,) = evaluate([Expectation(**check)], SUMMARY)
    return result


# --------------------------------------------------------------------------- metric checks


@pytest.mark.parametrize("check, passed", [
    ({"at_most": 40.0}, True), ({"at_most": 30.0}, False),
    ({"at_least": 30.0}, True), ({"at_least": 40.0}, False),
    ({"at_least": 30.0, "at_most": 40.0}, True), ({"at_least": 35.0, "at_most": 40.0}, False),
    ({"equals": 34.73}, True), ({"equals": 34.7}, False),
    ({"iso15066_region": "hands_and_fingers"}, True), ({"iso15066_region": "face"}, True),
])
def test_each_bound_on_the_peak_force(check, passed):
    result = verdict(metric="contact.peak_contact_force.value", **check)
    assert result.passed is passed
    assert result.value == 34.73 and result.measured == "34.73"
    assert (result.reason == "") is passed
    if not passed:
        assert "contact.peak_contact_force.value = 34.73" in result.reason


def test_the_iso_bound_is_the_regions_quasi_static_limit():
    assert verdict(metric="contact.peak_contact_force.value",
                   iso15066_region="face").bound.startswith("≤ 65 N")
    summary = {"metrics": {"f": 140.0}}
    at_limit = Expectation(metric="f", iso15066_region="hands_and_fingers")
    over = Expectation(metric="f", iso15066_region="abdomen")  # 110 N
    assert [v.passed for v in evaluate([at_limit, over], summary)] == [True, False]


def test_counts_paths_lists_and_the_summary_prefix():
    assert verdict(metric="joint_limits.position_violations", equals=0).passed
    failed = verdict(metric="joint_limits.velocity_violations", equals=0)
    assert not failed.passed and failed.bound == "= 0" and failed.measured == "2"
    assert verdict(metric="segment_motion.24.spot.1", equals=0.25).passed
    assert verdict(metric="summary.environment_model.triangles", at_least=5).passed
    assert metric_value(SUMMARY, "base.peak_speed") == math.inf  # JSON's "inf"


def test_a_missing_metric_is_a_failed_check_saying_what_is_there():
    result = verdict(metric="segment_motion.25.normal_displacement_m", at_most=-0.03)
    assert not result.passed and result.measured == "missing"
    assert result.reason == ("segment_motion.25.normal_displacement_m: no '25' in "
                             "metrics.segment_motion (it has: 24)")
    assert "no 'nothing' in metrics (it has: contact, joint_limits" in verdict(
        metric="nothing", at_most=1).reason
    assert "no '7' in metrics.segment_motion.24.spot (a list of 2)" in verdict(
        metric="segment_motion.24.spot.7", at_most=1).reason
    (empty,) = evaluate([Expectation(metric="contact.peak_pressure.value", at_most=1)], {})
    assert empty.reason == "contact.peak_pressure.value: no 'contact' in metrics (it is empty)"


@pytest.mark.parametrize("path, why", [
    ("segment_motion.24", "metrics.segment_motion.24 is not a number (it has: "
                          "normal_displacement_m, spot)"),
    ("base.unknown", "metrics.base.unknown is not a number (NaN)"),
    ("contact.segments.24.link", "metrics.contact.segments.24.link is not a number "
                                 "(it is 'arm_link3')"),
])
def test_a_value_that_is_no_number_fails(path, why):
    result = verdict(metric=path, at_most=1.0)
    assert not result.passed and result.reason == f"{path}: {why}"


# --------------------------------------------------------------------------- event checks


def test_events_in_order_pass_with_others_between():
    result = verdict(events="mode_events", in_order=["symbol [24] double_tap_short",
                                                     "mode [32] OFF -> PULL"])
    assert result.passed
    assert result.measured == ("symbol [24] double_tap_short at 1.736 s; "
                               "mode [32] OFF -> PULL (alphabet:double_tap_long) at 4.025 s")


@pytest.mark.parametrize("patterns, reason", [
    (["mode [32]", "symbol [24]"],
     "no 'symbol [24]' after mode [32] OFF -> PULL (alphabet:double_tap_long) at 4.025 s"),
    (["symbol [24, 32]"], "no 'symbol [24, 32]'"),  # the same set of ids, not a subset
    (["symbol double_tap_medium"], "no 'symbol double_tap_medium'"),
    (["symbol", "symbol", "symbol"], "no 'symbol' after symbol [32] double_tap_long at 4.025 s"),
])
def test_events_out_of_order_or_absent_fail(patterns, reason):
    result = verdict(events="mode_events", in_order=patterns)
    assert not result.passed and result.reason == reason


def test_none_of():
    assert verdict(events="mode_events", none_of=["rejected", "mode [24] PULL"]).passed
    failed = verdict(events="mode_events", none_of=["rejected", "mode OFF -> PULL"])
    assert not failed.passed
    assert failed.reason == ("'mode OFF -> PULL' happened: mode [32] OFF -> PULL "
                             "(alphabet:double_tap_long) at 4.025 s")
    assert verdict(events="autonomy_events", none_of=["collision"]).measured == (
        "no match in 0 events")


def test_a_missing_event_log_is_a_failed_check():
    result = verdict(events="handover_events", in_order=["grasped"])
    assert not result.passed and result.measured == "missing"
    assert result.reason == ("the summary has no handover_events (its event logs: "
                             "mode_events, autonomy_events)")


def test_a_summary_read_back_from_json_gives_the_same_verdicts():
    checks = [Expectation(metric="base.peak_speed", at_least=1.0),
              Expectation(metric="contact.peak_pressure.value", at_most=30.0),
              Expectation(events="mode_events", in_order=["symbol [24]", "mode [24]"])]
    assert evaluate(checks, json.loads(json.dumps(SUMMARY))) == evaluate(checks, SUMMARY)


def test_titles_and_bounds_describe_the_check():
    assert verdict(metric="joint_limits.position_violations", equals=0).name == (
        "joint_limits.position_violations = 0")
    assert verdict(name="gentle", metric="contact.peak_pressure.value", at_most=40).name == "gentle"
    assert verdict(metric="contact.peak_pressure.value", at_least=1, at_most=40).bound == (
        "in [1, 40]")
    assert verdict(metric="contact.peak_contact_force.value",
                   iso15066_region="hands_and_fingers").bound == (
        "≤ 140 N (ISO/TS 15066 quasi-static, hands and fingers)")
    assert verdict(events="mode_events", in_order=["symbol"], none_of=["rejected"]).bound == (
        "in order: symbol; none of: rejected")


def test_contact_regions_default_to_hands_and_fingers():
    assert contact_regions([]) == [DEFAULT_REGION] == ["hands_and_fingers"]
    checks = [Expectation(metric="a", iso15066_region="chest"), Expectation(metric="b", at_most=1),
              Expectation(metric="c", iso15066_region="chest")]
    assert contact_regions(checks) == ["chest"]


def test_the_iso_table():
    assert len(BODY_REGIONS) == 12 == len(REGIONS)
    assert REGIONS["hands_and_fingers"].quasi_static_n == 140.0
    assert REGIONS["hands_and_fingers"].transient_n == 280.0
    assert REGIONS["face"].transient_n is None


# --------------------------------------------------------------------------- load-time validation


def refused(checks_yaml: str) -> str:
    """The one-line error for a checks block: load_scenario's, or validate_checks' on
    what it loaded (validate_scenario calls validate_checks when wired in)."""
    with pytest.raises(ConfigError) as info:
        scenario = load_scenario(overrides=f"{{checks: {checks_yaml}}}")
        validate_checks(scenario.checks, where="<overrides>")
    message = str(info.value)
    assert "\n" not in message and "<overrides>" in message
    return message


@pytest.mark.parametrize("checks, fld, why", [
    ("[{metric: a}]", "checks[0].metric", "needs a bound"),
    ("[{metric: a, at_most: 1}, {at_most: 2}]", "checks[1].metric", "needs a metric"),
    ("[{metric: a, events: mode_events, in_order: [x]}]", "checks[0].events", "not both"),
    ("[{metric: 'a..b', at_most: 1}]", "checks[0].metric", "not a dotted path"),
    ("[{metric: a, at_most: .inf}]", "checks[0].at_most", "finite"),
    ("[{metric: a, at_least: 2, at_most: 1}]", "checks[0].at_least", "no value passes"),
    ("[{metric: a, equals: 1, at_most: 2}]", "checks[0].equals", "equals is the bound"),
    ("[{metric: a, iso15066_region: elbow}]", "checks[0].iso15066_region",
     "unknown body region 'elbow' (one of: skull_and_forehead"),
    ("[{metric: a, iso15066_region: face, at_most: 3}]", "checks[0].at_most",
     "iso15066_region is the bound"),
    ("[{metric: a, at_most: 1, in_order: [x]}]", "checks[0].in_order", "only an event check"),
    ("[{events: mode_log, in_order: [x]}]", "checks[0].events",
     "unknown event log 'mode_log' (one of: mode_events, autonomy_events, handover_events)"),
    ("[{events: mode_events}]", "checks[0].in_order", "needs in_order or none_of"),
    ("[{events: mode_events, in_order: [x], at_most: 1}]", "checks[0].at_most", "no bound"),
    ("[{events: mode_events, in_order: [symbol, '[24]']}]", "checks[0].in_order[1]",
     "not an event pattern"),
    ("[{events: mode_events, none_of: ['symbol [24, x]']}]", "checks[0].none_of[0]",
     "whole numbers"),
    ("[{metric: a, at_most: 1, bogus: 2}]", "bogus", ""),  # the loader's own refusal
    ("[{metric: a, at_most: lots}]", "checks[0].at_most", ""),
])
def test_a_malformed_check_is_refused_naming_its_field(checks, fld, why):
    message = refused(checks)
    assert fld in message and why in message, message


def test_checks_load_typed_and_default_to_none():
    assert Scenario().checks == [] and load_scenario().checks == []
    (check,) = load_scenario(overrides="{checks: [{metric: joint_limits.position_violations, "
                                       "equals: 0}]}").checks
    assert check == Expectation(metric="joint_limits.position_violations", equals=0.0)


@pytest.mark.parametrize("name", sorted(bundled_scenarios()))
def test_every_bundled_scenario_declares_valid_checks(name):
    checks = load_scenario(name).checks
    validate_checks(checks, where=name)
    assert len(checks) >= 3
    assert any(c.iso15066_region for c in checks)  # the touch against ISO/TS 15066
    assert {c.events for c in checks if c.events} <= set(EVENT_LOGS)


# --------------------------------------------------------------------------- properties

_FINITE = st.floats(-1e6, 1e6, allow_nan=False)


@settings(max_examples=200)
@given(value=_FINITE, low=_FINITE, high=_FINITE)
def test_a_range_passes_exactly_the_values_inside_it(value, low, high):
    low, high = min(low, high), max(low, high)
    summary = {"metrics": {"x": value}}
    inside, at_most, at_least = evaluate([Expectation(metric="x", at_least=low, at_most=high),
                                          Expectation(metric="x", at_most=high),
                                          Expectation(metric="x", at_least=low)], summary)
    assert inside.passed is (low <= value <= high) is (at_most.passed and at_least.passed)
    assert all(v.value == value for v in (inside, at_most, at_least))


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner,
                                                                max_size=3),
    max_leaves=12)


@settings(max_examples=200)
@given(metrics=_JSON, path=st.lists(st.sampled_from(["a", "b", "0", "1"]), min_size=1,
                                    max_size=3))
def test_evaluate_never_raises_and_passes_only_numbers(metrics, path):
    dotted = ".".join(path)
    (result,) = evaluate([Expectation(metric=dotted, at_least=-1e300, at_most=1e300)],
                         {"metrics": metrics})
    try:
        value = metric_value({"metrics": metrics}, dotted)
    except (KeyError, ValueError):
        assert not result.passed and result.reason.startswith(f"{dotted}: ")
    else:
        assert result.passed is (abs(value) <= 1e300) and result.value == value


_EVENT = st.builds(
    lambda t, kind, ids, detail: {"time": t, "kind": kind, "segments": ids, "detail": detail},
    st.floats(0, 10), st.sampled_from(["symbol", "mode", "phase", "rejected"]),
    st.lists(st.integers(1, 45), max_size=2, unique=True),
    st.sampled_from(["", "double_tap", "OFF -> PUSH (alphabet:x)"]))


def _pattern(event: dict) -> str:
    ids = f" [{', '.join(map(str, event['segments']))}]" if event["segments"] else ""
    return f"{event['kind']}{ids} {event['detail']}".strip()


@settings(max_examples=150)
@given(log=st.lists(_EVENT, max_size=8), picks=st.lists(st.booleans(), min_size=8, max_size=8))
def test_any_subsequence_of_the_log_is_in_order_and_its_events_are_not_none_of(log, picks):
    chosen = [_pattern(e) for e, keep in zip(log, picks, strict=False) if keep]
    summary = {"mode_events": log}
    checks = [Expectation(events="mode_events", in_order=chosen or ["never"])]
    checks += [Expectation(events="mode_events", none_of=[p]) for p in chosen]
    in_order, *none_of = evaluate(checks, summary)
    assert in_order.passed is bool(chosen)
    assert not any(v.passed for v in none_of)


def test_evaluate_refuses_a_malformed_check():
    with pytest.raises(ConfigError, match=r"<checks>: checks\[1\]\.metric: needs a bound"):
        evaluate([Expectation(metric="a", at_most=1), Expectation(metric="a")], SUMMARY)
