"""The example scripts in diagrams/ run, short, as a user runs them, and do what they say.

Each script runs in its own process (``sys.executable diagrams/X.py …``) from an
empty folder, so that it depends neither on the current folder nor on sys.path
tricks, and writes only where ``--out`` says.  The durations are cut to the
first outcome of each behaviour; the checks are on what the script prints or
writes (numbers seen at those durations are in the comments).
"""

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

DIAGRAMS = Path(__file__).resolve().parents[1] / "diagrams"
# Generous: a fresh checkout compiles the kernels on first use (~15 s, more on a
# busy machine), and the machine may be shared.
TIMEOUT = 600.0
# Watchdog timeouts for a loaded machine (as tests/station/test_emulator.py's command-line test).
GENEROUS_WATCHDOGS = ("{hardware: {skin_watchdog: {segment_timeout: 2.0}, interface: "
                      "{feedback_timeout: 2.0}, cia402: {heartbeat_timeout: 2.0}}}")


def _events(stdout: str) -> list[dict]:
    """The dicts a script prints one a line (hand-over and autonomy events)."""
    return [ast.literal_eval(line) for line in stdout.splitlines() if line.startswith("{'")]


def check_push(stdout: str, out: Path) -> None:
    # 1.0 s: peak 34.2 N; arm_joint1 -0.078 rad, base yaw -0.051 rad.
    m = re.search(r"peak pressure ([\d.]+) N; arm_joint1 ([-+][\d.]+) rad, "
                  r"base yaw ([-+][\d.]+) rad", stdout)
    assert m, stdout
    peak, arm_joint1, base_yaw = map(float, m.groups())
    assert 5.0 < peak < 80.0
    assert arm_joint1 < -0.02 and base_yaw < -0.01  # the arm gives way to the finger


def check_pull(stdout: str, out: Path) -> None:
    # 1.5 s: in contact 1.01 s (from 0.5 s on, the finger retracting since 0.9 s), peak
    # 3.00 N; arm_joint1 +0.0035 rad, base yaw +0.0158 rad.
    m = re.search(r"segment 24: in contact ([\d.]+) s, peak pressure ([\d.]+) N; "
                  r"arm_joint1 ([-+][\d.]+) rad, base yaw ([-+][\d.]+) rad", stdout)
    assert m, stdout
    contact, peak, arm_joint1, base_yaw = map(float, m.groups())
    assert contact > 0.8  # the contact is kept while the finger retracts ...
    assert 0.5 < peak < 10.0
    assert arm_joint1 > 0.0 and base_yaw > 0.005  # ... because the arm follows it


def check_alphabet(stdout: str, out: Path) -> None:
    # 2.0 s: " 1.760 s  mode     [24] OFF -> PUSH (alphabet:double_tap_short)".
    m = re.search(r"^\s*([\d.]+) s\s+mode\s+\[24\] OFF -> PUSH", stdout, re.MULTILINE)
    assert m, stdout
    assert 0.5 < float(m.group(1)) <= 2.0


def check_grasp_handover(stdout: str, out: Path) -> None:
    # 3.2 s: {'time': 3.049, 'kind': 'grasped', 'detail': 'pads 13.5 N / 13.5 N'}, then
    # ready_wriggle at 3.149 s.
    grasped = [e for e in _events(stdout) if e["kind"] == "grasped"]
    assert grasped, stdout
    pads = [float(f) for f in re.findall(r"([\d.]+) N", grasped[0]["detail"])]
    assert len(pads) == 2 and all(3.0 < f < 50.0 for f in pads), grasped  # the bar is held


def check_obstacle(stdout: str, out: Path) -> None:
    # 1.2 s: obstacle_stop at 0.853 s on segment 36 (2.97 N), collision at 1.104 s
    # ("... reversing 0.05 m"), peak force 29.6 N on segment 36.
    events = _events(stdout)
    stop = [e for e in events if e["kind"] == "obstacle_stop"]
    assert stop and stop[0]["segments"] == [36], stdout
    assert any(e["kind"] == "collision" and "reversing" in e["detail"] for e in events), stdout
    m = re.search(r"^peak force (\{.*\})$", stdout, re.MULTILINE)
    assert m, stdout
    peak = ast.literal_eval(m.group(1))
    assert peak["segment"] == 36 and 1.0 < peak["value"] < 100.0


def check_exploration(stdout: str, out: Path) -> None:
    # 1.0 s: the first probe found the box's top (z = 0.78 m) at 0.2 s and traced it:
    # {'vertices': 7, 'triangles': 5, 'patches': 1}.
    assert (out / "summary.json").stat().st_size > 0
    ply = (out / "environment.ply").read_text().splitlines()
    header = ply[:ply.index("end_header")]
    vertices = int(next(line.split()[2] for line in header if line.startswith("element vertex")))
    faces = int(next(line.split()[2] for line in header if line.startswith("element face")))
    assert vertices >= 4 and faces >= 1, header
    points = [list(map(float, line.split())) for line in ply[len(header) + 1:][:vertices]]
    for x, y, z, _nx, _ny, nz in points:  # on the box's top face, normal up
        assert 0.45 < x < 0.85 and abs(y) < 0.04 and abs(z - 0.78) < 0.01 and nz > 0.9, points


def check_calibration(stdout: str, out: Path) -> None:
    # Segment 3: check error 7.7 mm before, 1.7 mm after; random presses 7.6 / 1.8 mm.
    from drake_skin.skin.layout import load_skin_layout

    layout = out / "layout.yaml"
    load_skin_layout(layout)  # a valid skin layout
    report = json.loads((out / "layout.yaml.report.json").read_text())
    (seg,) = report["segments"]
    assert seg["segment_id"] == 3
    assert seg["check_error_after_mm"] < seg["check_error_before_mm"]
    assert seg["extra"]["random_presses"]["after_mean_mm"] < 3.0


def check_hardware(stdout: str, out: Path) -> None:
    # 0.5 s: enabled, 50 ticks, ~400 skin frames received, ~20000 sent by the emulator.
    summary = json.loads(stdout[stdout.index("{"):])
    assert summary["mode"] == "enabled" and not summary["reasons"], summary
    assert summary["ticks"] >= 40 and summary["skin"]["ok"] and summary["skin"]["frames"] > 0
    assert summary["skin_bus"]["error_frames"] == 0
    assert summary["emulator"]["frames_sent"] > 0 and summary["emulator"]["sim_time_s"] > 0


# script: (extra arguments, whether it writes to --out, check)
EXAMPLES = {
    "push": (["--duration", "1.0"], False, check_push),
    "pull": (["--duration", "1.5"], False, check_pull),
    "alphabet": (["--duration", "2.0"], False, check_alphabet),
    "grasp_handover": (["--duration", "3.2"], False, check_grasp_handover),
    "obstacle": (["--duration", "1.2"], False, check_obstacle),
    "exploration": (["--duration", "1.0"], True, check_exploration),
    "calibration": (["--segments", "3"], True, check_calibration),
    "hardware": (["--duration", "0.5", "--port", "0", "--set", GENEROUS_WATCHDOGS], False,
                 check_hardware),
}


@pytest.mark.parametrize("name", list(EXAMPLES))
def test_example_script(name, tmp_path):
    args, writes, check = EXAMPLES[name]
    cwd, out = tmp_path / "cwd", tmp_path / "out"
    cwd.mkdir()
    if writes:
        args = [*args, "--out", str(out)]
    proc = subprocess.run([sys.executable, str(DIAGRAMS / f"{name}.py"), *args], cwd=cwd,
                          capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, f"stdout:\n{proc.stdout[-3000:]}\nstderr:\n{proc.stderr[-3000:]}"
    print(proc.stdout)
    check(proc.stdout, out)
    assert not any(cwd.iterdir()), f"wrote into the current folder: {list(cwd.iterdir())}"
    assert writes or not out.exists()
