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
    # The start (building, the warm-up steps) and any compiling are timed apart.
    assert summary["startup_s"] > 0 and summary["compile_time_s"] >= 0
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
    # Unsafe settings: refused at load, with the dotted field.
    ("controller: {arm_gain: [-5]}\n", "controller.arm_gain[0]: must be a finite number > 0"),
    ("controller: {arm_gain: [.nan]}\n", "controller.arm_gain[0]: must be a number, got nan"),
    ("controller: {base_k_v: .nan}\n", "controller.base_k_v: must be a number"),
    ("force_laws: {g_push: -1}\n", "force_laws.g_push: must be a finite number > 0"),
    ("force_laws: {per_link: {arm_link3: {g_pull: 0}}}\n", "force_laws.per_link.arm_link3.g_pull"),
    ("obstacles: [{friction: -1}]\n", "obstacles[0].friction: must be a finite number >= 0"),
    ("random_seed: -3\n", "random_seed: must be a whole number >= 0"),
    ("self_collision: {d_min: 0}\n", "self_collision.d_min"),
    ("hand: {enabled: true, script: [{action: tap, segment: 24, lam: .nan}]}\n",
     "hand.script[0].lam: must be a number"),
    # Wrong types and YAML syntax: the field, or the line and column.
    ("duration: abc\n", "duration: could not convert string to float: 'abc'"),
    ("robot: {base_pose: [0, 0, x]}\n", "robot.base_pose[2]"),
    ("duration: 1\n\tname: x\n", "line 2, column 1"),
    ("duration: [1\n", "YAML syntax"),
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


@pytest.mark.parametrize("options, message", [
    (["--duration", "-1"], "--duration: duration: must be a positive number of seconds"),
    (["--duration", "nan"], "--duration: duration: must be a number, got nan"),
    (["--seed", "-2"], "--seed: random_seed: must be a whole number >= 0"),
    (["--set", "{duration: "], "<overrides>: YAML syntax: line 1"),
    (["--set", "{duration: 0.1}", "--set", "{controller: {period: -1}}"],
     "+ <overrides>: controller.period: must be a finite number > 0"),
])
def test_bad_options_fail_in_one_line(tmp_path, capsys, options, message):
    code = main(["simulate", "--out", str(tmp_path / "out"), "--no-progress", *options])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1
    assert err.startswith("error: ") and message in err, err
    assert not (tmp_path / "out" / "summary.json").exists()


def test_repeated_set_options_compose_in_order(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["simulate", "--out", str(out), "--no-progress", "--no-recording",
                 "--set", "{duration: 0.05, random_seed: 1}", "--set", "{random_seed: 4}",
                 "--set", "{controller: {arm_gain: [0.3]}}"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sim_duration_s"] == pytest.approx(0.05)
    assert summary["random_seed"] == 4


def test_a_closed_output_pipe_ends_quietly():
    import subprocess
    import sys

    # python -c "...main(['scenarios'])" | a reader that closes after one line
    proc = subprocess.run(
        f"{sys.executable} -m drake_skin scenarios | head -n 1", shell=True,
        capture_output=True, text=True, timeout=120)
    assert proc.stdout.count("\n") == 1
    assert "rror" not in proc.stderr, proc.stderr


def test_missing_scenario_file_fails_in_one_line(capsys):
    assert main(["simulate", "/nonexistent.yaml", "--no-progress"]) == 1
    assert capsys.readouterr().err.startswith("error: /nonexistent.yaml")


def test_simulate_writes_every_output_and_replay_reproduces_the_mapper(tmp_path):
    import numpy as np

    live, replayed = tmp_path / "live", tmp_path / "replay"
    log = live / "skin.log"
    assert main(["simulate", "push", "--duration", "0.7", "--out", str(live), "--no-progress",
                 "--record-can", str(log)]) == 0
    for name in ("summary.json", "timeseries.csv", "timeseries.npz", "pressures.png",
                 "joint_positions.png", "meshcat.html", "skin.log"):
        assert (live / name).stat().st_size > 0, name
    summary = json.loads((live / "summary.json").read_text())
    assert summary["metrics"]["joint_limits"]["position_violations"] == 0
    assert summary["metrics"]["contact"]["peak_pressure"]["segment"] == 24
    assert "<html" in (live / "meshcat.html").read_text()[:2000].lower()
    assert main(["replay", str(log), "push", "--out", str(replayed), "--no-progress",
                 "--no-recording"]) == 0
    a, b = np.load(live / "timeseries.npz"), np.load(replayed / "timeseries.npz")
    n = min(len(a["time"]), len(b["time"]))
    assert n > 50
    for key in (k for k in a.files if k.startswith(("pressure.", "active."))):
        np.testing.assert_array_equal(a[key][:n], b[key][:n], err_msg=key)
    assert np.max(a["pressure.24"]) > 1.0  # the replay did carry the touch


def test_replay_of_an_unknown_format_fails_in_one_line(tmp_path, capsys):
    bad = tmp_path / "frames.xyz"
    bad.write_text("not a log\n")
    assert main(["replay", str(bad), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {bad}") and len(err.splitlines()) == 1


def _bundled():
    from drake_skin.scenario import bundled_scenarios

    return list(bundled_scenarios())


@pytest.mark.parametrize("name", _bundled())
def test_every_bundled_scenario_runs_through_simulate(tmp_path, name):
    # Smoke: a short run of each bundled scenario writes its outputs and its metrics.
    assert main(["simulate", name, "--duration", "0.15", "--out", str(tmp_path),
                 "--no-progress", "--no-recording"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["scenario"] == name
    metrics = summary["metrics"]
    assert metrics["joint_limits"]["position_violations"] == 0
    assert metrics["joint_limits"]["velocity_violations"] == 0
    assert (tmp_path / "timeseries.csv").stat().st_size > 0


def test_bench_runs_the_checkouts_suite_or_says_where_it_lives(tmp_path, capsys, monkeypatch):
    from drake_skin.cli import bench

    out = tmp_path / "rows.json"
    monkeypatch.chdir(tmp_path)  # the checkout is found from the package, not the folder
    assert main(["bench", "-k", "no-such-case", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["rows"] == []
    monkeypatch.setattr(bench, "find_checkout", lambda: None)  # as from a wheel
    assert main(["bench"]) == 1
    message = capsys.readouterr().err.strip()
    assert message.startswith("error: ") and "benchmarks/" in message and "\n" not in message
