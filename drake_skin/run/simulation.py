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
the time spent compiling in the whole call.  ``on_progress(t, duration)`` is
called after the warm-up and then about a hundred times in the run (the CLI
draws its progress line with it).  With ``DRAKE_SKIN_FIRST_STEP_STAMP=1`` in
the environment, the end of the first step is printed on stderr as
``drake_skin: first step done at unix time T`` (the start-up benchmark).
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

from drake_skin.jit import compile_seconds
from drake_skin.run.builder import build_diagram
from drake_skin.run.outputs import judge, write_run_outputs
from drake_skin.run.scenario_yaml import write_scenario_yaml
from drake_skin.scenario import Scenario


def run_scenario(scenario: Scenario, out_dir: str | Path | None = None, *,
                 meshcat=None, recording: bool = True, realtime_rate: float | None = None,
                 on_progress: Callable[[float, float], None] | None = None,
                 outputs: bool = True,
                 skin_log: str | Path | None = None, record_can: str | Path | None = None,
                 mode_buttons: bool = False, mode_commands=None) -> dict:
    """Simulate ``scenario``; return the summary (and write the outputs when ``out_dir``).

    With ``out_dir`` it writes ``scenario.yaml`` (the scenario as run, every layer
    applied; first, so a failed run keeps it too) and ``summary.json``; with
    ``outputs`` (default) also the time series (``timeseries.csv`` / ``.npz``),
    PNG plots, the environment model (``environment.ply``, when one was built)
    and, when ``meshcat`` is given and ``recording``, a self-contained
    ``meshcat.html`` recording.  ``skin_log`` replays a recorded CAN log instead
    of the simulated skin; ``record_can`` records the frames.
    ``on_progress(t, duration)`` hears of the simulated time (module docstring).
    The summary holds the verdicts of the scenario's checks (``checks``,
    ``checks_failed``: :func:`drake_skin.run.outputs.judge`); with ``outputs``
    ``report.html`` shows them with the plots and the events.
    """
    start, compiled_before = time.perf_counter(), compile_seconds()
    out = Path(out_dir) if out_dir is not None else None
    write_outputs = out is not None and outputs
    html_recording = meshcat is not None and recording and write_outputs
    files = []
    if out is not None:
        files.append(write_scenario_yaml(scenario, out / "scenario.yaml"))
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
    if html_recording:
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
        if on_progress is not None:
            on_progress(t, duration)
        while t < duration - 1e-12:
            t = min(t + step, duration)
            simulator.AdvanceTo(t)
            if on_progress is not None:
                on_progress(t, duration)
    finally:
        built.shutdown()
    wall = elapsed()
    if duration > t0:
        real_time_factor = (duration - t0) / wall if wall > 0 else math.inf
    else:
        real_time_factor = math.nan  # the warm-up was the whole run: nothing timed
    final_q, final_v = built.final_state(context)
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
        "final_configuration": final_q,
        "final_velocities": final_v,
    }
    if skin_log is not None:
        summary["replayed_log"] = str(skin_log)
    # Outcome metrics of the monitors (drake_skin.run.monitors): peak pressure and
    # contact force per segment, limit violations, fault and saturation counters; the
    # mode manager's event log (symbols, mode changes, phases) and the autonomy's.
    summary.update(built.outcomes(context))
    # The verdicts of the scenario's declared checks (drake_skin.expectations).
    verdicts = judge(scenario, summary)
    if out is not None:
        series = None
        if write_outputs:
            series, written = built.collect_outputs(context, out)
            files += written
            if html_recording:
                from drake_skin.visualization.meshcat_server import record_html

                files.append(record_html(meshcat, out / "meshcat.html"))
        if record_can is not None:
            files.append(Path(record_can))
        write_run_outputs(out, scenario, summary, verdicts=verdicts, series=series,
                          layout=built.layout, files=files, report=write_outputs)
    return summary


def _generator(seed: int):
    from pydrake.common import RandomGenerator

    return RandomGenerator(int(seed))
