"""Declared field checks (drake_skin.checks) and the YAML error messages (errors.py)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drake_skin.checks import NON_NEGATIVE, NON_NEGATIVE_INT, POSITIVE, check_config, checked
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


def test_every_bundled_scenario_and_the_defaults_pass():
    from drake_skin.scenario import bundled_scenarios

    check_config(Scenario(), where="<defaults>")
    for name in bundled_scenarios():
        load_scenario(name)  # validate_scenario runs check_config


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
