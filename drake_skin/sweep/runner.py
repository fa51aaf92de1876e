"""Run a sweep's variants on local worker processes or on Ray; results.csv; resume.

:func:`run_sweep` runs every variant of a spec (:mod:`drake_skin.sweep.spec`)
not yet in ``DIR/results.csv`` and appends a row as each one ends:

- **local** (default): a ``concurrent.futures.ProcessPoolExecutor`` of
  ``workers`` processes (default: the machine's cores) started with the
  ``spawn`` method (Drake's threads and ``fork`` do not mix).  A worker
  imports drake_skin once and runs variant after variant, so its kernels
  (:mod:`drake_skin.jit`) stay loaded and its module caches warm; each variant
  builds its own diagram with :func:`drake_skin.run.simulation.run_scenario`,
  and what a build makes from files (the skin layout, the controller's plant,
  the self-collision model, the layout's check against the robot) is made once
  per worker (:func:`drake_skin.resources.built_from_files`).
- **Ray** (``ray=True``): the same task function as a Ray remote task, one CPU
  each, on ``ray.init(address=ray_address)`` (a cluster) or a local Ray of
  ``workers`` CPUs.  Ray is the optional extra ``drake-skin[ray]``.

Drake 1.51 never frees a diagram that holds a Python system (about 23 MB a
push variant stays behind), so worker processes are replaced by fresh ones
after about ``recycle_after`` variants each (:data:`RECYCLE_AFTER`): locally a
new pool for every ``workers * recycle_after`` variants, on Ray the task's
``max_calls``.  Memory stays bounded, at the cost of one worker start
(imports, the kernel cache) per that many variants.

A variant's row depends only on the spec and its index (its seed drives every
random generator of its run), so both give the same rows but for the timing
columns (:data:`TIMING_COLUMNS`).  A variant whose overrides are invalid, or
whose run raises, is a ``failed`` row with the one-line error; the sweep goes
on.  Rerunning with the same spec and folder skips the variants already in
``results.csv`` (resume); ``DIR/sweep.json`` holds the spec's fingerprint
(:meth:`~drake_skin.sweep.spec.SweepSpec.fingerprint`) and a folder made by a
different spec is refused.  When every variant is done, ``results.csv`` is
rewritten in variant order.

Columns of ``results.csv`` (:func:`columns`): ``variant``, ``seed``, one per
varied path, ``status`` (``ok`` / ``failed``), ``error``, ``wall_time_s`` (the
variant in its worker: loading, building, simulating), ``overhead_s``
(``wall_time_s`` less the simulation's own stepping, the summary's
``wall_time_s``), then :data:`METRIC_COLUMNS`.
"""

from __future__ import annotations

import csv
import json
import multiprocessing
import os
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

from drake_skin.errors import ConfigError, DrakeSkinError, first_line
from drake_skin.sweep.spec import SweepSpec, Variant, value_text, variant_layers, variants

__all__ = [
    "METRIC_COLUMNS", "RESULTS_NAME", "SPEC_RECORD_NAME", "TIMING_COLUMNS", "SweepResult",
    "Task", "columns", "outcome", "read_results", "run_sweep", "run_task",
]

#: The results file in a sweep's folder, and the record of the spec that made it.
RESULTS_NAME = "results.csv"
SPEC_RECORD_NAME = "sweep.json"

#: The outcome columns, read from a run's summary (:func:`outcome`).
METRIC_COLUMNS = (
    "peak_pressure",  # contact.peak_pressure.value [N]
    "peak_pressure_segment",
    "peak_contact_force",  # contact.peak_contact_force.value [N]
    "peak_force_segment",  # contact.peak_contact_force.segment
    "touched_segment",  # the segment whose motion is reported (the peak force's, if tracked)
    "touched_normal_displacement_m",  # segment_motion.<touched>.normal_displacement_m
    "position_violations",  # joint_limits.position_violations
    "velocity_violations",  # joint_limits.velocity_violations
    "min_self_collision_distance_m",  # self_collision.min_distance_m, when the run has it
    "checks_failed",  # how many of the scenario's declared checks failed
    "failed_checks",  # their names, "; " between
    "segment_peak_forces",  # every touched segment's peak force: "23=1.2 24=34.7"
)

#: The columns that time a variant (they differ between runs of the same variant).
TIMING_COLUMNS = ("wall_time_s", "overhead_s")

#: The start method of the local worker processes.
START_METHOD = "spawn"

#: Variants a worker process runs before a fresh one replaces it (bounds its memory).
RECYCLE_AFTER = 20

#: How the error of a missing Ray reads.
NO_RAY = "--ray needs Ray: pip install drake-skin[ray]"


def columns(spec: SweepSpec) -> list[str]:
    """The header of ``results.csv`` for ``spec``."""
    return ["variant", "seed", *spec.paths, "status", "error", *TIMING_COLUMNS, *METRIC_COLUMNS]


@dataclass(frozen=True)
class Task:
    """What a worker needs to run one variant (picklable: plain data only)."""

    index: int
    seed: int
    values: dict  # dotted path → the CSV's text of the value
    scenario: str
    scenario_name: str | None
    layers: tuple[str, ...]
    names: tuple[str, ...]

    @classmethod
    def of(cls, spec: SweepSpec, v: Variant) -> Task:
        layers, names = variant_layers(spec, v)
        return cls(v.index, v.seed, {p: value_text(x) for p, x in v.values.items()},
                   spec.scenario, spec.scenario_name, tuple(layers), tuple(names))


def _text(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _get(tree, *keys):
    for key in keys:
        if not isinstance(tree, dict) or key not in tree:
            return None
        tree = tree[key]
    return tree


def outcome(summary: dict) -> dict[str, str]:
    """The :data:`METRIC_COLUMNS` of a run's summary, as the CSV's text ("" when absent)."""
    metrics = summary.get("metrics", {})
    motion = metrics.get("segment_motion") or {}
    peak_segment = _get(metrics, "contact", "peak_contact_force", "segment")
    touched = str(peak_segment) if str(peak_segment) in motion else next(iter(motion), None)
    segments = _get(metrics, "contact", "segments") or {}
    peaks = " ".join(f"{seg}={info['peak_contact_force']!r}" for seg, info in segments.items()
                     if isinstance(info.get("peak_contact_force"), int | float))
    failed = [c["name"] for c in summary.get("checks", []) if not c.get("passed")]
    row = {
        "peak_pressure": _get(metrics, "contact", "peak_pressure", "value"),
        "peak_pressure_segment": _get(metrics, "contact", "peak_pressure", "segment"),
        "peak_contact_force": _get(metrics, "contact", "peak_contact_force", "value"),
        "peak_force_segment": peak_segment,
        "touched_segment": touched,
        "touched_normal_displacement_m": _get(motion, touched, "normal_displacement_m")
        if touched is not None else None,
        "position_violations": _get(metrics, "joint_limits", "position_violations"),
        "velocity_violations": _get(metrics, "joint_limits", "velocity_violations"),
        "min_self_collision_distance_m": _get(metrics, "self_collision", "min_distance_m"),
        "checks_failed": summary.get("checks_failed", len(failed)),
        "failed_checks": "; ".join(failed),
        "segment_peak_forces": peaks,
    }
    return {k: _text(v) for k, v in row.items()}


def run_task(task: Task) -> dict[str, str]:
    """Run one variant; its row (every column, as text).  Never raises on the
    variant's own trouble: a bad override or a failed run is a ``failed`` row."""
    start = time.perf_counter()
    row = {"variant": str(task.index), "seed": str(task.seed), **task.values,
           "status": "ok", "error": "", **dict.fromkeys((*TIMING_COLUMNS, *METRIC_COLUMNS), "")}
    sim_wall = 0.0
    try:
        from drake_skin.jit import announce_compiles
        from drake_skin.run.simulation import run_scenario

        announce_compiles(False)  # the sweep's parent says it once (cache_is_cold)
        from drake_skin.scenario import load_scenario

        scenario = load_scenario(task.scenario, scenario_name=task.scenario_name,
                                 overrides=list(task.layers), override_names=list(task.names))
        summary = run_scenario(scenario)
        sim_wall = float(summary.get("wall_time_s", 0.0))
        row.update(outcome(summary))
    except Exception as exc:  # the variant's failure is its row, never the sweep's end
        row["status"] = "failed"
        row["error"] = first_line(exc) if isinstance(exc, DrakeSkinError) \
            else f"{type(exc).__name__}: {first_line(exc)}"
    wall = time.perf_counter() - start
    row["wall_time_s"] = f"{wall:.3f}"
    row["overhead_s"] = f"{wall - sim_wall:.3f}" if row["status"] == "ok" else ""
    return row


def _warm_worker() -> None:
    """A local worker's start: import the simulation once (Drake, the kernels' modules)."""
    import drake_skin.run.simulation  # noqa: F401


# --------------------------------------------------------------------------- backends


def _local(tasks: list[Task], workers: int, recycle_after: int) -> Iterator[dict]:
    """The rows of ``tasks`` on local pools of ``workers`` processes, a fresh pool
    for each ``workers * recycle_after`` tasks (the pool's own
    ``max_tasks_per_child`` hangs on Python 3.11 when a worker exits)."""
    chunk = workers * recycle_after
    for start in range(0, len(tasks), chunk):
        part = tasks[start:start + chunk]
        yield from _pool(part, min(workers, len(part)))


def _pool(tasks: list[Task], workers: int) -> Iterator[dict]:
    context = multiprocessing.get_context(START_METHOD)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context,
                               initializer=_warm_worker)
    try:
        pending = {pool.submit(run_task, t) for t in tasks}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                try:
                    yield future.result()
                except BrokenProcessPool:
                    raise DrakeSkinError(
                        "a worker process died (a crash, or out of memory); the finished "
                        "variants are in results.csv: run the sweep again to resume") from None
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _import_ray():
    try:
        import ray
    except ImportError:
        raise DrakeSkinError(NO_RAY) from None
    return ray


def _ray(tasks: list[Task], workers: int, address: str | None,
         recycle_after: int) -> Iterator[dict]:
    ray = _import_ray()
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1, max_calls=recycle_after)(run_task)
        pending = [remote.remote(t) for t in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                yield ray.get(ref)
    finally:
        if started:
            ray.shutdown()


# --------------------------------------------------------------------------- the folder


def read_results(path: str | Path) -> list[dict[str, str]]:
    """The rows of a ``results.csv`` (none when it does not exist)."""
    p = Path(path)
    if not p.exists():
        return []
    with p.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _claim(spec: SweepSpec, out: Path) -> None:
    """Make ``out`` the spec's folder, or check it is (resume); ConfigError if not."""
    record = out / SPEC_RECORD_NAME
    mine = {"name": spec.name, "source": spec.source, "fingerprint": spec.fingerprint(),
            "scenario": spec.scenario, "columns": columns(spec)}
    if record.exists():
        try:
            theirs = json.loads(record.read_text(encoding="utf-8"))
        except ValueError:
            theirs = {}
        if theirs.get("fingerprint") != mine["fingerprint"] \
                or theirs.get("columns") != mine["columns"]:
            raise ConfigError(f"holds a sweep made by a different spec "
                              f"({theirs.get('source', 'unknown')}); use another --out",
                              where=str(out))
    elif (out / RESULTS_NAME).exists():
        raise ConfigError(f"has a {RESULTS_NAME} but no {SPEC_RECORD_NAME}: not a sweep's "
                          f"folder; use another --out", where=str(out))
    out.mkdir(parents=True, exist_ok=True)
    record.write_text(json.dumps(mine, indent=1) + "\n", encoding="utf-8")


@dataclass
class SweepResult:
    """What :func:`run_sweep` did."""

    out_dir: Path
    rows: list[dict[str, str]]  # every row of results.csv, in variant order
    ran: int  # variants run by this call
    skipped: int  # variants found finished (resume)
    failed: int = 0  # failed rows among all
    new_rows: list[dict[str, str]] = field(default_factory=list)


def run_sweep(spec: SweepSpec, out_dir: str | Path, *, workers: int | None = None,
              ray: bool = False, ray_address: str | None = None,
              indices: Iterable[int] | None = None, recycle_after: int = RECYCLE_AFTER,
              on_row: Callable[[dict, int, int], None] | None = None) -> SweepResult:
    """Run the variants of ``spec`` not yet in ``out_dir/results.csv``; append their rows.

    ``workers``: local processes, or a local Ray's CPUs (default: the cores).
    ``ray`` runs the tasks on Ray (``ray_address``: a cluster's; None: a local
    Ray).  ``indices`` limits the sweep to those variants (default: all).
    ``recycle_after``: variants a worker process runs before a fresh one
    replaces it (the module docstring).
    ``on_row(row, done, total)`` hears of each finished variant.
    """
    out = Path(out_dir)
    workers = workers or os.cpu_count() or 1
    if workers < 1 or recycle_after < 1:
        raise ValueError(f"workers and recycle_after must be >= 1, got {workers}, "
                         f"{recycle_after}")
    if ray:
        _import_ray()  # a missing Ray is an error before anything is written
    _claim(spec, out)
    header = columns(spec)
    path = out / RESULTS_NAME
    old = read_results(path)
    if old and list(old[0]) != header:
        raise ConfigError("has other columns than this spec makes; use another --out",
                          where=str(path))
    finished = {int(r["variant"]) for r in old}
    wanted = list(range(spec.total)) if indices is None else list(indices)
    bad = [k for k in wanted if not 0 <= k < spec.total]
    if bad:
        raise ValueError(f"variant indices {bad} outside 0..{spec.total - 1}")
    todo = [k for k in wanted if k not in finished]
    tasks = [Task.of(spec, v) for v in variants(spec, todo)]
    new: list[dict[str, str]] = []
    if tasks:
        rows = (_ray(tasks, workers, ray_address, recycle_after) if ray
                else _local(tasks, workers, recycle_after))
        new_file = not path.exists()
        with path.open("a", newline="", encoding="utf-8") as f:
            writer = csv.DictWriter(f, fieldnames=header)
            if new_file:
                writer.writeheader()
                f.flush()
            for row in rows:
                writer.writerow(row)
                f.flush()
                new.append(row)
                if on_row is not None:
                    on_row(row, len(new), len(tasks))
    every = sorted(old + new, key=lambda r: int(r["variant"]))
    complete = {int(r["variant"]) for r in every} >= set(range(spec.total))
    if (complete and new) or not path.exists():  # in variant order; a header at least
        _rewrite(path, header, every)
    return SweepResult(out_dir=out, rows=every, ran=len(new), skipped=len(wanted) - len(todo),
                       failed=sum(r["status"] != "ok" for r in every), new_rows=new)


def _rewrite(path: Path, header: list[str], rows: list[dict]) -> None:
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=header)
        writer.writeheader()
        writer.writerows(rows)
    tmp.replace(path)
