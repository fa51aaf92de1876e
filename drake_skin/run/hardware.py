"""The controller closed through the hardware station, and a real-time run of it.

``build_hardware_diagram(scenario)`` makes the same connections as the simulated
closed loop (:func:`drake_skin.run.builder.connect_closed_loop`) with the
station of :func:`drake_skin.station.hardware.build_hardware_station`, and adds
the outcome monitors of a simulation on the measured data
(:func:`drake_skin.run.monitors.wiring.add_monitors`: the station's
``robot.state_measured``, the controller's ``skin.contacts``,
``skin.diagnostics`` and ``controller.status``; the touch is the mapper's, as
there is no simulated skin) and, when asked, the time series of a simulation
(:func:`drake_skin.run.builder.add_run_time_series`).

``run_hardware(scenario, duration, out_dir=...)`` runs it in real time and
returns the summary of a simulation (:func:`drake_skin.run.simulation.run_scenario`:
timing, final state, ``metrics``, ``mode_events``, the checks' verdicts) with
the station's health (:func:`~drake_skin.station.hardware.hardware_summary`)
under ``hardware``; with ``out_dir`` it writes the files of a simulation
(``scenario.yaml``, then :func:`drake_skin.run.outputs.write_run_outputs`: the
time series, the plots, ``summary.json``, ``report.html``), so that a simulated
and a hardware run of one scenario compare side by side.  ``drake-skin
hardware`` calls it.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_skin.bus.sources import PressedSkin
from drake_skin.jit import compile_seconds
from drake_skin.run.builder import (
    BuiltDiagram,
    add_outcome_systems,
    build_controller,
    connect_closed_loop,
    export_outputs,
    make_controller_plant,
)
from drake_skin.run.outputs import judge, write_run_outputs
from drake_skin.run.recording import collect_time_series
from drake_skin.run.scenario_yaml import write_scenario_yaml
from drake_skin.scenario import Scenario, load_layout
from drake_skin.signals import (
    NUM_ROBOT_DOFS,
    PORT_HARDWARE_ENABLE,
    PORT_HARDWARE_ESTOP,
    PORT_MODES_COMMAND,
    PORT_ROBOT_STATE,
    PORT_SKIN_FRAMES,
)
from drake_skin.skin.layout import SkinLayout
from drake_skin.station.build import initial_robot_positions
from drake_skin.station.hardware import HardwareStation, build_hardware_station, hardware_summary

__all__ = [
    "HEALTH_AT_TOP",
    "HardwareDiagram",
    "build_hardware_diagram",
    "run_hardware",
    "warm_up_hardware_run",
]

log = logging.getLogger(__name__)

#: The keys of the station's health (``summary["hardware"]``) that a hardware run's
#: summary also has at its top level: the interface's verdict and the skin's health,
#: which ``drake-skin hardware`` (its exit code) and ``diagrams/hardware.py`` read.
HEALTH_AT_TOP = ("mode", "reasons", "ticks", "overruns", "skin", "skin_bus")


@dataclass
class HardwareDiagram(BuiltDiagram):
    """The controller connected to the hardware station, and handles to both.

    A :class:`~drake_skin.run.builder.BuiltDiagram` (``monitors``,
    ``time_series``, ``collect_metrics``, ``mode_events``) whose ``station`` is
    the hardware station and whose ``plant`` is the controller's model of the
    robot (the monitors' joint limits and kinematics).
    """

    station: HardwareStation

    def summary(self, root_context) -> dict:
        """The station's health: :func:`~drake_skin.station.hardware.hardware_summary`."""
        return hardware_summary(self.station, root_context)

    def shutdown(self) -> None:
        """Shuts the station down (drives disabled, buses closed); idempotent."""
        self.station.shutdown()
        super().shutdown()

    def __enter__(self) -> HardwareDiagram:
        return self

    def __exit__(self, *exc) -> None:
        self.shutdown()


def _held_state(scenario: Scenario) -> Diagram:
    """A stand-in station: ``robot.state_measured`` held at the scenario's initial q."""
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource(np.concatenate([
        initial_robot_positions(scenario), np.zeros(NUM_ROBOT_DOFS)])))
    builder.ExportOutput(source.get_output_port(0), PORT_ROBOT_STATE)
    diagram = builder.Build()
    diagram.set_name("held_state")
    return diagram


def warm_up_hardware_run(scenario: Scenario, *, layout: SkinLayout | None = None,
                         plant: MultibodyPlant | None = None, monitors: bool = True,
                         time_series: bool = False, duration: float = 0.6) -> float:
    """Runs a throw-away copy of a hardware run's controller, monitors and (with
    ``time_series``) time series for ``duration`` s of simulated time, on a skin
    with every segment pressed (:class:`~drake_skin.bus.sources.PressedSkin`, with
    faults) and the initial state held; returns the wall time it took.

    Their compiled kernels are compiled on the first call (then cached on disk,
    :mod:`drake_skin.jit`), for the argument types they get in the run (the
    mapper's contacts feed the monitors): on a machine that has not run them yet
    that takes seconds, which the real-time loop must not spend in its first
    ticks (the watchdogs would trip).  As
    :func:`drake_skin.run.builder.warm_up_controller`, with the monitors and the
    time series; :func:`build_hardware_diagram` calls it before it opens the buses.
    """
    layout = layout if layout is not None else load_layout(scenario)
    plant = plant if plant is not None else make_controller_plant(scenario)
    t0 = time.perf_counter()
    builder = DiagramBuilder()
    controller = builder.AddNamedSystem("controller", build_controller(
        scenario, layout=layout, plant=plant))
    skin = builder.AddNamedSystem("pressed_skin", PressedSkin(
        layout, scenario.mapper.period, faults=True))
    station = builder.AddNamedSystem("station", _held_state(scenario))
    builder.Connect(skin.frames_output, controller.GetInputPort(PORT_SKIN_FRAMES))
    builder.Connect(station.GetOutputPort(PORT_ROBOT_STATE),
                    controller.GetInputPort(PORT_ROBOT_STATE))
    _, logs = add_outcome_systems(builder, station=station, controller=controller, plant=plant,
                                   layout=layout, scenario=scenario, monitors=monitors,
                                   time_series=time_series, duration=duration)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    quiet = logging.getLogger("drake_skin")  # the skin's faults are on purpose
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    try:
        simulator.Initialize()
        simulator.AdvanceTo(duration)
        if logs is not None:
            collect_time_series(logs, simulator.get_context())
    finally:
        quiet.setLevel(level)
    return time.perf_counter() - t0


def build_hardware_diagram(scenario: Scenario, *, monitors: bool = True,
                           time_series: bool = False, duration: float | None = None,
                           **station_kwargs) -> HardwareDiagram:
    """The controller diagram (``build_controller``) closed through the hardware station.

    The same connections as the simulated closed loop: commands to the station,
    ``skin.frames`` and ``robot.state_measured`` back.  Exported: the controller's
    ``modes.command`` input, the station's ``hardware.enable`` / ``hardware.estop``
    inputs, and every station and controller output (the station's ``skin.frames``
    once).  ``monitors`` (default): the outcome monitors of a simulation on the
    measured data (``HardwareDiagram.collect_metrics``); ``time_series``: the
    time series of a simulation (:func:`drake_skin.run.builder.add_run_time_series`), sized for
    ``duration`` s (default the scenario's).  The kernels of all of it are
    compiled before the station opens its buses (:func:`warm_up_hardware_run`).
    ``station_kwargs`` go to :func:`~drake_skin.station.hardware.build_hardware_station`.
    """
    layout = load_layout(scenario)
    plant = make_controller_plant(scenario)
    duration = scenario.duration if duration is None else float(duration)
    # Compile the kernels now, before any bus is open, not in the first ticks of the
    # real-time loop (a fresh machine takes seconds).
    log.info("controller warmed up in %.2f s", warm_up_hardware_run(
        scenario, layout=layout, plant=plant, monitors=monitors, time_series=time_series))
    controller_system = build_controller(scenario, layout=layout, plant=plant)
    station = build_hardware_station(scenario, **station_kwargs)
    try:
        builder = DiagramBuilder()
        builder.AddNamedSystem("station", station)
        controller = builder.AddNamedSystem("controller", controller_system)
        connect_closed_loop(builder, station, controller)
        builder.ExportInput(controller.GetInputPort(PORT_MODES_COMMAND), PORT_MODES_COMMAND)
        for port in (PORT_HARDWARE_ENABLE, PORT_HARDWARE_ESTOP):
            builder.ExportInput(station.GetInputPort(port), port)
        export_outputs(builder, station, controller)
        added, logs = add_outcome_systems(
            builder, station=station, controller=controller, plant=plant, layout=layout,
            scenario=scenario, monitors=monitors, time_series=time_series, duration=duration)
        diagram = builder.Build()
        diagram.set_name("drake_skin_hardware")
    except BaseException:
        station.shutdown()
        raise
    return HardwareDiagram(diagram=diagram, station=station, controller=controller,
                           plant=plant, layout=layout, scenario=scenario, monitors=added,
                           time_series=logs)


def run_hardware(scenario: Scenario, duration: float | None = None, *,
                 out_dir: str | Path | None = None, enable: bool = False, step: float = 0.1,
                 on_step: Callable[[float, dict], None] | None = None) -> dict:
    """Runs the controller against the robot for ``duration`` s (default: the scenario's).

    In real time (``hardware.realtime_rate``).  ``enable`` turns on
    ``enable_on_start`` (enable as soon as every watchdog is clear); otherwise the
    robot is only enabled if the scenario says so.  Every ``step`` s of sim time
    ``on_step(t, health)`` is called with the station's health.  Drives are
    disabled and buses closed at the end, also on an exception.

    Returns the summary of a simulated run where it applies: ``scenario``,
    ``description``, ``sim_duration_s``, ``wall_time_s`` (the real-time loop),
    ``real_time_factor``, ``startup_s`` (building, the warm-up, opening the buses,
    initializing), ``compile_time_s``, ``random_seed``, ``final_configuration``
    and ``final_velocities`` (the measured state), ``metrics`` (the monitors on
    the measured data: no ``contact.peak_contact_force``, which only a simulation
    knows), ``mode_events``, the autonomy's events when it runs, the checks'
    verdicts (``checks``, ``checks_failed``); and the station's health
    (:func:`~drake_skin.station.hardware.hardware_summary`) under ``hardware``,
    its keys :data:`HEALTH_AT_TOP` at the top level too.  The clock is the
    controller's: it starts before the robot is enabled (an emulated robot
    starts its scenario at the enable).

    With ``out_dir`` it writes ``scenario.yaml`` (the scenario as run) first, then
    the files of a simulation (:func:`drake_skin.run.outputs.write_run_outputs`:
    ``timeseries.csv`` / ``.npz``, the PNG plots, ``summary.json``,
    ``report.html``; ``environment.ply`` when the autonomy built a model).
    """
    start, compiled_before = time.perf_counter(), compile_seconds()
    duration = scenario.duration if duration is None else float(duration)
    if not duration > 0:
        raise ValueError(f"duration must be > 0, got {duration}")
    scenario = dataclasses.replace(scenario, duration=duration, hardware=dataclasses.replace(
        scenario.hardware, interface=dataclasses.replace(scenario.hardware.interface)))
    if enable:
        scenario.hardware.interface.enable_on_start = True
    out = Path(out_dir) if out_dir is not None else None
    files = []
    if out is not None:
        files.append(write_scenario_yaml(scenario, out / "scenario.yaml"))
    with build_hardware_diagram(scenario, time_series=out is not None,
                                duration=duration) as built:
        simulator = Simulator(built.diagram)
        simulator.set_target_realtime_rate(scenario.hardware.realtime_rate)
        context = simulator.get_mutable_context()
        built.diagram.SetRandomContext(context, RandomGenerator(int(scenario.random_seed)))
        simulator.Initialize()
        wall0 = time.monotonic()
        startup = time.perf_counter() - start
        t = 0.0
        while t < duration - 1e-9:
            t = min(duration, t + step)
            simulator.AdvanceTo(t)
            if on_step is not None:
                on_step(t, built.summary(context))
        wall = time.monotonic() - wall0
        health = built.summary(context)
        final_q, final_v = built.final_state(context)
        summary = {
            "scenario": scenario.name,
            "description": scenario.description,
            "sim_duration_s": duration,
            "wall_time_s": wall,
            "real_time_factor": duration / wall if wall > 0 else math.inf,
            "startup_s": startup,
            "compile_time_s": compile_seconds() - compiled_before,
            "random_seed": scenario.random_seed,
            "final_configuration": final_q,
            "final_velocities": final_v,
            **{key: health[key] for key in HEALTH_AT_TOP},
            "hardware": health,
            **built.outcomes(context),
        }
        series = None
        if out is not None:
            series, written = built.collect_outputs(context, out)
            files += written
        layout = built.layout
    verdicts = judge(scenario, summary)
    if out is not None:
        write_run_outputs(out, scenario, summary, verdicts=verdicts, series=series,
                          layout=layout, files=files)
    return summary
