"""Sweep specs: a scenario, the fields to vary, and the seeded variants they make.

A spec is a YAML file (``models/sweeps/*.yaml`` are bundled)::

    name: gains
    description: "Push with every pair of push gain and arm gain."
    scenario: push         # a bundled scenario name, or a file (relative: the spec's folder)
    scenario_name: null    # one named scenario of a file holding several (optional)
    seed: 0                # the sweep's seed: every variant's seed and draws follow from it
    variants: 2            # seeded draws (with a grid: per grid point)
    set: {duration: 2.0}   # overrides every variant gets first (optional)
    grid:                  # the full product of these choices (optional)
      force_laws.g_push: [0.5, 1.0, 2.0]
      controller.arm_gain.0: [0.1, 0.2, 0.4]
    vary:                  # one random draw of each per variant (optional)
      hand.script.0.lam: {uniform: [0.2, 0.8]}
      hand.script.0.segment: [19, 20, 24]

A key of ``vary`` / ``grid`` is the dotted path of a scenario field, a list
item by its index (``hand.script.0.segment``: the ``segment`` of the first
step of the hand's script).  A ``vary`` value is a list of choices (one drawn
uniformly) or ``{uniform: [lo, hi]}`` (a number drawn in ``[lo, hi]``, rounded
to 6 significant digits; refused for a whole-number field); a ``grid`` value is
a list of choices.  The sweep has ``variants × (product of the grid's list
lengths)`` variants; variant ``k`` is repeat ``k // G`` of grid point ``k % G``
(``G`` grid points, the last grid path changing fastest), so raising
``variants`` appends variants and keeps the earlier ones.

Each variant's seed and draws come from ``numpy.random.SeedSequence(seed,
spawn_key=(k,))`` alone: variant ``k`` is the same whatever the number of
variants, the workers or the machine.  Its seed becomes the scenario's
``random_seed`` (every random generator of its run).

A variant is the scenario with two override layers (:func:`variant_layers`):
the spec's ``set`` and the variant's values, as YAML text, loaded by
:func:`drake_skin.scenario.load_scenario`, so a bad value gets the scenario's
own one-line error.  A path through a list sets the whole list (YAML overrides
replace lists): the list as the base scenario has it, with the item's field
changed.  ``drake-skin simulate SCENARIO --seed S --set SET --set VALUES``
(:func:`rerun_command`) runs a variant alone.

:func:`load_spec` refuses a malformed spec with a
:class:`~drake_skin.errors.ConfigError` naming the file and the field
(``gains.yaml: grid.force_laws.g_pushh: no such scenario field: force_laws has
no field 'g_pushh'``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import shlex
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydrake.common.yaml import yaml_load

from drake_skin.errors import ConfigError, config_error_from
from drake_skin.resources import MODELS_DIR
from drake_skin.scenario import Scenario, bundled_scenarios, load_scenario

__all__ = [
    "SWEEPS_DIR", "Choices", "SweepSpec", "Uniform", "Variant", "bundled_sweeps", "load_spec",
    "load_variant", "rerun_command", "variant", "variant_layers", "variants",
]

#: The bundled sweep specs, one YAML file each.
SWEEPS_DIR: Path = MODELS_DIR / "sweeps"

#: The fields a spec may have.
SPEC_FIELDS = ("name", "description", "scenario", "scenario_name", "seed", "variants", "set",
               "vary", "grid")

#: Significant digits a uniform draw keeps (the CSV and the rerun command show it exactly).
UNIFORM_DIGITS = 6


@dataclass(frozen=True)
class Uniform:
    """A number drawn uniformly in ``[low, high]``."""

    low: float
    high: float


@dataclass(frozen=True)
class Choices:
    """One of ``values``, drawn with equal chances (``vary``) or each in turn (``grid``)."""

    values: tuple


@dataclass
class SweepSpec:
    """A parsed and checked sweep spec (the module docstring)."""

    source: str  # the spec's file, as errors name it
    name: str
    description: str
    scenario: str  # a bundled scenario's name, or an absolute file path
    scenario_name: str | None
    seed: int
    variants: int  # seeded draws per grid point
    set: dict = field(default_factory=dict)  # overrides every variant gets first
    vary: dict[str, Uniform | Choices] = field(default_factory=dict)
    grid: dict[str, Choices] = field(default_factory=dict)
    # The scenario with ``set`` applied (what the paths are checked against).
    base: Scenario = field(default_factory=Scenario, repr=False, compare=False)

    @property
    def paths(self) -> list[str]:
        """The varied fields: the grid's, then vary's (the CSV's columns)."""
        return [*self.grid, *self.vary]

    @property
    def grid_points(self) -> int:
        return math.prod(len(c.values) for c in self.grid.values())

    @property
    def total(self) -> int:
        """The number of variants."""
        return self.grid_points * self.variants

    @property
    def set_text(self) -> str | None:
        """``set`` as YAML text (None when empty)."""
        return json.dumps(self.set) if self.set else None

    def fingerprint(self) -> str:
        """What makes the variants: every field but ``variants`` (raising it extends
        a sweep), and the base scenario as run.  Resuming into a folder needs the same."""
        from drake_skin.run.scenario_yaml import scenario_yaml

        content = {"scenario": self.scenario, "scenario_name": self.scenario_name,
                   "seed": self.seed, "set": self.set,
                   "vary": {p: _describe(c) for p, c in self.vary.items()},
                   "grid": {p: _describe(c) for p, c in self.grid.items()},
                   "base": scenario_yaml(self.base)}
        return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:16]


def _describe(choice: Uniform | Choices) -> Any:
    return {"uniform": [choice.low, choice.high]} if isinstance(choice, Uniform) \
        else list(choice.values)


@dataclass(frozen=True)
class Variant:
    """One variant of a sweep: its index, seed and values, and the overrides that set them."""

    index: int
    seed: int
    values: dict[str, Any]  # dotted path → value, in SweepSpec.paths order
    overrides: str  # YAML (JSON) text setting the values (not the seed)


# --------------------------------------------------------------------------- loading


def bundled_sweeps() -> dict[str, Path]:
    """Name → file of every sweep spec shipped with the package."""
    return {p.stem: p for p in sorted(SWEEPS_DIR.glob("*.yaml"))}


def _fail(where: str, fld: str | None, message: str) -> None:
    raise ConfigError(message, where=where, field=fld)


def _number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) \
        and math.isfinite(value)


def _whole(value, where: str, fld: str, *, least: int) -> int:
    if not (_number(value) and float(value).is_integer() and value >= least):
        _fail(where, fld, f"must be a whole number >= {least}, got {value!r}")
    return int(value)


def load_spec(spec: str | Path) -> SweepSpec:
    """Load and check a sweep spec: a file, or the name of a bundled one (``"gains"``)."""
    path = Path(spec)
    if not path.exists() and path.suffix == "" and str(spec) in bundled_sweeps():
        path = bundled_sweeps()[str(spec)]
    where = str(spec)
    if not path.is_file():
        _fail(where, None, "file not found (and not a bundled sweep name: "
              + ", ".join(bundled_sweeps()) + ")")
    try:
        data = yaml_load(filename=str(path))
    except Exception as exc:  # YAML syntax
        raise config_error_from(exc, where=where) from None
    if not isinstance(data, dict):
        _fail(where, None, f"must be a mapping of {', '.join(SPEC_FIELDS)}")
    unknown = [k for k in data if k not in SPEC_FIELDS]
    if unknown:
        _fail(where, str(unknown[0]), f"unknown field; a spec has {', '.join(SPEC_FIELDS)}")
    scenario = data.get("scenario")
    if not isinstance(scenario, str) or not scenario:
        _fail(where, "scenario", "needs a bundled scenario name or a scenario file")
    if scenario not in bundled_scenarios() or Path(scenario).suffix:
        file = Path(scenario).expanduser()
        file = file if file.is_absolute() else path.resolve().parent / file
        if not file.is_file():
            _fail(where, "scenario", f"no file {file} and no bundled scenario {scenario!r} "
                  f"({', '.join(bundled_scenarios())})")
        scenario = str(file)
    scenario_name = data.get("scenario_name")
    if scenario_name is not None and not isinstance(scenario_name, str):
        _fail(where, "scenario_name", f"must be a name, got {scenario_name!r}")
    for key in ("name", "description"):
        if not isinstance(data.get(key, ""), str):
            _fail(where, key, f"must be text, got {data[key]!r}")
    overrides = data.get("set") or {}
    if not isinstance(overrides, dict):
        _fail(where, "set", f"must be a mapping of scenario overrides, got {overrides!r}")
    try:
        base = load_scenario(scenario, scenario_name=scenario_name,
                             overrides=[json.dumps(overrides)] if overrides else None,
                             override_names=[f"{where}: set"] if overrides else None)
    except ConfigError as exc:
        if exc.where == f"{where}: set":
            raise ConfigError(exc.message, where=where, item=exc.item,
                              field=f"set.{exc.field}" if exc.field else "set") from None
        raise
    vary = _parse_choices(data.get("vary"), "vary", where, base, uniform=True)
    grid = _parse_choices(data.get("grid"), "grid", where, base, uniform=False)
    both = sorted(set(vary) & set(grid))
    if both:
        _fail(where, f"vary.{both[0]}", "is in grid too: vary a field in one of them")
    return SweepSpec(
        source=where, name=data.get("name") or path.stem, description=data.get("description", ""),
        scenario=scenario, scenario_name=scenario_name,
        seed=_whole(data.get("seed", 0), where, "seed", least=0),
        variants=_whole(data.get("variants", 1), where, "variants", least=1),
        set=overrides, vary=vary, grid=grid, base=base)


def _parse_choices(section, name: str, where: str, base: Scenario, *,
                   uniform: bool) -> dict:
    if section is None:
        return {}
    if not isinstance(section, dict):
        _fail(where, name, "must be a mapping of dotted scenario paths to choices")
    out = {}
    for path, spec in section.items():
        fld = f"{name}.{path}"
        leaf = _walk(base, str(path), where, fld)
        if isinstance(spec, dict) and uniform:
            if set(spec) != {"uniform"}:
                _fail(where, fld, f"must be a list of choices or {{uniform: [lo, hi]}}, "
                      f"got {spec!r}")
            bounds = spec["uniform"]
            if not (isinstance(bounds, list) and len(bounds) == 2 and all(map(_number, bounds))
                    and bounds[0] <= bounds[1]):
                _fail(where, f"{fld}.uniform", f"needs [lo, hi], finite, lo <= hi, got {bounds!r}")
            if isinstance(leaf, bool) or not isinstance(leaf, float):
                kind = "a whole number" if isinstance(leaf, int) and not isinstance(leaf, bool) \
                    else f"not a number ({type(leaf).__name__})"
                _fail(where, fld, f"the field is {kind}: give a list of choices, not uniform")
            out[str(path)] = Uniform(float(bounds[0]), float(bounds[1]))
        elif isinstance(spec, list):
            if not spec:
                _fail(where, fld, "needs at least one choice")
            out[str(path)] = Choices(tuple(spec))
        else:
            want = "a list of choices or {uniform: [lo, hi]}" if uniform else "a list of choices"
            _fail(where, fld, f"must be {want}, got {spec!r}")
    return out


def _field_names(node) -> list[str] | None:
    if dataclasses.is_dataclass(node) and not isinstance(node, type):
        return [f.name for f in dataclasses.fields(node)]
    fields = getattr(type(node), "__fields__", None)  # Drake's config structs
    return [f.name for f in fields] if fields is not None else None


def _walk(base: Scenario, path: str, where: str, fld: str):
    """The value at dotted ``path`` of ``base``; a ConfigError when there is none."""
    parts = path.split(".")
    if not path or any(p == "" for p in parts):
        _fail(where, fld, "needs a dotted scenario path like hand.script.0.segment")
    if parts[0] == "random_seed":
        _fail(where, fld, "is each variant's own seed (the spec's seed sets them): not varied")
    node, walked = base, "the scenario"
    for part in parts:
        names = _field_names(node)
        if names is not None:
            if part not in names:
                _fail(where, fld, f"no such scenario field: {walked} has no field {part!r}")
            node = getattr(node, part)
        elif isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                _fail(where, fld, f"no such scenario field: {walked} has {len(node)} items, "
                      f"index 0..{len(node) - 1} (got {part!r})")
            node = node[int(part)]
        elif isinstance(node, dict):
            if part not in node:
                _fail(where, fld, f"no such scenario field: {walked} has no entry {part!r}")
            node = node[part]
        else:
            _fail(where, fld, f"no such scenario field: {walked} is a value, it has no {part!r}")
        walked = part if walked == "the scenario" else f"{walked}.{part}"
    return node


# --------------------------------------------------------------------------- variants


def _rounded(x: float, low: float, high: float) -> float:
    return min(max(float(f"{x:.{UNIFORM_DIGITS}g}"), low), high)


def variant(spec: SweepSpec, index: int) -> Variant:
    """Variant ``index`` of ``spec`` (0 <= index < spec.total): its seed, values, overrides."""
    if not 0 <= index < spec.total:
        raise ValueError(f"variant index {index} outside 0..{spec.total - 1}")
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(index,)))
    seed = int(rng.integers(0, 2**31 - 1))
    values: dict[str, Any] = {}
    point = index % spec.grid_points
    sizes = [len(c.values) for c in spec.grid.values()]
    picks = []
    for size in reversed(sizes):  # the last grid path changes fastest
        point, pick = divmod(point, size)
        picks.append(pick)
    for (path, choice), pick in zip(spec.grid.items(), reversed(picks), strict=True):
        values[path] = choice.values[pick]
    for path, choice in spec.vary.items():
        if isinstance(choice, Uniform):
            values[path] = _rounded(rng.uniform(choice.low, choice.high), choice.low, choice.high)
        else:
            values[path] = choice.values[int(rng.integers(len(choice.values)))]
    return Variant(index=index, seed=seed, values=values,
                   overrides=json.dumps(override_tree(spec.base, values)))


def variants(spec: SweepSpec, indices: Iterable[int] | None = None) -> list[Variant]:
    """The variants ``indices`` of ``spec`` (default: all of them, in order)."""
    return [variant(spec, k) for k in (range(spec.total) if indices is None else indices)]


def _tree(value) -> Any:
    """A scenario value as plain YAML data (dataclasses and Drake structs as mappings)."""
    names = _field_names(value)
    if names is not None:
        return {n: _tree(getattr(value, n)) for n in names}
    if isinstance(value, list | tuple):
        return [_tree(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _tree(v) for k, v in value.items()}
    return value


def _pruned(tree: dict, item) -> dict:
    """A list item's mapping without the fields at their defaults (a loaded list item
    starts from its type's defaults)."""
    try:
        default = _tree(type(item)())
    except TypeError:  # no default constructor: keep every field
        return tree
    return {k: v for k, v in tree.items() if k not in default or default[k] != v}


def override_tree(base: Scenario, values: Mapping[str, Any]) -> dict:
    """The override mapping that sets each dotted path of ``values`` on ``base``.

    Mappings (dataclasses, Drake structs, dicts) merge in YAML overrides, so a
    path through them becomes nested mappings; a list is replaced whole, so a
    path through one carries the whole list of ``base`` with the item changed.
    """
    tree: dict = {}
    lists: list[tuple[list, list]] = []  # (the list's tree, the base's list) to prune
    for path, value in values.items():
        parts = path.split(".")
        node, obj, copied = tree, base, False
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            if copied:  # inside a copied list: plain data all the way
                key = int(part) if isinstance(node, list) else part
                if last:
                    node[key] = value
                else:
                    if isinstance(node, dict) and key not in node:
                        node[key] = {}
                    node = node[key]
                continue
            obj = obj[int(part)] if isinstance(obj, list) else (
                obj[part] if isinstance(obj, dict) else getattr(obj, part))
            if last:
                node[part] = value
            elif isinstance(obj, list):
                if part not in node:
                    node[part] = _tree(obj)
                    lists.append((node[part], obj))
                node, copied = node[part], True
            else:
                node = node.setdefault(part, {})
    for items, originals in lists:
        for k, item in enumerate(originals):
            if isinstance(items[k], dict) and _field_names(item) is not None:
                items[k] = _pruned(items[k], item)
    return tree


def variant_layers(spec: SweepSpec, v: Variant) -> tuple[list[str], list[str]]:
    """The override layers of variant ``v`` and their names: the spec's ``set``, then
    the variant's values with its seed (errors name ``SPEC: variant K``)."""
    seeded = json.dumps({**json.loads(v.overrides), "random_seed": v.seed})
    layers, names = [seeded], [f"{spec.source}: variant {v.index}"]
    if spec.set:
        layers.insert(0, spec.set_text)
        names.insert(0, f"{spec.source}: set")
    return layers, names


def load_variant(spec: SweepSpec, v: Variant) -> Scenario:
    """The scenario of variant ``v``: its layers loaded and validated (ConfigError)."""
    layers, names = variant_layers(spec, v)
    return load_scenario(spec.scenario, scenario_name=spec.scenario_name, overrides=layers,
                         override_names=names)


def rerun_command(spec: SweepSpec, v: Variant, *, out: str | None = None) -> str:
    """The shell command that runs variant ``v`` alone (``drake-skin simulate ...``)."""
    words = ["drake-skin", "simulate", spec.scenario]
    if spec.scenario_name:
        words += ["--scenario-name", spec.scenario_name]
    words += ["--seed", str(v.seed)]
    if spec.set:
        words += ["--set", spec.set_text]
    words += ["--set", v.overrides]
    if out is not None:
        words += ["--out", out]
    return shlex.join(words)


def value_text(value: Any) -> str:
    """A varied value as the CSV holds it (numbers exactly, lists and mappings as JSON)."""
    if isinstance(value, str):
        return value
    return json.dumps(value)

