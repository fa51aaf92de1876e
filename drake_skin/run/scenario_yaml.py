"""A scenario as the YAML that loads back to it: ``drake-skin scenarios show``, ``scenario.yaml``.

:func:`scenario_yaml` writes every field of a (merged, validated) scenario with
``pydrake.common.yaml.yaml_dump_typed``; its file names (``PATH_FIELDS``) are
made absolute first, so the text loads back to the same scenario from any
folder, as a file or as ``--set`` overrides.  This module imports nothing of
the systems, so printing a scenario stays quick.
"""

from __future__ import annotations

import copy
import operator
from pathlib import Path

from pydrake.common.yaml import yaml_dump_typed

from drake_skin.scenario import PATH_FIELDS, Scenario, resolve_model_path

__all__ = ["scenario_yaml", "write_scenario_yaml", "with_absolute_paths"]


def with_absolute_paths(scenario: Scenario) -> Scenario:
    """A copy of ``scenario`` with absolute file names (a relative one: in the bundled models/)."""
    out = copy.deepcopy(scenario)
    for dotted in PATH_FIELDS:
        head, name = dotted.rsplit(".", 1)
        owner = operator.attrgetter(head)(out)
        setattr(owner, name, str(resolve_model_path(getattr(owner, name))))
    return out


def scenario_yaml(scenario: Scenario, *, header: str | None = None) -> str:
    """Every field of ``scenario`` as YAML (file names absolute); ``header`` as a comment."""
    text = yaml_dump_typed(with_absolute_paths(scenario))
    if header:
        text = "".join(f"# {line}".rstrip() + "\n" for line in header.splitlines()) + text
    return text


def write_scenario_yaml(scenario: Scenario, path: str | Path) -> Path:
    """Write :func:`scenario_yaml` of ``scenario`` to ``path`` (a run's ``scenario.yaml``)."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(scenario_yaml(scenario, header=(
        f"The scenario {scenario.name!r} as this run used it, every layer applied.\n"
        f"drake-skin simulate {out.name} runs it; load_scenario({out.name!r}) loads it.")),
        encoding="utf-8")
    return out
