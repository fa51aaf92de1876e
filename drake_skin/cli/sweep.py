"""``drake-skin sweep SPEC --out DIR``: run a sweep's variants; results.csv and report.html.

``SPEC`` is a sweep spec file or the name of a bundled one (``drake-skin sweep
--list`` lists them; docs/sweeps.md).  The variants run on ``--workers`` local
processes (default: the cores), or on Ray with ``--ray`` (a local Ray; with an
ADDRESS, that cluster).  On stderr: a progress line with the ETA and the
number of failed variants so far; at the end ``wrote ...``; on stdout one JSON
line of the counts.  Rerunning with the same ``--out`` resumes: finished
variants are skipped.  A failed variant is a row of results.csv, not an error:
the exit code is 0 unless the sweep itself could not run (1).
"""

from __future__ import annotations

import json
from pathlib import Path

from drake_skin.cli.progress import Console, add_output_options


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep", help="run many seeded variants of a scenario; results.csv and report.html",
        description="Run every variant of a sweep spec (a YAML file or a bundled name) on "
                    "local worker processes or on Ray, append one row a variant to "
                    "DIR/results.csv (resuming a sweep already there) and write DIR/report.html, "
                    "the envelope of the peak contact forces. docs/sweeps.md has the format.")
    p.add_argument("spec", nargs="?", default=None,
                   help="sweep spec YAML file or bundled sweep name (see --list)")
    p.add_argument("--list", action="store_true", help="list the bundled sweep specs")
    p.add_argument("--out", type=Path, default=None,
                   help="the sweep's folder (default: sweep-NAME)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes, or a local Ray's CPUs (default: the cores)")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="run on Ray: a local Ray, or the cluster at ADDRESS "
                        "(needs pip install drake-skin[ray])")
    p.add_argument("--no-report", action="store_true", help="write results.csv only")
    add_output_options(p)
    p.set_defaults(handler=run)


def run_list(console: Console) -> int:
    from drake_skin.sweep.spec import bundled_sweeps, load_spec

    for name, path in bundled_sweeps().items():
        spec = load_spec(path)
        print(f"{name:<16} {spec.total:>6} variants  {spec.description}")
    return 0


def _names_a_spec(text: str) -> bool:
    from drake_skin.sweep.spec import bundled_sweeps

    return Path(text).suffix in (".yaml", ".yml") or text in bundled_sweeps()


def run(args) -> int:
    from drake_skin.errors import ConfigError

    console = Console.of(args)
    if args.list:
        return run_list(console)
    if args.spec is None and args.ray and _names_a_spec(args.ray):
        args.spec, args.ray = args.ray, ""  # `sweep --ray SPEC`: the spec, not an address
    if args.spec is None:
        raise ConfigError("needs a sweep spec (a file or a bundled name; --list lists them)",
                          where="sweep")
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"must be >= 1, got {args.workers}", where="--workers")
    from drake_skin.sweep.runner import RESULTS_NAME, run_sweep
    from drake_skin.sweep.spec import load_spec

    spec = load_spec(args.spec)
    out = args.out if args.out is not None else Path(f"sweep-{spec.name}")
    from drake_skin.jit import FULL_COMPILE_SECONDS, cache_is_cold

    if not args.ray and cache_is_cold():  # a cluster's workers have caches of their own
        console.info(f"the workers compile the control kernels first (about "
                     f"{FULL_COMPILE_SECONDS:.0f} s, once on this machine)")
    failed = 0
    where = f"on Ray ({args.ray})" if args.ray else ("on a local Ray" if args.ray == ""
                                                      else "locally")
    console.info(f"sweep {spec.name}: {spec.total} variants of {spec.scenario}, {where}")
    with console.progress(f"sweep {spec.name}", total=spec.total, unit="variants") as bar:
        def on_row(row, done, todo):
            nonlocal failed
            failed += row["status"] != "ok"
            bar.update(spec.total - todo + done, note=f"{failed} failed" if failed else "")
            if row["status"] != "ok":
                console.info(f"variant {row['variant']} failed: {row['error']}")

        result = run_sweep(spec, out, workers=args.workers, ray=args.ray is not None,
                           ray_address=args.ray or None, on_row=on_row)
    if result.skipped:
        console.info(f"resumed: {result.skipped} variants were done already")
    files = [out / RESULTS_NAME]
    if not args.no_report:
        from drake_skin.sweep.report import write_sweep_report

        files.append(write_sweep_report(spec, out, result.rows))
    print(json.dumps({"sweep": spec.name, "variants": spec.total, "finished": len(result.rows),
                      "ran": result.ran, "skipped": result.skipped, "failed": result.failed}))
    console.info("wrote " + " and ".join(str(f) for f in files))
    return 0
