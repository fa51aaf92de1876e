"""Sweeps: throughput on 1 and 2 workers, per-variant overhead, Ray's cost, worker memory.

Every case runs :func:`drake_skin.sweep.runner.run_sweep` on specs of the
bundled ``push`` scenario cut short, written to a temporary folder.  The
kernels are cached in a folder of the benchmark's own (``NUMBA_CACHE_DIR``,
which the workers inherit), filled by a first one-variant sweep, so that no
case times a compile, even when a package source changes meanwhile (the
default cache is keyed by every source file, :mod:`drake_skin.jit`).

- *throughput*: 8 variants of 1 s (random approach spots) on 1 and on 2 local
  workers; variants per minute of the whole sweep (worker start included),
  and their ratio (goal: >= 1.8 on this 2-core machine).  The ratio's note
  gives each run's median wall time per variant: when the 2-worker one is
  longer, the workers did not each have a core (a shared machine).
- *overhead*: per variant, the worker's wall time beyond the simulation's own
  stepping (the row's ``overhead_s``: loading the scenario, building the
  diagram, initializing, the two warm-up steps, the metrics), the median over
  the 1-worker sweep's variants after its first (goal: <= 0.5 s).
- *ray overhead*: the same 8 variants on a local Ray of 2 CPUs (started
  before the clock) against the 2 local workers: the extra wall time per
  variant, as a share of a 2 s variant (goal: <= 10 %).
- *memory*: 100 variants of 0.05 s on 2 workers; the largest resident set
  (``/proc/PID/status`` VmRSS) of a worker process, sampled whenever a variant
  ends.  Drake 1.51 keeps every diagram that holds a Python system, so a
  worker grows by each variant's diagram until it is replaced after
  ``RECYCLE_AFTER`` variants (:mod:`drake_skin.sweep.runner`); the row is the
  growth of the peak from the first half of the samples to the second (goal:
  flat, <= 5 %), the note the growth per variant within a worker.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

from benchmarks.runner import Row
from drake_skin.sweep.runner import RECYCLE_AFTER

RATIO_GOAL = 1.8
OVERHEAD_GOAL = 0.5  # s per variant
RAY_GOAL = 0.10  # share of a 2 s variant
RSS_GOAL = 0.05  # growth from the 10th variant to the last
VARIANTS = 8
MEMORY_VARIANTS = 100

_SPEC = """\
name: bench
scenario: push
seed: {seed}
variants: {variants}
set: {{duration: {duration}}}
vary:
  hand.script.0.lam: {{uniform: [0.3, 0.7]}}
  hand.script.0.alpha: {{uniform: [0.3, 0.7]}}
"""


def _spec(folder: Path, name: str, *, variants: int, duration: float, seed: int = 0):
    from drake_skin.sweep.spec import load_spec

    path = folder / f"{name}.yaml"
    path.write_text(_SPEC.format(seed=seed, variants=variants, duration=duration))
    return load_spec(path)


def _timed(spec, out: Path, **kwargs) -> tuple[float, list[dict]]:
    from drake_skin.sweep.runner import run_sweep

    t0 = time.perf_counter()
    result = run_sweep(spec, out, **kwargs)
    wall = time.perf_counter() - t0
    failed = [r for r in result.rows if r["status"] != "ok"]
    if failed:
        raise RuntimeError(f"variant {failed[0]['variant']} failed: {failed[0]['error']}")
    return wall, result.new_rows


def _children_rss() -> dict[int, int]:
    """VmRSS [kB] of this process's child processes (Linux /proc)."""
    me, found = os.getpid(), {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid != me:
                continue
            for line in (entry / "status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    found[int(entry.name)] = int(line.split()[1])
        except (OSError, ValueError, IndexError):
            continue
    return found


def bench_sweep() -> list[Row]:
    with tempfile.TemporaryDirectory(prefix="drake_skin_sweep_") as tmp:
        root = Path(tmp)
        cache = os.environ.get("NUMBA_CACHE_DIR")
        os.environ["NUMBA_CACHE_DIR"] = str(root / "numba")
        try:
            return _cases(root)
        finally:
            if cache is None:
                os.environ.pop("NUMBA_CACHE_DIR")
            else:
                os.environ["NUMBA_CACHE_DIR"] = cache


def _cases(root: Path) -> list[Row]:
    # Warm-up: a 1 s variant compiles every kernel a run reaches (the touch's too).
    _timed(_spec(root, "warm", variants=1, duration=1.0, seed=99), root / "warm", workers=1)
    spec = _spec(root, "short", variants=VARIANTS, duration=1.0)
    one, rows_one = _timed(spec, root / "one", workers=1)
    two, rows_two = _timed(spec, root / "two", workers=2)
    wall_one = statistics.median(float(r["wall_time_s"]) for r in rows_one)
    wall_two = statistics.median(float(r["wall_time_s"]) for r in rows_two)
    overheads = [float(r["overhead_s"]) for r in rows_one[1:]]
    first_overhead = float(rows_one[0]["overhead_s"])
    sim_walls = [float(r["wall_time_s"]) - float(r["overhead_s"]) for r in rows_one]

    import ray

    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    ray_start = time.perf_counter() - t0
    try:
        on_ray, _ = _timed(spec, root / "ray", ray=True, workers=2)
    finally:
        ray.shutdown()
    ray_per_variant = (on_ray - two) / VARIANTS

    memory = _spec(root, "memory", variants=MEMORY_VARIANTS, duration=0.05, seed=1)
    samples: dict[int, list[int]] = {}  # pid -> its RSS at each sample
    peaks: list[int] = []  # the largest worker's RSS at each sample

    def on_row(row, done, total):
        workers = {pid: rss for pid, rss in _children_rss().items() if rss > 100 * 1024}
        for pid, rss in workers.items():
            samples.setdefault(pid, []).append(rss)
        peaks.append(max(workers.values(), default=0))

    from drake_skin.sweep.runner import run_sweep

    run_sweep(memory, root / "memory", workers=2, on_row=on_row)
    half = len(peaks) // 2
    growth = max(peaks[half:]) / max(peaks[:half]) - 1
    per_variant = statistics.median((s[-1] - s[1]) / (len(s) - 2) for s in samples.values()
                                    if len(s) >= 4)
    ratio = one / two  # the throughputs: (VARIANTS / two) / (VARIANTS / one)
    overhead = statistics.median(overheads)
    ray_share = ray_per_variant / 2.0
    return [
        Row("sweep/throughput_1_worker", 60 * VARIANTS / one, "variants/min", "", None,
            f"{VARIANTS} variants of 1 s simulated, whole sweep {one:.1f} s (worker start "
            f"included); simulation {statistics.median(sim_walls):.2f} s a variant"),
        Row("sweep/throughput_2_workers", 60 * VARIANTS / two, "variants/min", "", None,
            f"the same {VARIANTS} variants, whole sweep {two:.1f} s"),
        Row("sweep/throughput_ratio_2_to_1", ratio, "x", f">= {RATIO_GOAL:g}",
            ratio >= RATIO_GOAL,
            f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end; a "
            f"variant's wall time (median) {wall_one:.2f} s on 1 worker, {wall_two:.2f} s on "
            "2 (the same work: more is CPU contention)"),
        Row("sweep/overhead_per_variant", overhead, "s", f"<= {OVERHEAD_GOAL:g} s",
            overhead <= OVERHEAD_GOAL,
            f"median of variants 2..{VARIANTS} on 1 worker (load, build, initialize, warm-up, "
            f"metrics); its first variant {first_overhead:.2f} s (imports, kernel cache load)"),
        Row("sweep/ray_overhead_per_variant", 100 * ray_share, "% of a 2 s variant",
            f"<= {100 * RAY_GOAL:g} %", ray_share <= RAY_GOAL,
            f"local Ray of 2 CPUs {on_ray:.1f} s vs 2 local workers {two:.1f} s for {VARIANTS} "
            f"variants: {ray_per_variant:+.2f} s a variant; ray.init {ray_start:.1f} s apart"),
        Row("sweep/worker_rss_growth", 100 * growth, "%", f"<= {100 * RSS_GOAL:g} %",
            growth <= RSS_GOAL,
            f"{MEMORY_VARIANTS} variants of 0.05 s on 2 workers ({len(samples)} processes, "
            f"replaced every {RECYCLE_AFTER} variants): peak RSS {max(peaks) / 1024:.0f} MB; "
            f"within a worker +{per_variant / 1024:.0f} MB a variant (Drake keeps the diagrams)"),
    ]
