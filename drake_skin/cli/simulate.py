"""``drake-skin simulate [SCENARIO]``: run a scenario headless, write its outputs."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate", help="run a scenario headless and write its outputs",
        description="Simulate a scenario (a YAML file or a bundled name; the embedded "
                    "default when omitted) and write summary.json, the time series "
                    "(CSV, NPZ), PNG plots and a self-contained Meshcat HTML recording "
                    "to --out.")
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario YAML file or bundled scenario name (default: embedded)")
    add_run_options(p)
    p.add_argument("--record-can", type=Path, default=None, metavar="LOG",
                   help="record the skin frames to a python-can log (.log, .asc, .blf)")
    p.set_defaults(handler=run)


def add_run_options(p) -> None:
    """Options shared by simulate and replay."""
    p.add_argument("--scenario-name", default=None,
                   help="pick one named scenario from a file that holds several")
    p.add_argument("--set", dest="overrides", action="append", default=None, metavar="YAML",
                   help="YAML overrides applied last, e.g. '{duration: 1.0}' (repeatable: "
                        "applied in order)")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds")
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default: out)")
    p.add_argument("--seed", type=int, default=None, help="random seed of the run")
    p.add_argument("--realtime", type=float, default=None, metavar="RATE",
                   help="target real-time rate (default: as fast as possible)")
    p.add_argument("--meshcat", action="store_true",
                   help="print the live Meshcat URL (Meshcat always runs on localhost)")
    p.add_argument("--mode-buttons", action="store_true",
                   help="Meshcat buttons that set the segments' modes (interactive runs)")
    p.add_argument("--keyboard", action="store_true",
                   help="read mode commands from stdin ('pull arm_link3', 'close', 'help')")
    p.add_argument("--no-recording", action="store_true",
                   help="no Meshcat and no HTML recording (faster)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def load_for_run(args):
    from drake_skin.scenario import load_scenario, validate_scenario

    scenario = load_scenario(args.scenario, scenario_name=args.scenario_name,
                             overrides=args.overrides)
    given = []
    if args.duration is not None:
        scenario.duration = args.duration
        given.append("--duration")
    if args.seed is not None:
        scenario.random_seed = args.seed
        given.append("--seed")
    if given:
        validate_scenario(scenario, where="/".join(given))
    return scenario


def run_with(args, scenario, **kwargs) -> int:
    from drake_skin.run.simulation import run_scenario

    meshcat = None
    if not args.no_recording or args.meshcat or args.mode_buttons:
        from drake_skin.visualization.meshcat_server import start_meshcat

        meshcat = start_meshcat()
        if args.meshcat or args.mode_buttons:
            print(f"meshcat: {meshcat.web_url()}", file=sys.stderr)
    commands = None
    if args.keyboard:
        from drake_skin.run.keyboard import HELP, KeyboardCommands
        from drake_skin.scenario import load_layout

        layout = load_layout(scenario)
        commands = KeyboardCommands(sys.stdin, links=layout.link_names, ids=layout.ids)
        print(HELP, file=sys.stderr)
    progress = not args.no_progress and sys.stderr.isatty()
    summary = run_scenario(scenario, args.out, meshcat=meshcat, realtime_rate=args.realtime,
                           progress=progress, mode_buttons=args.mode_buttons,
                           mode_commands=commands, **kwargs)
    print(json.dumps({k: summary[k] for k in
                      ("scenario", "sim_duration_s", "wall_time_s", "real_time_factor")}))
    print(f"wrote {args.out / 'summary.json'} and {len(summary.get('files', []))} more files",
          file=sys.stderr)
    return 0


def run(args) -> int:
    return run_with(args, load_for_run(args), record_can=args.record_can)
