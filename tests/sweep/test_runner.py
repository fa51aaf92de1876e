"""Running sweeps: local workers and Ray give the same rows; failures are rows; resume."""

import csv
import json
import shlex
import shutil
import sys

import pytest
from sweep_support import TINY, write_spec

from drake_skin.errors import ConfigError, DrakeSkinError
from drake_skin.sweep.runner import (
    METRIC_COLUMNS,
    RESULTS_NAME,
    TIMING_COLUMNS,
    columns,
    outcome,
    read_results,
    run_sweep,
)
from drake_skin.sweep.spec import load_spec, rerun_command, variant


def _untimed(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


@pytest.mark.slow
def test_a_local_sweep_writes_a_row_a_variant(local_sweep):
    spec, result = local_sweep
    rows = read_results(result.out_dir / RESULTS_NAME)
    assert rows == result.rows
    assert list(rows[0]) == columns(spec)
    assert [r["variant"] for r in rows] == ["0", "1", "2", "3"]  # rewritten in order
    assert result.ran == 4 and result.skipped == 0 and result.failed == 2
    for r in rows:
        v = variant(spec, int(r["variant"]))
        assert r["seed"] == str(v.seed)
        assert r["hand.script.0.lam"] == str(v.values["hand.script.0.lam"])
        assert float(r["wall_time_s"]) > 0
    ok = [r for r in rows if r["status"] == "ok"]
    failed = [r for r in rows if r["status"] == "failed"]
    assert [r["hand.script.1.depth"] for r in ok] == ["0.003", "0.003"]
    # The invalid depth: the scenario's own one-line error, naming the variant.
    for r in failed:
        assert r["error"] == (f"{spec.source}: variant {r['variant']}: hand.script[1].depth: "
                              "must be a finite number >= 0, got -0.001")
        assert all(r[c] == "" for c in METRIC_COLUMNS)
    for r in ok:  # the finger touched segment 24 (at 0.48 s) and pressed it
        assert r["error"] == ""
        assert r["peak_force_segment"] == "24" and r["touched_segment"] == "24"
        assert 1.0 < float(r["peak_contact_force"]) < 140.0
        assert float(r["peak_pressure"]) > 0
        assert r["segment_peak_forces"].startswith("24=")
        assert r["position_violations"] == "0" and r["velocity_violations"] == "0"
        assert int(r["checks_failed"]) == len(r["failed_checks"].split("; "))
        assert 0 <= float(r["overhead_s"]) < float(r["wall_time_s"])
    # Two seeds, two spots: the runs differ.
    assert ok[0]["peak_contact_force"] != ok[1]["peak_contact_force"]


@pytest.mark.slow
def test_a_rerun_skips_finished_variants_and_more_draws_extend_the_sweep(local_sweep, tmp_path):
    spec, result = local_sweep
    out = tmp_path / "copy"
    shutil.copytree(result.out_dir, out)
    again = run_sweep(spec, out, workers=2)
    assert (again.ran, again.skipped) == (0, 4)
    assert again.rows == result.rows
    # Raising `variants` keeps the first four and runs the two new ones alone.
    longer = load_spec(write_spec(tmp_path, TINY.replace("variants: 2", "variants: 3")))
    extended = run_sweep(longer, out, workers=2)
    assert (extended.ran, extended.skipped) == (2, 4)
    assert extended.rows[:4] == result.rows
    assert [r["variant"] for r in read_results(out / RESULTS_NAME)] == [str(k) for k in range(6)]
    assert [r["status"] for r in extended.rows[4:]] == ["ok", "failed"]


def test_a_folder_of_another_spec_is_refused(tiny_spec_path, tmp_path):
    spec = load_spec(tiny_spec_path)
    out = tmp_path / "sweep"
    out.mkdir()
    from drake_skin.sweep.runner import _claim

    _claim(spec, out)  # the folder is the tiny spec's now
    other = load_spec(write_spec(tmp_path, TINY.replace("seed: 7", "seed: 8"), "other.yaml"))
    with pytest.raises(ConfigError) as info:
        run_sweep(other, out, workers=1)
    assert str(info.value) == (f"{out}: holds a sweep made by a different spec "
                               f"({tiny_spec_path}); use another --out")
    assert not (out / RESULTS_NAME).exists()
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / RESULTS_NAME).write_text("a,b\n")
    with pytest.raises(ConfigError, match="not a sweep's folder"):
        run_sweep(spec, tmp_path / "plain", workers=1)


def test_ray_missing_is_one_line_saying_how_to_install_it(tiny_spec_path, tmp_path,
                                                          monkeypatch, capsys):
    from drake_skin.cli import main

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(DrakeSkinError, match=r"pip install drake-skin\[ray\]"):
        run_sweep(load_spec(tiny_spec_path), tmp_path / "x", ray=True)
    assert not (tmp_path / "x").exists()
    for argv in ([str(tiny_spec_path), "--ray"], ["--ray", str(tiny_spec_path)]):
        # (--ray takes an optional address: a spec after it is still the spec.)
        assert main(["sweep", *argv, "--out", str(tmp_path / "x")]) == 1
        assert capsys.readouterr().err.strip().splitlines()[-1] == (
            "error: --ray needs Ray: pip install drake-skin[ray]")


@pytest.mark.slow
def test_ray_gives_the_same_rows_as_the_local_workers(local_sweep, tmp_path):
    ray = pytest.importorskip("ray")
    spec, local = local_sweep
    on_ray = run_sweep(spec, tmp_path / "ray", ray=True, workers=2)  # ray.init(num_cpus=2)
    assert not ray.is_initialized()  # the sweep's own Ray is shut down
    assert on_ray.ran == 4
    assert _untimed(on_ray.rows) == _untimed(local.rows)
    assert all(float(r["wall_time_s"]) > 0 for r in on_ray.rows)


@pytest.mark.slow
def test_the_rerun_command_reproduces_the_rows_metrics(local_sweep, tmp_path, capsys):
    from drake_skin.cli import main

    spec, result = local_sweep
    row = next(r for r in result.rows if r["status"] == "ok")
    command = rerun_command(spec, variant(spec, int(row["variant"])), out=str(tmp_path))
    words = shlex.split(command)
    assert words[0] == "drake-skin"
    code = main([*words[1:], "--no-recording", "--no-checks", "-q"])
    assert code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["random_seed"] == int(row["seed"])
    assert outcome(summary) == {c: row[c] for c in METRIC_COLUMNS}


def test_the_results_file_is_plain_csv(tmp_path):
    spec = load_spec("gains")
    out = tmp_path / "gains"
    out.mkdir()
    rows = run_sweep(spec, out, indices=[]).rows  # nothing to run: the header alone
    assert rows == []
    with (out / RESULTS_NAME).open(newline="") as f:
        assert next(csv.reader(f)) == columns(spec)
    assert columns(spec)[:4] == ["variant", "seed", "force_laws.g_push", "controller.arm_gain.0"]


def test_the_outcome_columns_read_the_summary_and_leave_what_it_lacks_empty():
    summary = {"metrics": {
        "contact": {"peak_contact_force": {"value": 12.5, "segment": 24},
                    "segments": {"24": {"peak_contact_force": 12.5}}},
        "segment_motion": {"24": {"normal_displacement_m": -0.041}},
        "self_collision": {"min_distance_m": 0.0207, "held_ticks": 3}},
        "checks": [{"name": "a", "passed": True}, {"name": "b", "passed": False}]}
    row = outcome(summary)
    assert row["min_self_collision_distance_m"] == "0.0207"
    assert row["touched_segment"] == "24" and row["touched_normal_displacement_m"] == "-0.041"
    assert row["segment_peak_forces"] == "24=12.5"
    assert row["checks_failed"] == "1" and row["failed_checks"] == "b"
    assert row["peak_pressure"] == "" and row["position_violations"] == ""
    summary["metrics"]["self_collision"]["min_distance_m"] = None  # nothing came in range
    assert outcome(summary)["min_self_collision_distance_m"] == ""
