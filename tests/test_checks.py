"""Declared field checks (drake_skin.checks) and the YAML error messages (errors.py)."""

from __future__ import annotations

import copy
import dataclasses
import math
import re
from dataclasses import dataclass, field

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support.refusal import assert_refused

from drake_skin.checks import (
    FINITE,
    FRACTION,
    NON_NEGATIVE,
    NON_NEGATIVE_INT,
    POSITIVE,
    POSITIVE_INT,
    Rule,
    check_config,
    checked,
    in_range,
    rule_of,
)
from drake_skin.controller.alphabet import load_alphabet
from drake_skin.controller.config import load_mode_config
from drake_skin.errors import ConfigError
from drake_skin.scenario import Scenario, load_scenario
from drake_skin.skin.layout import load_skin_layout


@dataclass
class Inner:
    gain: float = checked(POSITIVE, default=1.0)
    free: float = 0.0  # no rule: any number but NaN


@dataclass
class Outer:
    margin: float = checked(NON_NEGATIVE, default=0.0)
    seed: int = checked(NON_NEGATIVE_INT, default=0)
    gains: list[float] = checked(POSITIVE, default_factory=lambda: [1.0, 2.0])
    inner: Inner = field(default_factory=Inner)
    items: list[Inner] = field(default_factory=list)
    named: dict[str, Inner] = field(default_factory=dict)
    label: str = "x"
    spot: float = checked(FRACTION, default=0.5)
    offset: list[list[float]] = checked(FINITE, default_factory=lambda: [[0.0, 1.0]])
    count: int = checked(POSITIVE_INT, default=1)
    limit: float | None = checked(POSITIVE, default=None)  # None: no limit


@settings(derandomize=True, max_examples=200, deadline=None)
@given(value=st.floats(allow_nan=True, allow_infinity=True))
def test_positive_accepts_exactly_the_finite_numbers_above_zero(value):
    config = Outer(inner=Inner(gain=value))
    if math.isfinite(value) and value > 0:
        check_config(config, where="f.yaml")
    else:
        with pytest.raises(ConfigError, match=r"^f\.yaml: inner\.gain: must be "):
            check_config(config, where="f.yaml")


@settings(derandomize=True, max_examples=200, deadline=None)
@given(value=st.floats(allow_nan=True, allow_infinity=True))
def test_non_negative_and_unchecked_numbers(value):
    ok = math.isfinite(value) and value >= 0
    if ok:
        check_config(Outer(margin=value), where="f")
    else:
        with pytest.raises(ConfigError, match="margin: must be"):
            check_config(Outer(margin=value), where="f")
    # A number without a rule: only NaN is refused (an infinite bound is a setting).
    if math.isnan(value):
        with pytest.raises(ConfigError, match="inner.free: must be a number, got nan"):
            check_config(Outer(inner=Inner(free=value)), where="f")
    else:
        check_config(Outer(inner=Inner(free=value)), where="f")


def test_rules_reach_list_items_dict_entries_and_nested_configs():
    with pytest.raises(ConfigError, match=r"gains\[1\]: must be a finite number > 0, got -2"):
        check_config(Outer(gains=[1.0, -2.0]), where="f")
    with pytest.raises(ConfigError, match=r"items\[1\]\.gain: must be a finite number > 0"):
        check_config(Outer(items=[Inner(), Inner(gain=0.0)]), where="f")
    with pytest.raises(ConfigError, match=r"named\.arm\.gain: must be"):
        check_config(Outer(named={"arm": Inner(gain=-1.0)}), where="f")
    with pytest.raises(ConfigError, match="seed: must be a whole number >= 0, got -1"):
        check_config(Outer(seed=-1), where="f")
    check_config(Outer(), where="f")
    with pytest.raises(ValueError, match="unknown rule"):
        checked("> 3", default=1.0)


@settings(derandomize=True, max_examples=200, deadline=None)
@given(value=st.floats(allow_nan=True, allow_infinity=True))
def test_fraction_finite_and_ranges_accept_exactly_their_numbers(value):
    finite = math.isfinite(value)
    assert FRACTION.test(value) == (finite and 0.0 <= value <= 1.0)
    assert FINITE.test(value) == finite
    assert in_range(-90.0, 90.0).test(value) == (finite and -90.0 <= value <= 90.0)
    for rule, name, ok in ((FRACTION, "spot", finite and 0 <= value <= 1),
                           (FINITE, "offset[0][1]", finite)):
        config = Outer(spot=value) if rule is FRACTION else Outer(offset=[[0.0, value]])
        if ok:
            check_config(config, where="f")
        else:
            with pytest.raises(ConfigError, match=rf"^f: {re.escape(name)}: must be "):
                check_config(config, where="f")


@settings(derandomize=True, max_examples=200, deadline=None)
@given(value=st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=False)))
def test_whole_number_rules_accept_exactly_the_whole_numbers_in_range(value):
    whole = math.isfinite(value) and float(value).is_integer()
    assert NON_NEGATIVE_INT.test(value) == (whole and value >= 0)
    assert POSITIVE_INT.test(value) == (whole and value >= 1)


def test_none_is_an_unset_option_and_a_bool_never_passes_a_rule():
    check_config(Outer(limit=None), where="f")  # the walk skips None (no limit)
    check_config(Outer(limit=2.5), where="f")
    with pytest.raises(ConfigError, match="limit: must be a finite number > 0, got -1.0"):
        check_config(Outer(limit=-1.0), where="f")
    with pytest.raises(ConfigError, match="count: must be a whole number >= 1, got True"):
        check_config(Outer(count=True), where="f")
    check_config(Outer(label=True), where="f")  # no rule: a bool is not a number
    with pytest.raises(ValueError, match="finite low < high"):
        in_range(1.0, 0.0)
    assert str(in_range(0.0, 180.0)) == "a finite number in [0, 180]"
    assert isinstance(rule_of(dataclasses.fields(Outer)[0]), Rule)


def _rule_fields(config, prefix=""):
    """(dotted path, rule, value) of every declared rule below ``config`` at a fixed
    path (dataclass fields, not list items or dict entries)."""
    for f in dataclasses.fields(config):
        path = f"{prefix}.{f.name}" if prefix else f.name
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            yield from _rule_fields(value, path)
        elif rule_of(f) is not None:
            yield path, rule_of(f), value


def _type_of(path: str) -> type:
    owner = Scenario()
    *parents, name = path.split(".")
    for part in parents:
        owner = getattr(owner, part)
    hint = {f.name: f.type for f in dataclasses.fields(owner)}[name]
    return int if "int" in str(hint) and "float" not in str(hint) else float


def _bad_value(path: str, rule: Rule):
    """A value the rule refuses, of the field's number type."""
    candidates = [-1, 0] if _type_of(path) is int else [-1.0, 0.0, 1.5, 200.0, math.inf]
    return next(v for v in candidates if not rule.test(v))


def _yaml(value) -> str:
    return ".inf" if value == math.inf else ".nan" if value != value else repr(value)


def _override(path: str, text: str) -> str:
    """A YAML flow mapping setting the dotted ``path`` to ``text``."""
    for part in reversed(path.split(".")):
        text = f"{{{part}: {text}}}"
    return text


RULE_FIELDS = list(_rule_fields(Scenario()))


def test_the_scenario_declares_rules_on_every_config_of_this_issue():
    paths = {p for p, _, _ in RULE_FIELDS}
    for section in ("sim_skin", "hand", "hardware.interface", "hardware.cia402",
                    "hardware.limits", "hardware.skin_watchdog", "hardware.drive_bus",
                    "autonomy", "autonomy.obstacle", "autonomy.environment",
                    "autonomy.handover", "autonomy.handover.wriggle", "force_laws"):
        assert any(p.startswith(section + ".") for p in paths), section
    assert len(RULE_FIELDS) > 100


@pytest.mark.parametrize("path, rule, value", RULE_FIELDS, ids=[p for p, _, _ in RULE_FIELDS])
def test_every_declared_rule_refuses_a_bad_value_and_nan_at_load(path, rule, value):
    is_list = isinstance(value, list)
    bad = _bad_value(path, rule)
    bad_values = [bad] + ([math.nan] if _type_of(path) is float else [])
    for wrong in bad_values:
        text = "[" + ", ".join([_yaml(wrong), *map(_yaml, value[1:])]) + "]" if is_list \
            else _yaml(wrong)
        where = f"{path}[0]" if is_list else path
        with pytest.raises(ConfigError) as error:
            load_scenario(None, overrides=_override(path, text))
        message = str(error.value)
        expected = "must be a number, got nan" if wrong != wrong else f"must be {rule}"
        assert f"{where}: {expected}" in message and "\n" not in message, message


def _set(scenario, path: str, value) -> None:
    *parents, name = path.split(".")
    owner = scenario
    for part in parents:
        owner = getattr(owner, part)
    setattr(owner, name, value)


@settings(derandomize=True, max_examples=300, deadline=None)
@given(index=st.integers(0, len(RULE_FIELDS) - 1),
       value=st.floats(allow_nan=True, allow_infinity=True))
def test_the_walk_refuses_exactly_what_a_rule_refuses(index, value):
    path, rule, default = RULE_FIELDS[index]
    if _type_of(path) is int:
        value = int(value) if math.isfinite(value) else -1
    scenario = copy.deepcopy(Scenario())
    _set(scenario, path, [value] if isinstance(default, list) else value)
    ok = not (isinstance(value, float) and math.isnan(value)) and rule.test(value)
    if ok:
        check_config(scenario, where="s.yaml")
    else:
        with pytest.raises(ConfigError, match=rf"^s\.yaml: {re.escape(path)}"):
            check_config(scenario, where="s.yaml")


@pytest.mark.parametrize("overrides, message", [
    ("{hand: {script: [{action: tap, lam: 1.5, taps: [0.1]}]}}",
     "hand.script[0].lam: must be a finite number in [0, 1], got 1.5"),
    ("{hand: {script: [{action: hold, duration: -1}]}}",
     "hand.script[0].duration: must be a finite number >= 0, got -1.0"),
    ("{hand: {script: [{action: tap, taps: [.nan]}]}}", "hand.script[0].taps[0]: must be a number"),
    ("{hand: {script: [{action: tap, taps: [0.1, 0.1], breaks: [-0.2]}]}}",
     "hand.script[0].breaks[0]: must be a finite number > 0"),
    ("{hand: {script: [{action: move, position: [0, .inf, 0]}]}}",
     "hand.script[0].position[1]: must be a finite number, got inf"),
    ("{autonomy: {motions: {up: !JointMove {target: [0, 0, 0, 0, 0, 0, 0, 0], speed: -1}}}}",
     "autonomy.motions.up.speed: must be a finite number > 0, got -1.0"),
    ("{autonomy: {motions: {drive: !BaseDrive {v: .inf}}}}",
     "autonomy.motions.drive.v: must be a finite number, got inf"),
    ("{autonomy: {motions: {m: !CartesianMove {distance: 0}}}}",
     "autonomy.motions.m.distance: must be a finite number > 0, got 0.0"),
    ("{autonomy: {motions: {x: !Explore {probes: [{max_distance: -1}]}}}}",
     "autonomy.motions.x.probes[0].max_distance: must be a finite number > 0"),
    ("{autonomy: {motions: {x: !Explore {probes: [{via: [[0, .nan, 0]]}]}}}}",
     "autonomy.motions.x.probes[0].via[0][1]: must be a number, got nan"),
    ("{autonomy: {motions: {w: !Wriggle {cycles: 0}}}}",
     "autonomy.motions.w.cycles: must be a finite number > 0, got 0.0"),
    ("{force_laws: {per_segment: {'12': {p_ref: -1}}}}",
     "force_laws.per_segment.12.p_ref: must be a finite number >= 0"),
    ("{hardware: {skin_bus: {kwargs: {port: .nan}}}}",
     "hardware.skin_bus.kwargs.port: must be a number, got nan"),
])
def test_list_items_dict_entries_and_tagged_motions_fail_with_their_path(overrides, message):
    assert_refused(overrides, message)


def test_configs_built_outside_load_scenario_run_the_same_walk():
    from drake_skin.calibration.config import CalibrationConfig
    from drake_skin.calibration.sim import VirtualUserConfig
    from drake_skin.skin.protocol import TransmitConfig
    from drake_skin.station.emulator import EmulatorConfig
    from drake_skin.station.hardware_config import (
        Cia402RobotConfig,
        DriverLimits,
        HardwareConfig,
        HardwareInterfaceConfig,
    )

    cases = [
        (lambda: EmulatorConfig(record_period=-1.0).check(),
         "EmulatorConfig: record_period: must be a finite number > 0, got -1.0"),
        (lambda: EmulatorConfig(realtime_rate=0.0).check(), "realtime_rate: must be a finite"),
        (lambda: TransmitConfig(keepalive_period=math.nan),
         "TransmitConfig: keepalive_period: must be a number, got nan"),
        (lambda: TransmitConfig(min_interval=0.2, keepalive_period=0.1),
         "min_interval: must be <= keepalive_period (0.1), got 0.2"),
        (lambda: CalibrationConfig(stable_window=0.0).validate("--config"),
         "--config: stable_window: must be a finite number > 0, got 0.0"),
        (lambda: CalibrationConfig(check_points=6).validate("--config"), "check_points: must be"),
        (lambda: VirtualUserConfig(late_probability=1.5).validate("--user"),
         "--user: late_probability: must be a finite number in [0, 1], got 1.5"),
        (lambda: VirtualUserConfig(reaction_time=[0.2, 0.1]).validate(),
         "reaction_time: needs [min, max] with min <= max"),
        (lambda: DriverLimits([0.0], [1.0], [1.0], [math.inf]).arrays(1),
         "driver limits: acceleration[0]: must be a finite number >= 0, got inf"),
        (lambda: DriverLimits([1.0], [0.0], [1.0], [1.0]).arrays(1), "lower 1.0 > upper 0.0"),
        (lambda: HardwareInterfaceConfig(enable_timeout=-2.0).check(),
         "hardware interface: enable_timeout: must be a finite number > 0, got -2.0"),
        (lambda: Cia402RobotConfig(track_width=0.0).check(where="hardware.cia402"),
         "hardware.cia402: track_width: must be a finite number > 0, got 0.0"),
        (lambda: Cia402RobotConfig(heartbeat_timeout=0.01).check(),
         "heartbeat_timeout: must be > heartbeat_period (0.05), is 0.01"),
        (lambda: HardwareConfig(cia402=Cia402RobotConfig(mode=8)).check(where="push.yaml",
                                                                     prefix="hardware"),
         "push.yaml: hardware.cia402.mode: must be one of (3, 9), is 8"),
        (lambda: HardwareConfig(limits=DriverLimits([0.0], [1.0], [1.0], [1.0])).check(),
         "hardware: limits.position_lower: has 1 entries, the driver has 13 joints"),
    ]
    for build, message in cases:
        with pytest.raises(ConfigError) as error:
            build()
        assert message in str(error.value), (message, str(error.value))
    EmulatorConfig().check()
    CalibrationConfig().validate()
    VirtualUserConfig().validate()
    HardwareConfig().check()
    HardwareConfig(driver="my.module:Driver",
                   limits=DriverLimits([0.0], [1.0], [1.0], [1.0])).check()  # its own joints


def test_every_bundled_scenario_and_the_defaults_pass():
    from drake_skin.scenario import bundled_scenarios

    check_config(Scenario(), where="<defaults>")
    assert bundled_scenarios()
    for name in bundled_scenarios():
        scenario = load_scenario(name)  # validate_scenario runs check_config
        scenario.hardware.check(where=name, prefix="hardware")  # and the structure


@pytest.mark.parametrize("loader", [load_skin_layout, load_alphabet, load_mode_config],
                         ids=["layout", "alphabet", "modes"])
@pytest.mark.parametrize("text, message", [
    ("a: 1\n\tb: 2\n", r"YAML syntax: line 2, column 1: found character '\\t'"),
    ("a: [1, 2\n", "YAML syntax: line 2"),
])
def test_malformed_yaml_files_fail_in_one_line_with_the_position(tmp_path, loader, text,
                                                                 message):
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    with pytest.raises(ConfigError, match=message) as error:
        loader(bad)
    assert str(error.value).startswith(str(bad)) and "\n" not in str(error.value)
