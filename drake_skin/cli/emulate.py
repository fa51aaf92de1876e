"""``drake-skin emulate [SCENARIO]`` and ``drake-skin hardware [SCENARIO]``: no robot needed.

``emulate`` runs the robot emulator (:mod:`drake_skin.station.emulator`) in this process:
the scenario's simulated station behind emulated CiA 402 drives and its skin on
the skin bus, in real time, until interrupted (or ``--duration``).  Without
``--hub`` it first starts a socketcand hub process at the scenario's bus address
(127.0.0.1:29536 by default); with ``--hub HOST:PORT`` both buses use that hub (or
a real socketcand daemon) instead.  When the hub cannot listen because the
address is taken, the error names what holds it (e.g. a stale hub and its pid).
Ctrl-C or SIGTERM ends the emulation: it prints its report and exits with 130
or 143, and the hub process ends with it (also when ``emulate`` is killed
outright: the hub watches its parent, see
:func:`~drake_skin.bus.transport.supervise_child`).

``hardware`` runs the controller against the robot through the hardware station
(:func:`drake_skin.run.hardware.run_hardware`), in real time, with the outcome
monitors of a simulation on the measured data.  With ``--out DIR`` it writes the
files of ``drake-skin simulate`` (``scenario.yaml``, ``summary.json`` with the
station's health under ``hardware``, the time series, the PNG plots,
``report.html``).  On stdout one JSON line: the run's figures and the
interface's verdict (mode, trip reasons, ticks, overruns, failed checks); on
stderr the scenario's checks as ``simulate`` tells them.  Exit code 2 when the
interface tripped, else 3 when a check failed (unless ``--no-checks``), else 0;
SIGTERM disables the drives, closes the buses and exits with 143 (Ctrl-C: 130).
Try the hardware path, and compare it with a simulation::

    drake-skin emulate hardware_push                              # terminal 1
    drake-skin hardware hardware_push --enable --out out/hw      # terminal 2
    drake-skin simulate hardware_push --out out/sim
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import sys
import time
from pathlib import Path

from drake_skin.cli.progress import add_output_options

log = logging.getLogger(__name__)

#: The keys of a hardware run's summary on ``drake-skin hardware``'s JSON line.
HARDWARE_LINE = ("scenario", "sim_duration_s", "wall_time_s", "real_time_factor", "mode",
                 "reasons", "ticks", "overruns", "checks_failed")

#: The exit code of a hardware run whose interface tripped (it wins over failed checks).
TRIPPED = 2


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "emulate", help="run the robot emulator: simulated robot on CAN (CiA 402 + skin)",
        description="Run the emulated robot of a scenario (a YAML file or a bundled name; "
                    "e.g. hardware_push) in real time: CiA 402 drives on the scenario's "
                    "hardware.drive_bus, skin frames on hardware.skin_bus.  Starts a "
                    "socketcand hub on loopback unless --hub names one.")
    _scenario_arguments(p)
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="stop after this much wall time (default: until interrupted)")
    p.add_argument("--period", type=float, default=None, metavar="SECONDS",
                   help="emulator step (default 0.005)")
    p.add_argument("--start-now", action="store_true",
                   help="start the scenario at once, not when the drives are enabled")
    p.set_defaults(handler=run_emulate)
    h = subparsers.add_parser(
        "hardware", help="run the controller against the robot (or the emulator)",
        description="Run a scenario's controller through the hardware station in real "
                    "time, with the outcome monitors of a simulation on the measured data; "
                    "with --out, write the files of `drake-skin simulate` (scenario.yaml, "
                    "summary.json, time series, plots, report.html).  The robot is only "
                    "enabled with --enable (or hardware.interface.enable_on_start).  Exit "
                    "code 2 when the interface tripped, else 3 when a check failed (unless "
                    "--no-checks).")
    _scenario_arguments(h)
    h.add_argument("--duration", type=float, default=None, help="sim seconds (default: "
                   "the scenario's duration)")
    h.add_argument("--enable", action="store_true",
                   help="enable the robot as soon as every watchdog is clear")
    h.add_argument("--out", type=Path, default=None,
                   help="write scenario.yaml, summary.json, the time series, the plots and "
                        "report.html to this folder (default: nothing written)")
    h.add_argument("--no-checks", action="store_true",
                   help="report the scenario's checks but do not exit 3 when one fails")
    add_output_options(h)
    h.set_defaults(handler=run_hardware_command)


def _scenario_arguments(p) -> None:
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario YAML file or bundled scenario name (default: embedded)")
    p.add_argument("--scenario-name", default=None,
                   help="pick one named scenario from a file that holds several")
    p.add_argument("--set", dest="overrides", action="append", default=None, metavar="YAML",
                   help="YAML overrides applied last, e.g. '{hardware: {...}}'")
    p.add_argument("--hub", default=None, metavar="HOST:PORT",
                   help="socketcand hub (or daemon) for both buses, instead of the "
                        "scenario's address")


def parse_hub(text: str) -> tuple[str, int]:
    """``HOST:PORT`` → (host, port); ValueError otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--hub needs HOST:PORT, got {text!r}")
    return host.strip("[]"), int(port)


def _load(args):
    from drake_skin.bus.config import socketcand_config
    from drake_skin.errors import ConfigError
    from drake_skin.scenario import load_scenario, set_option_names

    scenario = load_scenario(args.scenario, scenario_name=args.scenario_name,
                             overrides=args.overrides,
                             override_names=set_option_names(args.overrides))
    if args.hub is not None:
        try:
            host, port = parse_hub(args.hub)
        except ValueError as exc:
            raise ConfigError(str(exc), item="--hub") from None
        hw = scenario.hardware
        scenario.hardware = dataclasses.replace(
            hw, drive_bus=socketcand_config(hw.drive_bus.channel, host=host, port=port),
            skin_bus=socketcand_config(hw.skin_bus.channel, host=host, port=port))
    return scenario


def run_emulate(args) -> int:
    from drake_skin.bus.transport import exit_on_signals

    with exit_on_signals():  # SIGTERM: the emulator and the hub stop, exit code 143
        return _emulate(args)


def _emulate(args) -> int:
    from drake_skin.bus.connection import is_loopback, open_bus
    from drake_skin.bus.transport import (
        EXIT_SIGINT,
        AddressInUseError,
        Terminated,
        start_hub_process,
    )
    from drake_skin.errors import BusError, ConfigError
    from drake_skin.station.emulator import EmulatorConfig, RobotEmulator

    scenario = _load(args)
    hw = scenario.hardware
    config = EmulatorConfig(start_on_enable=not args.start_now)
    if args.period is not None:
        config.period = args.period
    hub = None
    if args.hub is None:
        if hw.drive_bus.interface != "socketcand":
            raise ConfigError("without --hub, the emulator starts a socketcand hub, but "
                              f"hardware.drive_bus is {hw.drive_bus.interface!r}",
                              item="hardware.drive_bus", field="interface")
        host = str(hw.drive_bus.kwargs.get("host", "127.0.0.1"))
        port = int(hw.drive_bus.kwargs.get("port", 29536))
        if not is_loopback(host):
            raise ConfigError(f"the emulator's hub binds loopback only, not {host!r}; "
                              "use --hub for another address", item="hardware.drive_bus",
                              field="kwargs.host")
        try:
            hub = start_hub_process(host, port)
        except AddressInUseError as exc:
            if not exc.socketcand:
                raise
            raise BusError(f"{exc}; or let both sides use it with --hub {host}:{port}") \
                from None
        print(f"socketcand hub on {host}:{hub.port} (pid {hub.pid})", file=sys.stderr)
    code, result = 0, None
    try:
        drives = open_bus(hw.drive_bus)
        try:
            skin = open_bus(hw.skin_bus)
        except BaseException:
            drives.shutdown()
            raise
        emulator = RobotEmulator(scenario, drives, skin, config)
        with emulator:
            last = [time.monotonic()]

            def report() -> bool:
                now = time.monotonic()
                if now - last[0] >= 1.0:
                    last[0] = now
                    s = emulator.status()
                    states = sorted(set(s["drive_states"].values()))
                    print(f"sim {s['sim_time']:7.2f} s  frames {s['frames_sent']:6d}  "
                          f"drives: {', '.join(states)}  lag {s['max_lag']:.3f} s",
                          file=sys.stderr)
                return False

            # Ctrl-C or SIGTERM ends the emulation: the report, then exit 130 / 143 (the
            # Terminated goes on up, so that nothing runs on after a SIGTERM).
            try:
                print(f"emulating {scenario.name!r}: drives {hw.drive_bus.channel!r} (nodes "
                      f"{emulator.node_ids}), skin {hw.skin_bus.channel!r}; "
                      + ("waiting for the drives to be enabled" if not emulator.started
                         else "started"), file=sys.stderr)
                emulator.run(args.duration, between_steps=report)
            except KeyboardInterrupt:
                code = EXIT_SIGINT
                print("emulation stopped by SIGINT", file=sys.stderr)
            except Terminated as exc:
                print(f"emulation stopped by {exc.signal_name}", file=sys.stderr)
                raise
            finally:
                result = emulator.result()
    finally:
        if hub is not None:
            hub.stop()
        if result is not None:
            print(json.dumps({
                "scenario": scenario.name, "sim_time_s": round(result.sim_time, 3),
                "steps": result.steps, "frames_sent": result.frames_sent,
                "real_time_factor": _finite(result.realtime_factor),
                "max_lag_s": _finite(result.max_lag)}))
    return code


def _finite(value: float) -> float | None:
    """``value``, or None (JSON null) when it is not finite (never started: nan)."""
    return value if math.isfinite(value) else None


def run_hardware_command(args) -> int:
    from drake_skin.bus.transport import exit_on_signals

    with exit_on_signals():  # SIGTERM: the drives are disabled, the buses closed, exit 143
        return _hardware(args)


def _hardware(args) -> int:
    from drake_skin.cli.progress import Console
    from drake_skin.cli.simulate import report_checks
    from drake_skin.run.hardware import run_hardware
    from drake_skin.run.outputs import jsonable

    console = Console.of(args)
    console.tell_compiles()
    scenario = _load(args)
    duration = scenario.duration if args.duration is None else args.duration
    with console.progress(f"hardware {scenario.name}", total=duration,
                          counts="t = {n:.2f} / {total:.2f} s") as bar:
        summary = run_hardware(scenario, args.duration, out_dir=args.out, enable=args.enable,
                               on_step=lambda t, health: bar.update(t, note=health["mode"]))
    print(json.dumps(jsonable({k: summary[k] for k in HARDWARE_LINE})))
    if args.out is not None:
        console.info(f"wrote {args.out / 'summary.json'} and "
                     f"{len(summary.get('files', []))} more files")
    code = report_checks(summary, console, strict=not args.no_checks)
    if summary["mode"] == "tripped":
        console.say("hardware: the interface tripped: " + "; ".join(summary["reasons"]))
        return TRIPPED
    return code
