"""``drake-skin simulate [SCENARIO]``: run a scenario headless, write its outputs.

On stderr: the one-time kernel compile's announcement, a progress line with
the ETA while simulating (a terminal only), ``meshcat: URL`` with
``--meshcat``, and ``wrote ...`` at the end; on stdout one JSON line of the
run's figures.  ``--quiet`` leaves the JSON line alone (errors still print).
No Meshcat server is offered without ``--meshcat`` (or ``--mode-buttons``):
the ``meshcat.html`` recording is made on one that listens on 127.0.0.1 on an
ephemeral port and is never announced (Drake's Meshcat has no server-less
mode); ``--no-recording`` skips it.

The run judges the scenario's declared checks (``checks:`` in its YAML,
docs/report.md): ``report.html`` shows the verdicts, stderr names each failed
one, and the exit code is :data:`CHECKS_FAILED` (3) when one failed, unless
``--no-checks`` (then 0: only reported).  Errors exit 1.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from drake_skin.cli.progress import Console, add_output_options


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate", help="run a scenario headless and write its outputs",
        description="Simulate a scenario (a YAML file or a bundled name; the embedded "
                    "default when omitted) and write scenario.yaml, summary.json, the time series "
                    "(CSV, NPZ), PNG plots, a self-contained Meshcat HTML recording and "
                    "report.html (the verdicts of the scenario's checks) to --out. Exit code 3 "
                    "when a check failed (unless --no-checks), 1 on an error.")
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario YAML file or bundled scenario name (default: embedded)")
    add_run_options(p)
    p.add_argument("--record-can", type=Path, default=None, metavar="LOG",
                   help="record the skin frames to a python-can log (.log, .asc, .blf)")
    p.set_defaults(handler=run)


def add_scenario_options(p) -> None:
    """The options that make the scenario of a run (:func:`load_for_run` reads them)."""
    p.add_argument("--scenario-name", default=None,
                   help="pick one named scenario from a file that holds several")
    p.add_argument("--set", dest="overrides", action="append", default=None, metavar="YAML",
                   help="YAML overrides applied last, e.g. '{duration: 1.0}' (repeatable: "
                        "applied in order)")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds")
    p.add_argument("--seed", type=int, default=None, help="random seed of the run")


def add_run_options(p) -> None:
    """Options shared by simulate and replay."""
    add_scenario_options(p)
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default: out)")
    p.add_argument("--realtime", type=float, default=None, metavar="RATE",
                   help="target real-time rate (default: as fast as possible)")
    p.add_argument("--meshcat", action="store_true",
                   help="start a live Meshcat server on localhost and print its URL")
    p.add_argument("--mode-buttons", action="store_true",
                   help="Meshcat buttons that set the segments' modes (implies --meshcat)")
    p.add_argument("--keyboard", action="store_true",
                   help="read mode commands from stdin ('pull arm_link3', 'close', 'help')")
    p.add_argument("--no-recording", action="store_true",
                   help="no meshcat.html recording (faster)")
    p.add_argument("--no-checks", action="store_true",
                   help="report the scenario's checks but exit 0 when one fails")
    add_output_options(p)


def load_for_run(args):
    """The scenario of a run: the layers, then ``--duration`` and ``--seed``, validated."""
    from drake_skin.scenario import load_scenario, set_option_names, validate_scenario

    scenario = load_scenario(args.scenario, scenario_name=args.scenario_name,
                             overrides=args.overrides,
                             override_names=set_option_names(args.overrides))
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
    """Run ``scenario`` as ``args`` say (simulate and replay); ``kwargs`` go to run_scenario."""
    from drake_skin.run.simulation import run_scenario

    console = Console.of(args)
    console.tell_compiles()
    meshcat = None
    if args.meshcat or args.mode_buttons:
        from drake_skin.visualization.meshcat_server import start_meshcat

        meshcat = start_meshcat()
        console.info(f"meshcat: {meshcat.web_url()}")
    elif not args.no_recording:
        from drake_skin.visualization.meshcat_server import recording_meshcat

        meshcat = recording_meshcat()
    commands = None
    if args.keyboard:
        from drake_skin.run.keyboard import HELP, KeyboardCommands
        from drake_skin.scenario import load_layout

        layout = load_layout(scenario)
        commands = KeyboardCommands(sys.stdin, links=layout.link_names, ids=layout.ids)
        console.info(HELP)
    with console.progress(f"{args.command} {scenario.name}", total=scenario.duration,
                          counts="t = {n:.2f} / {total:.2f} s") as bar:
        summary = run_scenario(scenario, args.out, meshcat=meshcat,
                               recording=not args.no_recording, realtime_rate=args.realtime,
                               on_progress=lambda t, duration: bar.update(t, total=duration),
                               mode_buttons=args.mode_buttons, mode_commands=commands,
                               **kwargs)
    print(json.dumps({k: summary[k] for k in
                      ("scenario", "sim_duration_s", "wall_time_s", "real_time_factor")}))
    console.info(f"wrote {args.out / 'summary.json'} and {len(summary.get('files', []))} more "
                 "files")
    return report_checks(summary, console, strict=not args.no_checks)


#: The exit code of a run whose declared checks did not all pass.
CHECKS_FAILED = 3


def report_checks(summary: dict, console, *, strict: bool = True) -> int:
    """Tell the verdicts of the run's checks on stderr (nothing when it declares
    none); :data:`CHECKS_FAILED` when one failed and ``strict``, else 0."""
    verdicts = summary.get("checks", [])
    failed = [v for v in verdicts if not v["passed"]]
    if not failed:
        if verdicts:
            console.info(f"checks: all {len(verdicts)} passed (report.html)")
        return 0
    console.say(f"checks: {len(failed)} of {len(verdicts)} failed (report.html)")
    for v in failed:
        console.say(f"  failed: {v['name']}: {v['reason']}")
    return CHECKS_FAILED if strict else 0


def run(args) -> int:
    return run_with(args, load_for_run(args), record_can=args.record_can)
