"""The command line: subcommands run, write their outputs, and fail in one line."""

import json
import shutil
import xml.etree.ElementTree as ET

import pytest

from drake_skin.cli import SUBCOMMANDS, main


def test_help_on_every_command(capsys):
    for module in (None, *SUBCOMMANDS):
        argv = ["--help"] if module is None else [module.__name__.rsplit(".", 1)[1], "--help"]
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 0
        assert "usage: drake-skin" in capsys.readouterr().out


def test_simulate_default_writes_summary(tmp_path, capsys):
    assert main(["simulate", "--duration", "0.2", "--out", str(tmp_path), "--no-progress"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["sim_duration_s"] == pytest.approx(0.2)
    assert summary["wall_time_s"] > 0 and summary["real_time_factor"] > 0
    assert set(summary["final_configuration"]) >= {"base_x", "arm_joint1", "finger_left_joint"}
    assert json.loads(capsys.readouterr().out)["scenario"] == "default"


def test_scenarios_lists_every_bundled_one(capsys):
    from drake_skin.scenario import bundled_scenarios

    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == list(bundled_scenarios())
    assert all(len(line.split(maxsplit=1)) == 2 for line in lines)


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz dot is not installed")
def test_diagram_writes_a_valid_svg(tmp_path):
    out = tmp_path / "controller.svg"
    assert main(["diagram", "--part", "controller", "--out", str(out)]) == 0
    root = ET.parse(out).getroot()
    assert root.tag.endswith("svg")
    text = out.read_text()
    for system in ("SegmentMapper", "ModeManager", "LinkWrenchAggregator",
                   "JacobianTransposeTorque", "ReactiveController"):
        assert system in text


@pytest.mark.parametrize("content, field", [
    ("duration: -1\n", "duration"),
    ("robot: {arm_positions: [1, 2, 3]}\n", "arm_positions"),
    ("not_a_field: 3\n", "not_a_field"),
    ("hand: {enabled: true, script: [{action: jump}]}\n", "action"),
])
def test_bad_scenarios_fail_in_one_line(tmp_path, capsys, content, field):
    bad = tmp_path / "bad.yaml"
    bad.write_text(content)
    code = main(["simulate", str(bad), "--out", str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 1
    assert len(err.splitlines()) == 1 and err.startswith("error: ")
    assert str(bad) in err or "<" in err
    assert field in err


def test_missing_scenario_file_fails_in_one_line(capsys):
    assert main(["simulate", "/nonexistent.yaml", "--no-progress"]) == 1
    assert capsys.readouterr().err.startswith("error: /nonexistent.yaml")
