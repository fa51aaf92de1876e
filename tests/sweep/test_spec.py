"""Sweep specs: parsing, one-line errors, and the seeded variants they make."""

import itertools
import json
import math
import shlex
from collections import Counter

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drake_skin.errors import ConfigError
from drake_skin.scenario import load_scenario
from drake_skin.sweep.spec import (
    Choices,
    SweepSpec,
    Uniform,
    bundled_sweeps,
    load_spec,
    load_variant,
    override_tree,
    rerun_command,
    variant,
    variants,
)

PUSH = load_scenario("push")

#: Float fields of push (uniform draws), and their base values.
FLOAT_PATHS = ("force_laws.g_push", "hand.script.0.lam", "hand.script.0.alpha",
               "hand.script.2.duration", "controller.arm_gain.0", "hand.stiffness")


def spec_of(*, grid=None, vary=None, variants=1, seed=0, set_=None) -> SweepSpec:
    base = load_scenario("push", overrides=[json.dumps(set_)]) if set_ else PUSH
    return SweepSpec(source="test.yaml", name="test", description="", scenario="push",
                     scenario_name=None, seed=seed, variants=variants, set=set_ or {},
                     vary=vary or {}, grid=grid or {}, base=base)


def write(tmp_path, text: str):
    path = tmp_path / "spec.yaml"
    path.write_text(text)
    return path


# --------------------------------------------------------------------------- bundled


def test_the_bundled_specs_load_and_every_variant_is_a_valid_scenario():
    specs = {name: load_spec(name) for name in bundled_sweeps()}
    assert set(specs) >= {"skin_envelope", "gains"}
    gains, envelope = specs["gains"], specs["skin_envelope"]
    assert gains.total == 3 * 3 * 2
    assert envelope.grid["hand.script.0.segment"].values == tuple(range(11, 43))
    assert envelope.total == 32 * envelope.variants
    for v in variants(gains):
        scenario = load_variant(gains, v)
        assert scenario.force_laws.g_push == v.values["force_laws.g_push"]
        assert scenario.controller.arm_gain == [v.values["controller.arm_gain.0"]]
        assert scenario.random_seed == v.seed
    for v in variants(envelope, range(0, envelope.total, 7)):
        scenario = load_variant(envelope, v)
        step = scenario.hand.script[0]
        assert (step.segment, step.lam, step.alpha) == (
            v.values["hand.script.0.segment"], v.values["hand.script.0.lam"],
            v.values["hand.script.0.alpha"])
        assert [c.name for c in scenario.checks] == [c["name"] for c in envelope.set["checks"]]


def test_a_path_through_a_list_changes_only_that_item():
    spec = spec_of(vary={"hand.script.0.segment": Choices((19,))})
    v = variant(spec, 0)
    scenario = load_variant(spec, v)
    assert scenario.hand.script[0].segment == 19
    assert scenario.hand.script[1:] == PUSH.hand.script[1:]
    changed = scenario.hand.script[0]
    assert (changed.action, changed.lam, changed.standoff, changed.duration) == (
        "approach", 0.5, 0.02, 0.3)
    # The list is carried whole (YAML overrides replace lists), its items pruned to
    # the fields off their defaults.
    tree = override_tree(PUSH, v.values)
    assert len(tree["hand"]["script"]) == len(PUSH.hand.script)
    assert tree["hand"]["script"][3] == {}  # push's hold step: all defaults


def test_the_rerun_command_loads_the_same_scenario(tmp_path):
    from drake_skin.cli import make_parser
    from drake_skin.cli.simulate import load_for_run
    from drake_skin.run.scenario_yaml import scenario_yaml

    spec = spec_of(grid={"force_laws.g_push": Choices((0.5, 2.0))},
                   vary={"hand.script.0.lam": Uniform(0.2, 0.8)}, variants=2,
                   set_={"duration": 0.5})
    for v in variants(spec):
        words = shlex.split(rerun_command(spec, v, out=str(tmp_path)))
        assert words[:3] == ["drake-skin", "simulate", "push"]
        args = make_parser().parse_args(words[1:])
        assert scenario_yaml(load_for_run(args)) == scenario_yaml(load_variant(spec, v))


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize(("text", "field", "message"), [
    ("scenario: push\nvary: {force_laws.g_pushh: [1.0]}\n", "vary.force_laws.g_pushh",
     "force_laws has no field 'g_pushh'"),
    ("scenario: push\nvary: {hand.script.9.lam: [0.5]}\n", "vary.hand.script.9.lam",
     "hand.script has 5 items"),
    ("scenario: push\ngrid: {duration.x: [1.0]}\n", "grid.duration.x", "is a value"),
    ("scenario: push\nvary: {hand.script.0.segment: {uniform: [1, 40]}}\n",
     "vary.hand.script.0.segment", "whole number: give a list of choices"),
    ("scenario: push\nvary: {duration: {uniform: [2.0, 1.0]}}\n", "vary.duration.uniform",
     "lo <= hi"),
    ("scenario: push\nvary: {duration: []}\n", "vary.duration", "at least one choice"),
    ("scenario: push\ngrid: {duration: {uniform: [1, 2]}}\n", "grid.duration",
     "a list of choices"),
    ("scenario: push\nvary: {duration: [1.0]}\ngrid: {duration: [2.0]}\n", "vary.duration",
     "in grid too"),
    ("scenario: push\nvary: {random_seed: [1, 2]}\n", "vary.random_seed", "own seed"),
    ("scenario: push\nvariants: 0\n", "variants", "whole number >= 1"),
    ("scenario: push\nseed: -3\n", "seed", "whole number >= 0"),
    ("scenario: push\nvariantz: 3\n", "variantz", "unknown field"),
    ("vary: {duration: [1.0]}\n", "scenario", "needs a bundled scenario"),
    ("scenario: no_such_scenario\n", "scenario", "no bundled scenario 'no_such_scenario'"),
    ("scenario: push\nset: {duration: -1.0}\n", "set.duration", "must be a finite number > 0"),
    ("scenario: push\nset: {hand: {radiuss: 1}}\n", None, "radiuss"),
    ("scenario: push\nvary: {duration: [1.0\n", None, "YAML syntax: line"),
])
def test_a_bad_spec_is_one_line_naming_the_file_and_the_field(tmp_path, text, field, message):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_spec(path)
    error = info.value
    assert message in str(error)
    assert "\n" not in str(error)
    assert str(error).startswith(str(path))
    if field is not None:
        assert error.field == field


def test_a_missing_spec_names_the_bundled_ones():
    with pytest.raises(ConfigError, match="not a bundled sweep name: .*gains"):
        load_spec("no_such_sweep")


def test_a_scenario_file_is_found_beside_the_spec(tmp_path):
    (tmp_path / "mine.yaml").write_text("name: mine\nduration: 0.5\n")
    spec = load_spec(write(tmp_path, "scenario: mine.yaml\nvary: {duration: [0.4, 0.6]}\n"))
    assert spec.scenario == str(tmp_path / "mine.yaml")
    assert spec.base.name == "mine"


def test_an_invalid_value_is_the_variants_own_error_not_the_specs(tmp_path):
    spec = load_spec(write(tmp_path, "scenario: push\ngrid: {hand.script.0.lam: [0.5, 1.5]}\n"))
    good, bad = variants(spec)
    assert load_variant(spec, good).hand.script[0].lam == 0.5
    with pytest.raises(ConfigError) as info:
        load_variant(spec, bad)
    assert str(info.value) == (f"{tmp_path / 'spec.yaml'}: variant 1: hand.script[0].lam: "
                               "must be a finite number in [0, 1], got 1.5")


# --------------------------------------------------------------------------- properties

choice_lists = st.lists(st.floats(0.05, 5.0), min_size=1, max_size=4, unique=True)


@st.composite
def sweeps(draw):
    paths = draw(st.lists(st.sampled_from(FLOAT_PATHS), min_size=0, max_size=4, unique=True))
    split = draw(st.integers(0, len(paths)))
    grid = {p: Choices(tuple(draw(choice_lists))) for p in paths[:split]}
    vary = {}
    for p in paths[split:]:
        if draw(st.booleans()):
            low = draw(st.floats(0.05, 2.0))
            vary[p] = Uniform(low, low + draw(st.floats(0.0, 3.0)))
        else:
            vary[p] = Choices(tuple(draw(choice_lists)))
    return spec_of(grid=grid, vary=vary, variants=draw(st.integers(1, 4)),
                   seed=draw(st.integers(0, 2**32)))


@given(sweeps())
def test_the_grid_is_the_full_product_times_the_draws(spec):
    size = math.prod(len(c.values) for c in spec.grid.values())
    assert spec.total == size * spec.variants
    made = variants(spec)
    assert [v.index for v in made] == list(range(spec.total))
    points = Counter(tuple(v.values[p] for p in spec.grid) for v in made)
    if spec.grid:
        distinct = set(itertools.product(*(c.values for c in spec.grid.values())))
        assert set(points) == distinct
    assert all(n == spec.variants * size // len(points) for n in points.values())


@given(sweeps())
def test_draws_are_within_their_bounds_and_seeds_valid(spec):
    for v in variants(spec):
        assert list(v.values) == spec.paths
        assert 0 <= v.seed < 2**31
        for path, choice in spec.vary.items():
            if isinstance(choice, Uniform):
                assert choice.low <= v.values[path] <= choice.high
            else:
                assert v.values[path] in choice.values


@given(sweeps(), st.integers(1, 3))
def test_a_variant_depends_only_on_the_seed_and_its_index(spec, more):
    again = variants(spec)
    assert variants(spec) == again  # deterministic
    longer = spec_of(grid=spec.grid, vary=spec.vary, variants=spec.variants + more,
                     seed=spec.seed)
    assert variants(longer)[:spec.total] == again  # more draws append
    if spec.total > 1:
        assert len({v.seed for v in again}) > 1
    other = spec_of(grid=spec.grid, vary=spec.vary, variants=spec.variants, seed=spec.seed + 1)
    assert [v.seed for v in variants(other)] != [v.seed for v in again]


names = st.text("abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12)


@given(st.sampled_from(["", "hand.", "force_laws.", "controller.", "hand.script.0."]), names)
def test_a_path_that_does_not_exist_is_refused(prefix, name):
    from drake_skin.sweep.spec import _field_names, _walk

    owner = _walk(PUSH, prefix[:-1], "t", "f") if prefix else PUSH
    if name in (_field_names(owner) or []):
        return  # a real field: nothing to refuse
    with pytest.raises(ConfigError, match="no such scenario field|own seed"):
        _walk(PUSH, prefix + name, "t.yaml", "vary." + prefix + name)
