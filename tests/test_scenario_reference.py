"""The generated scenario reference: docs/scenario_reference.md is what the source says."""

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from drake_skin.checks import POSITIVE, check_config, checked, rule_of
from drake_skin.scenario import Scenario
from drake_skin.scenario_reference import field_comments, main, scenario_reference

DOC = Path(__file__).resolve().parents[1] / "docs" / "scenario_reference.md"


def test_the_committed_reference_is_the_generated_one():
    assert DOC.read_text() == scenario_reference(), (
        "docs/scenario_reference.md is out of date: run "
        "`python -m drake_skin.scenario_reference > docs/scenario_reference.md`")


def test_the_module_prints_the_reference(capsys):
    main()
    assert capsys.readouterr().out == scenario_reference()


def _rows() -> dict[str, list[str]]:
    """Dotted path -> the cells (type, default, rule, description) of its row."""
    rows = {}
    for line in scenario_reference().splitlines():
        if not line.startswith("| `"):
            continue
        cells = [c.strip().replace("\\|", "|") for c in line.strip("|").split(" | ")]
        for path in cells[0].split("<br>"):
            rows[path.strip("`")] = cells[1:]
    return rows


def _fields(config, prefix=""):
    for f in dataclasses.fields(config):
        path = f"{prefix}.{f.name}" if prefix else f.name
        yield path, f
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            yield from _fields(value, path)


def test_every_field_has_a_row_with_its_declared_rule():
    rows = _rows()
    paths = list(_fields(Scenario()))
    assert len(paths) > 200
    for path, f in paths:
        assert path in rows, path
        rule = rule_of(f)
        if rule is not None:
            assert rule.text in rows[path][2], (path, rows[path])
    # Fields of list items, dict entries and tagged motions, under their placeholders.
    assert "a finite number in [0, 1]" in rows["hand.script[].lam"][2]
    assert rows["force_laws.per_link.<key>.g_push"][2] == "null, or a finite number > 0"
    # The default where the scenario has one, a list item's own where it has none.
    assert rows["modes.phases[].modes.default"][1] == (
        "`PUSH` at `modes.initial`<br>`\"\"` at `modes.phases[].modes`")


def test_motion_and_force_law_gains_read_positive_and_finite():
    rows = _rows()
    for path in ("force_laws.g_push", "force_laws.g_pull", "controller.arm_gain",
                 "autonomy.tracking_gain", "autonomy.posture_gain", "autonomy.orientation_gain",
                 "autonomy.motions.<key>.speed", "autonomy.motions.<key>.acceleration",
                 "autonomy.motions.<key>.force_gain", "self_collision.force_max"):
        assert rows[path][2].removeprefix("each: ") == "a finite number > 0", path


def test_defaults_are_the_scenarios():
    rows = _rows()
    check_config(Scenario(), where="<defaults>")
    assert rows["hardware.interface.feedback_timeout"][1] == "`0.25`"  # the scenario's, not 0.1
    assert rows["hardware.drive_bus.bitrate"][1] == (
        "`1000000` at `hardware.cia402.bus`<br>`null` at `hardware.drive_bus`, "
        "`hardware.skin_bus`")
    # Drake's structs: what we set, not Drake's own defaults (they change with Drake).
    assert rows["plant_config"][1].startswith("`{time_step: 0.001, ")


@dataclass
class _Inner:
    x: float = 0.0


@dataclass
class _Sample:
    """A sample config."""

    # Speed [m/s] and acceleration [m/s^2] (shared by the two).
    speed: float = 1.0
    acceleration: float = 2.0
    gain: float = checked(POSITIVE, default=1.0)  # [1/s] at the end of the line

    # Above the field,
    # on two lines.
    both: list[float] = field(
        default_factory=list)  # and after it
    inner: list[_Inner] = field(default_factory=list)
    label: str = ""


def test_comments_are_read_from_the_source():
    assert field_comments(_Sample) == {
        "speed": "Speed [m/s] and acceleration [m/s^2] (shared by the two).",
        "acceleration": "Speed [m/s] and acceleration [m/s^2] (shared by the two).",
        "gain": "[1/s] at the end of the line",
        "both": "Above the field, on two lines. and after it",
        "inner": "",  # holds configs: shares no plain field's comment
        "label": "",  # below a field holding configs
    }
