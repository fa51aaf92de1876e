"""``drake-skin bench``: run the benchmark suite and print its table."""

from __future__ import annotations

import sys
from pathlib import Path

from drake_skin.scenario import REPO_ROOT


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser("bench", help="run the benchmark suite (prints a table)",
                              description="Run benchmarks/ (medians, one run) and print a table.")
    p.add_argument("-k", action="append", default=None, help="only cases containing this")
    p.add_argument("--json", type=Path, default=Path("benchmarks/results.json"))
    p.set_defaults(handler=run)


def run(args) -> int:
    sys.path.insert(0, str(REPO_ROOT))
    from benchmarks.runner import main as bench_main

    argv = ["--json", str(args.json)]
    for k in args.k or []:
        argv += ["-k", k]
    return bench_main(argv)
