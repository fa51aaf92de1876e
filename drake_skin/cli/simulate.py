"""``drake-skin simulate [SCENARIO]``: run a scenario headless, write its outputs."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate", help="run a scenario headless and write summary.json",
        description="Simulate a scenario (a YAML file or a bundled name; the embedded "
                    "default when omitted) and write its outputs to --out.")
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario YAML file or bundled scenario name (default: embedded)")
    p.add_argument("--scenario-name", default=None,
                   help="pick one named scenario from a file that holds several")
    p.add_argument("--set", dest="overrides", default=None, metavar="YAML",
                   help="YAML overrides applied last, e.g. '{duration: 1.0}'")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds")
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default: out)")
    p.add_argument("--seed", type=int, default=None, help="random seed of the run")
    p.add_argument("--realtime", type=float, default=None, metavar="RATE",
                   help="target real-time rate (default: as fast as possible)")
    p.add_argument("--meshcat", action="store_true",
                   help="serve a Meshcat visualization on localhost")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=run)


def run(args) -> int:
    from drake_skin.scenario import load_scenario
    from drake_skin.simulation import run_scenario

    scenario = load_scenario(args.scenario, scenario_name=args.scenario_name,
                             overrides=args.overrides)
    if args.duration is not None:
        scenario.duration = args.duration
    if args.seed is not None:
        scenario.random_seed = args.seed
    meshcat = None
    if args.meshcat:
        from drake_skin.visualization import start_meshcat

        meshcat = start_meshcat()
        print(f"meshcat: {meshcat.web_url()}", file=sys.stderr)
    progress = not args.no_progress and sys.stderr.isatty()
    summary = run_scenario(scenario, args.out, meshcat=meshcat, realtime_rate=args.realtime,
                           progress=progress)
    print(json.dumps({k: summary[k] for k in
                      ("scenario", "sim_duration_s", "wall_time_s", "real_time_factor")}))
    print(f"wrote {args.out / 'summary.json'}", file=sys.stderr)
    return 0
