"""Collect and run the ``bench_*`` cases; print a table; write JSON."""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path


@dataclass
class Row:
    """One line of the benchmark table."""

    case: str  # e.g. "inverse_bilinear/robust"
    value: float  # the median (or the single measured number)
    unit: str  # e.g. "us", "frames/s", "x realtime", "mm"
    goal: str = ""  # e.g. "<= 100 us"; empty when there is none
    met: bool | None = None  # whether the goal is met; None when there is no goal
    note: str = ""  # anything a reader needs (sizes, repeats)


def median_time(fn: Callable[[], object], *, repeats: int = 7, number: int = 1,
                warmup: int = 1) -> float:
    """Median wall time in seconds of ``number`` calls of ``fn`` (per call)."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t0) / number)
    return statistics.median(samples)


def discover(selected: list[str] | None = None) -> list[tuple[str, Callable[[], list[Row]]]]:
    import benchmarks

    cases = []
    for info in sorted(pkgutil.iter_modules(benchmarks.__path__), key=lambda m: m.name):
        if not info.name.startswith("bench_"):
            continue
        module = importlib.import_module(f"benchmarks.{info.name}")
        for name in sorted(dir(module)):
            if name.startswith("bench_") and callable(getattr(module, name)):
                full = f"{info.name[6:]}.{name[6:]}"
                if not selected or any(s in full for s in selected):
                    cases.append((full, getattr(module, name)))
    return cases


def format_table(rows: list[Row]) -> str:
    header = ("case", "median", "unit", "goal", "met", "note")
    lines = [(r.case, f"{r.value:.4g}", r.unit, r.goal,
              "" if r.met is None else ("yes" if r.met else "NO"), r.note) for r in rows]
    widths = [max(len(h), *(len(line[i]) for line in lines)) if lines else len(h)
              for i, h in enumerate(header)]
    out = [" | ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))]
    out.append("-|-".join("-" * w for w in widths))
    out += [" | ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)) for line in lines]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("-k", action="append", default=None,
                        help="run only cases whose name contains this (repeatable)")
    parser.add_argument("--json", type=Path, default=Path("benchmarks/results.json"),
                        help="where to write the rows as JSON (default: %(default)s)")
    args = parser.parse_args(argv)
    rows: list[Row] = []
    for name, fn in discover(args.k):
        print(f"running {name} ...", file=sys.stderr, flush=True)
        try:
            rows.extend(fn())
        except Exception as exc:  # a failing case is reported, the others still run
            rows.append(Row(name, float("nan"), "", note=f"FAILED: {exc!r}"))
    print(format_table(rows))
    meta = {"date": time.strftime("%Y-%m-%d"), "machine": platform.platform(),
            "python": platform.python_version(), "processor": platform.processor()}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"meta": meta, "rows": [asdict(r) for r in rows]}, indent=1))
    return 0 if all(r.met is not False for r in rows) and all(
        "FAILED" not in r.note for r in rows) else 1
