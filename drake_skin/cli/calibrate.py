"""``drake-skin calibrate [SCENARIO] [--sim] [--segments IDS] --out FILE``: calibrate the skin.

Interactive calibration (paper section 4.4, ``docs/calibration.md``): the
characteristic points of each requested segment are highlighted one by one (on
the terminal, and in Meshcat with ``--meshcat``); the person presses them on
the live CAN bus (or, with ``--sim``, a virtual user presses them with the
simulated hand).  The result is written to ``--out`` in the skin-layout schema
once every requested segment is done; progress is kept in
``OUT.progress.json``, so the same command resumes an interrupted calibration.
The report goes to ``OUT.report.json``.

While it runs: a progress line with the ETA on stderr (a terminal only: the
point, the segment k of N); with ``--sim`` nothing else but what was found on
disk and the files written; on a live bus also the prompts and mistakes the
person must see.  At the end a short summary on stdout.  Every event and the
full per-segment table go to ``OUT.log`` (appended, one block per run); with
``--verbose`` also to the terminal.  ``--quiet`` leaves the summary, the
prompts of a live calibration and what was found on disk.

Running it again checks the disk, not only the progress file: a progress file
is validated in full and refused in one line if corrupt (``--restart``, or
deleting it, starts over); a calibration file or report that the progress
says was written but is missing or unreadable is rewritten from the progress,
and the message says so.  ``wrote X`` is printed once X is there.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from drake_skin.cli.progress import Console, add_output_options


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate", help="interactive skin calibration (live bus or --sim)",
        description="Calibrate the skin's voltage quads, tares and pressure gains by "
                    "pressing highlighted points; resume an interrupted run with the same "
                    "command.")
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario YAML file or bundled name (robot, skin layout, sim skin)")
    p.add_argument("--out", type=Path, required=True,
                   help="calibration file to write (skin-layout YAML); its previous content, "
                        "if any, is the starting calibration")
    p.add_argument("--segments", default=None, metavar="IDS",
                   help="segment ids to calibrate, e.g. '3,21,40-42' (default: all)")
    p.add_argument("--sim", action="store_true",
                   help="simulate: a seeded virtual user presses with the simulated hand")
    p.add_argument("--set", dest="overrides", action="append", default=None, metavar="YAML",
                   help="scenario overrides, e.g. '{sim_skin: {quad_distortion: 0.2}}'")
    p.add_argument("--config", dest="config", default=None, metavar="YAML",
                   help="calibration settings, e.g. '{press_timeout: 20, check_points: 0}'")
    p.add_argument("--user", dest="user", default=None, metavar="YAML",
                   help="virtual user settings (--sim), e.g. '{offset: 0.003}'")
    p.add_argument("--seed", type=int, default=None,
                   help="random seed of the simulated skin and of the virtual user")
    p.add_argument("--keep-pose", action="store_true",
                   help="use the scenario's robot configuration instead of the calibration "
                        "pose (arm straight up, every point reachable)")
    p.add_argument("--restart", action="store_true",
                   help="discard the progress file (OUT.progress.json) and start afresh; "
                        "also the way out of a progress file that is refused as corrupt")
    p.add_argument("--meshcat", action="store_true",
                   help="show the robot and the highlighted points in Meshcat (localhost)")
    p.add_argument("--interface", default="socketcan",
                   help="python-can interface of the live bus (default: socketcan)")
    p.add_argument("--channel", default="can0", help="CAN channel (default: can0)")
    p.add_argument("--bitrate", type=int, default=1_000_000, help="bit rate (default: 1e6)")
    p.add_argument("--press-force", type=float, default=None, metavar="N",
                   help="live bus: the known force [N] of every press (a force probe or "
                        "weight) for fitting k_press; without it k_press is kept")
    add_output_options(p)
    p.set_defaults(handler=run)


def log_path(out: Path) -> Path:
    """Where the events and the full report of a calibration go: ``OUT.log``."""
    return out.with_name(out.name + ".log")


#: Events a person at a live bus must see (the rest go to the log and to --verbose).
LIVE_EVENTS = frozenset({"tare", "tare_restarted", "prompt", "mistake"})


class _Output:
    """Where a calibration's events go: the log file, the progress line, the terminal."""

    def __init__(self, console: Console, session, log, *, live: bool):
        self.console, self.session, self.log, self.live = console, session, log, live
        calibrate = sum(len(points) for points in session.plan.values())
        self.calibrate_total = calibrate
        self.total = calibrate + len(session.checks) * len(session.segment_ids)
        self.bar = console.progress("calibrate", total=self.total, unit="points")

    def __call__(self, event) -> None:
        self.log.write(event.message + "\n")
        self.log.flush()
        told = event.kind == "found" or (self.live and event.kind in LIVE_EVENTS)
        if told or self.console.verbose:
            self.console.say(event.message)
        elif event.kind == "written":
            self.console.info(event.message)
        prompt = event.prompt
        if event.kind == "prompt":
            done = prompt.number - 1 + (self.calibrate_total if prompt.kind == "check" else 0)
            k = self.session.segment_ids.index(prompt.segment_id) + 1
            what = "check, " if prompt.kind == "check" else ""
            self.bar.update(done, note=f"{what}segment {prompt.segment_id} "
                                       f"({k} of {len(self.session.segment_ids)})")
        elif event.kind == "done":
            self.bar.update(self.total)


def _yaml(schema, text: str | None, where: str, defaults=None):
    from pydrake.common.yaml import yaml_load_typed

    from drake_skin.errors import ConfigError

    defaults = defaults if defaults is not None else schema()
    if not text:
        return defaults
    try:
        return yaml_load_typed(schema=schema, data=text, defaults=defaults)
    except (RuntimeError, ValueError, TypeError) as exc:
        raise ConfigError(str(exc).strip().splitlines()[0], where=where) from None


def run(args) -> int:
    from drake_skin.calibration.config import CalibrationConfig
    from drake_skin.calibration.display import CalibrationDisplay, calibration_pose
    from drake_skin.calibration.points import parse_segment_ids
    from drake_skin.calibration.progress import report_path
    from drake_skin.calibration.report import format_report, format_summary, write_report
    from drake_skin.calibration.session import CalibrationSession
    from drake_skin.errors import ConfigError
    from drake_skin.scenario import load_layout, load_scenario, set_option_names

    force = args.press_force
    if force is not None and not (math.isfinite(force) and force > 0.0):
        raise ConfigError(f"must be a finite force > 0 N, got {force:g}", where="--press-force")
    scenario = load_scenario(args.scenario, overrides=args.overrides,
                             override_names=set_option_names(args.overrides))
    if args.seed is not None:
        scenario.random_seed = args.seed
    if not args.keep_pose:
        scenario = calibration_pose(scenario)
    layout = load_layout(scenario)
    base, unreadable = _starting_calibration(args, layout)
    segments = parse_segment_ids(args.segments, base)
    sim = None
    if args.sim:
        from drake_skin.calibration.sim import sim_calibration_config

        config = _yaml(CalibrationConfig, args.config, "--config", sim_calibration_config())
    else:
        config = _yaml(CalibrationConfig, args.config, "--config")
    config.validate("--config")
    console = Console.of(args)
    console.tell_compiles()
    meshcat = None
    if args.meshcat:
        from drake_skin.visualization.meshcat_server import start_meshcat

        meshcat = start_meshcat()
        console.info(f"meshcat: {meshcat.web_url()}")
    if args.sim:
        from drake_skin.calibration.sim import build_calibration_sim

        sim = build_calibration_sim(scenario, meshcat=meshcat)
    opening = []  # what the session found on disk and did, told once it is usable
    session = CalibrationSession(base, segments, args.out, config=config, restart=args.restart,
                                 on_event=opening.append)
    if unreadable is not None and not session.resumed:  # nothing saved to start from
        raise unreadable
    log_file = log_path(args.out)
    log_file.parent.mkdir(parents=True, exist_ok=True)
    with log_file.open("a", encoding="utf-8") as log:
        log.write(f"# drake-skin calibrate {'--sim ' if args.sim else ''}of segments "
                  f"{segments}, {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
        output = _Output(console, session, log, live=not args.sim)
        listeners = [output]

        def on_event(event) -> None:
            for listener in listeners:
                listener(event)

        session.on_event = on_event
        for event in opening:
            on_event(event)
        if unreadable is not None and not session.progress.written:
            console.say(f"{args.out}: unreadable ({unreadable}); the calibration goes on from "
                        f"the starting calibration saved in {session.progress_file}")
        already = session.done
        extra = {"scenario": scenario.name, "segments": segments, "sim": bool(args.sim)}
        start = time.perf_counter()
        with output.bar:
            if already:
                console.info(f"{args.out}: the calibration of segments {segments} is already "
                             f"complete (see {session.progress_file}; --restart calibrates "
                             "again)")
            elif args.sim:
                extra.update(_run_sim(args, sim, session, meshcat, listeners, log))
            else:
                _run_live(args, scenario, session, base, meshcat, listeners, CalibrationDisplay)
        reports = session.reports()
        if args.sim:  # the simulation knows the truth: 100 random presses per segment
            from drake_skin.calibration.sim import truth_errors

            truth = truth_errors(session, sim)
            for r in reports:
                r.extra["random_presses"] = truth.get(r.segment_id, {})
        table = format_report(reports)
        log.write(table + "\n")
        print(table if console.verbose else
              format_summary(reports, seconds=None if already else time.perf_counter() - start))
        report = report_path(args.out)
        state = None if not already else _report_state(report, segments)
        if not already or state is not None:
            write_report(report, reports, **extra)
        _check_written(args.out)
        _check_written(report)
        if not already:
            console.info(f"wrote {args.out} and {report} (every event: {log_file})")
        elif state is not None:
            console.say(f"{report}: {state}; rewrote it from {session.progress_file.name}")
    return 0


def _starting_calibration(args, layout):
    """The calibration to start from, and the error of an unreadable ``--out`` (or None).

    An existing ``--out`` is the starting calibration (its geometry must be the
    scenario's).  If it cannot be read but a progress file is there (and not
    ``--restart``), the scenario's layout stands in: the progress holds the
    starting calibration, and the session rewrites a written file from it.
    """
    from drake_skin.calibration.progress import layout_fingerprint, progress_path
    from drake_skin.errors import ConfigError
    from drake_skin.skin.layout import load_skin_layout

    if not args.out.exists():
        return layout, None
    try:
        base = load_skin_layout(args.out)
    except (OSError, RuntimeError, ValueError) as exc:  # ConfigError among them
        if args.restart or not progress_path(args.out).exists():
            raise
        error = exc if isinstance(exc, ConfigError) else ConfigError(
            str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__,
            where=str(args.out))
        return layout, error
    if layout_fingerprint(base) != layout_fingerprint(layout):
        raise ConfigError(f"its geometry differs from the scenario's skin layout "
                          f"{layout.source}; choose another --out", where=str(args.out))
    return base, None


def _report_state(path: Path, segments) -> str | None:
    """None if ``path`` is the report of ``segments``, else what is wrong with it."""
    import json

    if not path.exists():
        return "missing"
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as exc:
        return f"unreadable ({type(exc).__name__})"
    rows = data.get("segments") if isinstance(data, dict) else None
    ids = [r.get("segment_id") for r in rows if isinstance(r, dict)] \
        if isinstance(rows, list) else None
    if ids != list(segments):
        return f"not the report of segments {list(segments)}"
    return None


def _check_written(path: Path) -> None:
    from drake_skin.errors import CalibrationError

    if not path.is_file():
        raise CalibrationError("was not written (it is not there)", where=str(path))


def _run_sim(args, sim, session, meshcat, listeners, log) -> dict:
    from drake_skin.calibration.display import CalibrationDisplay
    from drake_skin.calibration.sim import VirtualUserConfig, run_simulated_calibration

    user = _yaml(VirtualUserConfig, args.user, "--user")
    if args.seed is not None:
        user.seed = args.seed
    user.validate("--user" if args.seed is None else "--user/--seed")
    if meshcat is not None:
        listeners.append(CalibrationDisplay(meshcat, session.layout, sim.spot_of))
    stats = run_simulated_calibration(session, sim, user)
    stats.pop("gauge_vs_truth", None)
    log.write(f"simulated {stats['episodes']} episodes: {stats['sim_time_s']:.1f} s simulated "
              f"in {stats['wall_time_s']:.1f} s\n")
    return {"simulation": stats}


def _run_live(args, scenario, session, base, meshcat, listeners, display_class) -> None:
    from drake_skin.bus.config import CanBusConfig
    from drake_skin.bus.connection import open_bus
    from drake_skin.calibration.display import display_model
    from drake_skin.calibration.live import run_bus_calibration

    if meshcat is not None:
        listeners.append(display_class(meshcat, base, display_model(scenario, meshcat, base)))
    bus = open_bus(CanBusConfig(interface=args.interface, channel=args.channel,
                                bitrate=args.bitrate))
    force = args.press_force
    try:
        run_bus_calibration(session, bus,
                            force_gauge=None if force is None else (lambda: force))
    finally:
        bus.shutdown()
