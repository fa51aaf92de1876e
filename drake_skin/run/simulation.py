"""Run a scenario headless and write its outputs (the main job).

``run_scenario(scenario, out_dir)`` builds the whole diagram, simulates it for
``scenario.duration`` and writes ``out_dir/summary.json``: the sim duration, the
wall time, the real-time factor, the final configuration, and the outcome
metrics that the monitors of the diagram collect.

Timing: the first two simulated steps (plant steps) are the warm-up: on a
machine whose kernel cache is empty they compile the kernels of every per-tick
stage (see :mod:`drake_skin.jit`).  ``wall_time_s`` and ``real_time_factor``
time the rest of the run, without any compile that still happens in it (a
kernel first called later); ``startup_s`` is the wall time from the call to the
end of the warm-up (building, initializing, compiling) and ``compile_time_s``
the time spent compiling in the whole call.  With ``DRAKE_SKIN_FIRST_STEP_STAMP=1`` in
the environment, the end of the first step is printed on stderr as
``drake_skin: first step done at unix time T`` (the start-up benchmark).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from drake_skin.controller.autonomy.summary import autonomy_summary, export_environment_model
from drake_skin.jit import compile_seconds
from drake_skin.run.builder import build_diagram
from drake_skin.run.recording import collect_time_series, plot_time_series, write_time_series
from drake_skin.scenario import Scenario
from drake_skin.signals import PORT_ROBOT_STATE, ROBOT_JOINTS


def _progress(stream, t: float, duration: float, wall: float) -> None:
    rtf = t / wall if wall > 0 else float("nan")
    width = 30
    done = int(width * min(t / duration, 1.0)) if duration > 0 else width
    stream.write(f"\r[{'#' * done}{'.' * (width - done)}] t = {t:6.2f} / {duration:.2f} s"
                 f"  real-time factor {rtf:5.2f}")
    stream.flush()


def run_scenario(scenario: Scenario, out_dir: str | Path | None = None, *,
                 meshcat=None, realtime_rate: float | None = None,
                 progress: bool = False, outputs: bool = True,
                 skin_log: str | Path | None = None, record_can: str | Path | None = None,
                 mode_buttons: bool = False, mode_commands=None) -> dict:
    """Simulate ``scenario``; return the summary (and write the outputs when ``out_dir``).

    With ``out_dir`` and ``outputs`` (default) it writes ``summary.json``, the time
    series (``timeseries.csv`` / ``.npz``), PNG plots, the environment model
    (``environment.ply``, when one was built) and, when ``meshcat`` is given, a
    self-contained ``meshcat.html`` recording.  ``skin_log`` replays a recorded
    CAN log instead of the simulated skin; ``record_can`` records the frames.
    """
    start, compiled_before = time.perf_counter(), compile_seconds()
    out = Path(out_dir) if out_dir is not None else None
    write_outputs = out is not None and outputs
    if record_can is not None:
        Path(record_can).parent.mkdir(parents=True, exist_ok=True)
    built = build_diagram(scenario, meshcat=meshcat, time_series=write_outputs,
                          skin_log=skin_log, record_can=record_can,
                          mode_buttons=mode_buttons, mode_commands=mode_commands)
    simulator = Simulator(built.diagram)
    ApplySimulatorConfig(scenario.simulator_config, simulator)
    if realtime_rate is not None:
        simulator.set_target_realtime_rate(realtime_rate)
    context = simulator.get_mutable_context()
    built.diagram.SetRandomContext(context, _generator(scenario.random_seed))
    if meshcat is not None and write_outputs:
        from drake_skin.visualization.meshcat_server import start_recording

        start_recording(meshcat)  # before Initialize: records the t = 0 frame
    simulator.Initialize()
    duration = float(scenario.duration)
    try:
        # The warm-up, the first two steps: they compile what a fresh kernel cache
        # lacks (the skin's first frames reach the controller in the second).
        dt = scenario.plant_config.time_step
        simulator.AdvanceTo(min(dt, duration))
        if os.environ.get("DRAKE_SKIN_FIRST_STEP_STAMP"):
            print(f"drake_skin: first step done at unix time {time.time():.6f}",
                  file=sys.stderr, flush=True)
        t = t0 = min(2 * dt, duration)
        simulator.AdvanceTo(t0)
        simulator.ResetStatistics()  # a target real-time rate counts from here
        wall0, compiled0 = time.perf_counter(), compile_seconds()
        startup = wall0 - start

        def elapsed() -> float:  # the wall time since, without compiling
            return time.perf_counter() - wall0 - (compile_seconds() - compiled0)

        step = max(duration / 100.0, 0.05)
        while t < duration - 1e-12:
            t = min(t + step, duration)
            simulator.AdvanceTo(t)
            if progress:
                _progress(sys.stderr, t, duration, elapsed())
    finally:
        built.shutdown()
    wall = elapsed()
    if progress:
        sys.stderr.write("\n")
    if duration > t0:
        real_time_factor = (duration - t0) / wall if wall > 0 else math.inf
    else:
        real_time_factor = math.nan  # the warm-up was the whole run: nothing timed
    state = built.diagram.GetOutputPort(PORT_ROBOT_STATE).Eval(context)
    nq = len(ROBOT_JOINTS)
    summary = {
        "scenario": scenario.name,
        "description": scenario.description,
        "sim_duration_s": duration,
        # The run after the warm-up, without compiling (the module docstring).
        "wall_time_s": wall,
        "real_time_factor": real_time_factor,
        "startup_s": startup,
        "compile_time_s": compile_seconds() - compiled_before,
        "random_seed": scenario.random_seed,
        "final_configuration": dict(zip(ROBOT_JOINTS, map(float, state[:nq]), strict=True)),
        "final_velocities": dict(zip(ROBOT_JOINTS, map(float, state[nq:]), strict=True)),
    }
    if skin_log is not None:
        summary["replayed_log"] = str(skin_log)
    # Outcome metrics of the monitors (drake_skin.run.monitors): peak pressure and
    # contact force per segment, limit violations, fault and saturation counters.
    summary["metrics"] = built.collect_metrics(context)
    # The mode manager's event log (symbols, mode changes, phases) and the autonomy's.
    summary["mode_events"] = built.mode_events(context)
    summary.update(autonomy_summary(built.diagram, context))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        files = []
        if write_outputs:
            series = collect_time_series(built.time_series, context)
            files += write_time_series(series, out)
            files += plot_time_series(series, out, layout=built.layout)
            ply = export_environment_model(built.diagram, context, out / "environment.ply")
            if ply is not None:
                files.append(Path(ply))
            if meshcat is not None:
                from drake_skin.visualization.meshcat_server import record_html

                files.append(record_html(meshcat, out / "meshcat.html"))
        if record_can is not None:
            files.append(Path(record_can))
        summary["files"] = [str(Path(f)) for f in files]
        text = json.dumps(_jsonable(summary), indent=2, allow_nan=False)  # strict JSON
        (out / "summary.json").write_text(text + "\n")
    return summary


def _generator(seed: int):
    from pydrake.common import RandomGenerator

    return RandomGenerator(int(seed))


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value
