"""A wheel built from the checkout works from any folder, without the checkout.

The wheel is built as pip builds it for ``pip install <checkout>`` and unpacked
into a folder of its own; the commands then run from an empty folder with that
folder first on the path, so the package, its data and its entry point are the
wheel's (the dependencies are this environment's).
"""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(the wheel's file, the folder it was installed into)."""
    wheels = tmp_path_factory.mktemp("wheels")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                    "--disable-pip-version-check", "-w", str(wheels), str(ROOT)],
                   check=True, timeout=600)
    (wheel,) = wheels.glob("drake_skin-*.whl")
    target = tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                    "--disable-pip-version-check", "--target", str(target), str(wheel)],
                   check=True, timeout=600)
    return wheel, target


def _run(installed, cwd, *argv, timeout=600):
    _, target = installed
    env = {**os.environ, "PYTHONPATH": str(target)}
    return subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


def test_the_wheel_carries_the_models_and_the_license(installed):
    wheel, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    for data in ("sdf/robot.sdf", "skin/layout.yaml", "skin/alphabet.yaml", "can/skin.dbc",
                 "scenarios/push.yaml", "scenarios/exploration.yaml"):
        assert f"drake_skin/models/{data}" in names
    assert any(n.endswith(".dist-info/licenses/LICENSE") or n.endswith(".dist-info/LICENSE")
               for n in names)
    assert not any(n.startswith(("tests/", "benchmarks/", "models/")) for n in names)


def test_the_installed_package_runs_from_an_empty_folder(installed, tmp_path):
    _, target = installed
    script = target / "bin" / "drake-skin"
    probe = _run(installed, tmp_path, sys.executable, "-P", "-c",
                 "import sys, drake_skin; print(drake_skin.__file__, drake_skin.__version__); "
                 "assert 'canopen' not in sys.modules")
    assert probe.returncode == 0, probe.stderr
    where, version = probe.stdout.split()
    assert Path(where).is_relative_to(target) and version.count(".") == 2

    listed = _run(installed, tmp_path, str(script), "scenarios")
    assert listed.returncode == 0, listed.stderr
    assert {"push", "exploration", "hardware_push"} <= {
        line.split()[0] for line in listed.stdout.splitlines()}

    ran = _run(installed, tmp_path, str(script), "simulate", "push", "--duration", "0.6",
               "--out", "A", "--no-progress", "--no-checks")
    assert ran.returncode == 0, ran.stderr
    summary = json.loads((tmp_path / "A" / "summary.json").read_text())
    assert summary["scenario"] == "push" and summary["sim_duration_s"] == pytest.approx(0.6)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["A"]  # nothing else written here

    bench = _run(installed, tmp_path, str(script), "bench")
    assert bench.returncode == 1 and bench.stderr.startswith("error: ")
    assert "benchmarks/" in bench.stderr and bench.stderr.count("\n") == 1
