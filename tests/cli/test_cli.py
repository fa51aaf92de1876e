"""The command line: subcommands run, write their outputs, and fail in one line."""

import json
import re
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
    (["--duration", "-1"], "--duration: duration: must be a finite number > 0, got -1.0"),
    (["--duration", "nan"], "--duration: duration: must be a number, got nan"),
    (["--seed", "-2"], "--seed: random_seed: must be a whole number >= 0"),
    (["--set", "{duration: "], "error: --set: YAML syntax: line 1"),
    (["--set", "{duration: 0.1}", "--set", "{controller: {period: -1}}"],
     "error: --set 2: controller.period: must be a finite number > 0"),
    (["--set", "{controller: {arm_gain: [-5]}}", "--set", "{duration: 0.1}"],
     "error: --set 1: controller.arm_gain[0]: must be a finite number > 0, got -5.0"),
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


def _broken_robot_model(tmp_path, sdf: str = "<sdf><model>\n"):
    """A scenario in tmp_path whose robot.model is a broken SDF beside it; (scenario, SDF)."""
    model = tmp_path / "broken.sdf"
    model.write_text(sdf)
    scenario = tmp_path / "broken_robot.yaml"
    scenario.write_text("robot: {model: broken.sdf}\n")  # relative: next to the scenario
    return scenario, model


@pytest.mark.parametrize("sdf, message", [
    ("<sdf><model>\n", "robot.model: Error parsing XML: "),
    ('<sdf version="1.7"><model name="robot"><link/></model></sdf>\n',
     "robot.model: line 1: At XML path"),
])
def test_an_unparsable_robot_model_fails_in_one_line(tmp_path, capsys, sdf, message):
    scenario, model = _broken_robot_model(tmp_path, sdf)
    code = main(["simulate", str(scenario), "--duration", "0.05", "--out", str(tmp_path / "out"),
                 "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1, err
    assert err.startswith(f"error: {model.resolve()}: {message}"), err
    assert err.count("error:") == 1 and "RuntimeError" not in err, err
    assert not (tmp_path / "out" / "summary.json").exists()


def test_debug_shows_the_traceback_that_one_line_leaves_out(tmp_path):
    scenario, model = _broken_robot_model(tmp_path)
    run = ("simulate", str(scenario), "--duration", "0.05", "--out", str(tmp_path / "out"))
    code, out, err = _drake_skin(*run, timeout=120)
    assert code == 1 and out == ""
    (line,) = err.splitlines()
    assert line.startswith(f"error: {model.resolve()}: robot.model: ") and "Traceback" not in err
    code, out, err = _drake_skin("--debug", *run, timeout=120)
    assert code != 0 and out == ""
    assert err.startswith("Traceback (most recent call last):"), err
    assert "add_robot" in err and "RuntimeError: error: Error parsing XML" in err  # Drake's own
    assert err.rstrip().splitlines()[-1].startswith("drake_skin.errors.ConfigError: ")


def test_simulate_writes_every_output_and_replay_reproduces_the_mapper(tmp_path):
    import numpy as np

    live, replayed = tmp_path / "live", tmp_path / "replay"
    log = live / "skin.log"
    # 0.7 s of the 3 s push: its checks fail, --no-checks only reports them.
    assert main(["simulate", "push", "--duration", "0.7", "--out", str(live), "--no-progress",
                 "--no-checks", "--record-can", str(log)]) == 0
    for name in ("summary.json", "timeseries.csv", "timeseries.npz", "pressures.png",
                 "joint_positions.png", "meshcat.html", "skin.log", "report.html",
                 "scenario.yaml"):
        assert (live / name).stat().st_size > 0, name
    summary = json.loads((live / "summary.json").read_text())
    assert summary["checks_failed"] > 0 and len(summary["checks"]) == 16
    assert summary["metrics"]["joint_limits"]["position_violations"] == 0
    assert summary["metrics"]["contact"]["peak_pressure"]["segment"] == 24
    assert "<html" in (live / "meshcat.html").read_text()[:2000].lower()
    assert main(["replay", str(log), "push", "--out", str(replayed), "--no-progress",
                 "--no-recording", "--no-checks"]) == 0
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
                 "--no-progress", "--no-recording", "--no-checks"]) == 0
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


# --------------------------------------------------------------------------- what a run prints


def _drake_skin(*argv: str, stderr_terminal: bool = False, timeout: float = 600):
    """Run ``python -m drake_skin ARGV``; (exit code, stdout, stderr).

    Stdout is a pipe; stderr a pipe too, or a pseudo-terminal (80 x 24).
    """
    import fcntl
    import os
    import struct
    import subprocess
    import sys
    import termios

    command = [sys.executable, "-m", "drake_skin", *argv]
    if not stderr_terminal:
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout,
                              stdin=subprocess.DEVNULL, check=False)
        return done.returncode, done.stdout, done.stderr
    leader, follower = os.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    with subprocess.Popen(command, stdout=subprocess.PIPE, stderr=follower,
                          stdin=subprocess.DEVNULL) as child:
        os.close(follower)
        chunks = []
        while True:
            try:
                chunk = os.read(leader, 65536)
            except OSError:  # the child closed its end
                break
            if not chunk:
                break
            chunks.append(chunk)
        os.close(leader)
        out = child.stdout.read().decode()
        code = child.wait(timeout=timeout)
    return code, out, b"".join(chunks).decode(errors="replace")


def test_simulate_off_a_terminal_is_brief_and_offers_no_meshcat(tmp_path):
    code, out, err = _drake_skin("simulate", "--duration", "0.3", "--out", str(tmp_path))
    assert code == 0, err
    assert "Meshcat listening" not in err and "http" not in err and "\r" not in err
    lines = err.splitlines()
    # At most: the one-time compile (when the kernel cache is cold) and what was written.
    assert re.fullmatch(rf"wrote {re.escape(str(tmp_path))}/summary.json and \d+ more files",
                        lines[-1]), err
    assert len(lines) <= 2 and all(line.startswith("drake_skin: compiling the control "
                                                   "kernels once") for line in lines[:-1]), err
    assert json.loads(out)["sim_duration_s"] == pytest.approx(0.3)
    assert (tmp_path / "meshcat.html").stat().st_size > 100_000  # recorded all the same


def test_simulate_with_meshcat_serves_on_localhost_and_prints_the_url(tmp_path):
    import subprocess
    import sys
    import urllib.request

    # Paced at real time so the server is still up when the URL has been read.
    command = [sys.executable, "-m", "drake_skin", "simulate", "--meshcat", "--duration", "0.5",
               "--realtime", "1", "--no-recording", "--out", str(tmp_path)]
    with subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          stdin=subprocess.DEVNULL, text=True) as child:
        lines = []
        for line in child.stderr:  # the child's stderr is line-buffered
            lines.append(line)
            if line.startswith("meshcat: "):
                break
        url = lines[-1].removeprefix("meshcat: ").strip() if lines else ""
        assert re.fullmatch(r"http://(localhost|127\.0\.0\.1):\d+/?", url), lines
        with urllib.request.urlopen(url, timeout=30) as page:  # while the run is up
            assert page.status == 200
            assert "meshcat" in page.read().decode(errors="replace").lower()
        out, rest = child.communicate(timeout=300)
    err = "".join(lines) + rest
    assert child.returncode == 0, err
    assert err.count("meshcat: ") == 1 and "Meshcat listening" not in err, err
    assert json.loads(out)["sim_duration_s"] == pytest.approx(0.5)


def test_simulate_quiet_prints_only_the_json_line(tmp_path):
    code, out, err = _drake_skin("simulate", "--duration", "0.2", "--out", str(tmp_path),
                                 "--quiet", "--no-recording")
    assert code == 0 and err == ""
    (line,) = out.splitlines()
    assert json.loads(line)["scenario"] == "default"
    code, out, err = _drake_skin("simulate", "--duration", "-1", "--quiet")
    assert code == 1 and out == ""
    assert err.startswith("error: --duration: duration: ") and \
        err.count("\n") == 1  # errors still print


def test_simulate_on_a_terminal_draws_one_progress_line_with_an_eta(tmp_path):
    code, out, err = _drake_skin("simulate", "--duration", "1.5", "--out", str(tmp_path),
                                 "--no-recording", stderr_terminal=True)
    assert code == 0, err
    assert json.loads(out)["sim_duration_s"] == pytest.approx(1.5)
    frames = [f for f in err.split("\r") if f.startswith("simulate default:")]
    assert len(frames) >= 3, err  # redrawn in place: carriage returns, no new lines
    assert all("\n" not in f for f in frames)
    with_eta = re.compile(r"\| t = [01]\.\d\d / 1\.50 s \[\d\d:\d\d<\d\d:\d\d\]")
    assert any(with_eta.search(f) for f in frames), err  # [elapsed<remaining]
    assert "Meshcat listening" not in err and "http" not in err
    # Cleared at the end: what was written is the last line.
    assert re.search(r"wrote \S+summary.json and \d+ more files\s*$", err), err


def test_progress_off_a_terminal_is_silent_then_a_few_plain_lines(monkeypatch):
    import io

    from drake_skin.cli import progress

    stream = io.StringIO()
    now = [0.0]
    monkeypatch.setattr(progress.time, "perf_counter", lambda: now[0])
    with progress.Progress("sweep", total=8, unit="runs", stream=stream) as bar:
        for k in range(9):
            now[0] = 10.0 * k  # one run every 10 s
            bar.update(k, note=f"run {k}")
    # Nothing before 30 s; then a line at each quarter passed (at most three), never the end.
    assert stream.getvalue().splitlines() == [
        "sweep: 38% (3/8 runs), about 00:50 left; run 3",
        "sweep: 50% (4/8 runs), about 00:40 left; run 4",
        "sweep: 75% (6/8 runs), about 00:20 left; run 6"]
    quiet = io.StringIO()
    with progress.Progress("sweep", total=2, stream=quiet, enabled=False) as bar:
        bar.update(1)
        bar.update(2)
    assert quiet.getvalue() == ""


def _same_scenario(a, b) -> bool:
    return repr(a) == repr(b)  # Drake's config structs compare by identity; their repr is full


def test_scenarios_show_prints_the_merged_scenario_that_loads_back(tmp_path, capsys,
                                                                   monkeypatch):
    from drake_skin.run.scenario_yaml import with_absolute_paths
    from drake_skin.scenario import load_scenario

    argv = ["scenarios", "show", "push", "--set", "{duration: 0.5, hand: {radius: 0.01}}",
            "--set", "{controller: {arm_gain: [0.3]}}", "--seed", "3"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    expected = with_absolute_paths(load_scenario(
        "push", overrides=["{duration: 0.5, hand: {radius: 0.01}}",
                           "{controller: {arm_gain: [0.3]}}"]))
    expected.random_seed = 3
    monkeypatch.chdir(tmp_path)  # loads back from any folder: the file names are absolute
    assert _same_scenario(load_scenario(overrides=text), expected)
    file = tmp_path / "shown.yaml"
    file.write_text(text)
    assert _same_scenario(load_scenario(file), expected)
    shown = load_scenario(file)
    assert (shown.duration, shown.hand.radius, shown.random_seed) == (0.5, 0.01, 3)
    assert shown.controller.arm_gain == [0.3]


def test_scenarios_show_picks_a_named_scenario_and_refuses_a_bad_one(tmp_path, capsys):
    from drake_skin.scenario import load_scenario

    many = tmp_path / "many.yaml"
    many.write_text("first: {name: first, duration: 1.0}\nsecond: {name: second, "
                    "duration: 2.5}\n")
    assert main(["scenarios", "show", str(many), "--scenario-name", "second"]) == 0
    shown = load_scenario(overrides=capsys.readouterr().out)
    assert (shown.name, shown.duration) == ("second", 2.5)
    assert main(["scenarios", "show", "push", "--set", "{duration: -1}"]) == 1
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.startswith("error: --set: duration")


def test_every_run_keeps_its_merged_scenario(tmp_path, capsys):
    from drake_skin.scenario import load_scenario

    out = tmp_path / "run"
    options = ["--duration", "0.05", "--seed", "7", "--set", "{hand: {radius: 0.009}}"]
    # 0.05 s of the 3 s push: its checks fail (exit 3), and the outputs are written.
    assert main(["simulate", "push", *options, "--out", str(out), "--quiet",
                 "--no-recording"]) == 3
    capsys.readouterr()
    assert main(["scenarios", "show", "push", *options]) == 0
    shown = capsys.readouterr().out
    kept = (out / "scenario.yaml").read_text()
    assert kept.startswith("# ") and kept.endswith(shown)  # a comment, then the same text
    scenario = load_scenario(out / "scenario.yaml")
    assert (scenario.name, scenario.duration, scenario.random_seed, scenario.hand.radius) == \
        ("push", 0.05, 7, 0.009)
    assert str(out / "scenario.yaml") in json.loads((out / "summary.json").read_text())["files"]


def test_calibrate_on_a_live_bus_tells_the_person_what_to_do(tmp_path, capsys):
    out = tmp_path / "live.yaml"
    argv = ["calibrate", "--out", str(out), "--interface", "virtual", "--channel",
            "test_cli_calibrate_live", "--segments", "3",
            "--config", "{tare_duration: 0.2, tare_timeout: 0.5}"]
    assert main(argv) == 1  # nothing on the bus
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "tare: do not touch the skin for 0.2 s"  # the person's instruction
    assert len(err) == 2 and err[1].startswith(f"error: {out}: segment 3: tare: sent fewer")
    assert (tmp_path / "live.yaml.log").read_text().splitlines()[1:] == [err[0]]


CHECKS = ("{checks: [{name: 'the base stays put', metric: base.peak_displacement_m, at_most: 0.01},"
          " {name: 'a touch <b>', metric: contact.peak_pressure.value, at_least: 1.0}]}")


def test_a_failed_check_fails_the_run_unless_only_reported(tmp_path, capsys):
    # The default scenario, 0.2 s: nothing touches the skin, the base stays put.
    common = ["simulate", "--duration", "0.2", "--no-progress", "--no-recording", "--set", CHECKS]
    assert main([*common, "--out", str(tmp_path / "strict")]) == 3
    err = capsys.readouterr().err
    assert "checks: 1 of 2 failed (report.html)" in err
    assert "failed: a touch <b>: contact.peak_pressure.value = 0, not ≥ 1" in err
    assert "the base stays put" not in err
    summary = json.loads((tmp_path / "strict" / "summary.json").read_text())
    assert [v["passed"] for v in summary["checks"]] == [True, False]
    assert summary["checks_failed"] == 1
    report = (tmp_path / "strict" / "report.html").read_text()
    assert "FAIL: 1 of 2 checks failed" in report and "a touch &lt;b&gt;" in report
    assert main([*common, "--no-checks", "--out", str(tmp_path / "lenient")]) == 0
    assert "checks: 1 of 2 failed" in capsys.readouterr().err
    passing = ["--set", "{checks: [{metric: base.peak_displacement_m, at_most: 0.01}]}"]
    assert main([*common, *passing, "--out", str(tmp_path / "pass")]) == 0
    assert "checks: all 1 passed" in capsys.readouterr().err
