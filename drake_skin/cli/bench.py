"""``drake-skin bench``: run the benchmark suite and print its table.

The suite is the source checkout's ``benchmarks/`` package, not part of the
installed package: the command runs ``python -m benchmarks`` in the checkout
this package was installed from (an editable install) or in the current folder
when that is a checkout, and otherwise says where the suite lives.

The table goes to stdout.  On stderr a progress line with the ETA (a terminal
only) follows the suite's ``running CASE ...`` lines; the ETA weighs each case
by how long it took last time (kept in ``$XDG_CACHE_HOME/drake_skin/
bench_seconds.json``), the cases never timed by the median of the others.
Anything else the suite prints on stderr is passed on, ``--quiet`` or not.
"""

from __future__ import annotations

import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

from drake_skin.cli.progress import Console, add_output_options
from drake_skin.errors import DrakeSkinError

#: Lists the suite's case names (benchmarks.runner.discover), one a line; argv: the -k filters.
LIST_CASES = ("import sys\nfrom benchmarks.runner import discover\n"
              "print('\\n'.join(name for name, _ in discover(sys.argv[1:] or None)))")
#: The line the suite prints on stderr as a case starts.
RUNNING = re.compile(r"^running (\S+) \.\.\.$")


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser("bench", help="run the benchmark suite (prints a table)",
                              description="Run benchmarks/ (medians, one run) and print a table.")
    p.add_argument("-k", action="append", default=None, help="only cases containing this")
    p.add_argument("--json", type=Path, default=None,
                   help="where to write the rows (default: the checkout's benchmarks/results.json)")
    add_output_options(p)
    p.set_defaults(handler=run)


def find_checkout() -> Path | None:
    """The source checkout holding ``benchmarks/``: the package's own, else the current folder."""
    package_parent = Path(__file__).resolve().parents[2]
    for folder in (package_parent, Path.cwd()):
        if all((folder / name).is_file() for name in ("benchmarks/runner.py", "pyproject.toml")):
            return folder
    return None


def seconds_file() -> Path:
    """Where the seconds each case took last time are kept (for the ETA)."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "drake_skin" / "bench_seconds.json"


def _read_seconds() -> dict[str, float]:
    try:
        data = json.loads(seconds_file().read_text())
    except (OSError, ValueError):
        return {}
    if not isinstance(data, dict):
        return {}
    return {str(k): float(v) for k, v in data.items() if isinstance(v, int | float) and v > 0}


def _write_seconds(seconds: dict[str, float]) -> None:
    try:
        path = seconds_file()
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({**_read_seconds(), **seconds}, indent=1, sort_keys=True))
    except OSError:
        pass  # only the next ETA is worse


def _list_cases(checkout: Path, filters: list[str]) -> list[str] | None:
    """The suite's case names (None if it cannot say: the run itself will tell why)."""
    listed = subprocess.run([sys.executable, "-c", LIST_CASES, *filters], cwd=checkout,
                            capture_output=True, text=True, check=False)
    return listed.stdout.split() if listed.returncode == 0 else None


def run(args) -> int:
    checkout = find_checkout()
    if checkout is None:
        raise DrakeSkinError("the benchmark suite lives in benchmarks/ of the drake_skin source "
                             "checkout, not in the installed package: run `drake-skin bench` "
                             "(or `python -m benchmarks`) inside a checkout")
    json_path = (args.json or checkout / "benchmarks" / "results.json").resolve()
    argv = [sys.executable, "-m", "benchmarks", "--json", str(json_path)]
    for k in args.k or []:
        argv += ["-k", k]
    console = Console.of(args)
    cases = _list_cases(checkout, args.k or []) if console.show_progress else None
    last = _read_seconds()
    typical = statistics.median(last.values()) if last else 1.0
    weight = {name: last.get(name, typical) for name in cases or ()}
    took: dict[str, float] = {}
    with console.progress("bench", total=sum(weight.values()) or 1.0, counts="") as bar, \
            subprocess.Popen(argv, cwd=checkout, stderr=subprocess.PIPE, text=True) as child:
        done, current, started = 0.0, None, time.perf_counter()
        for line in child.stderr:
            line = line.rstrip("\n")
            case = RUNNING.match(line)
            if case is None:
                console.say(line)
                continue
            now = time.perf_counter()
            if current is not None:
                took[current] = now - started
                done += weight.get(current, 0.0)
            current, started = case.group(1), now
            if cases is None:
                console.info(line)
            else:
                k = cases.index(current) + 1 if current in cases else len(took) + 1
                bar.update(done, note=f"case {k}/{len(cases)}: {current}")
        code = child.wait()
    if current is not None and code in (0, 1):
        took[current] = time.perf_counter() - started
    _write_seconds(took)
    return code
