"""The whole diagram: station + controller (+ sim hand, obstacles, visualization).

``build_controller(scenario)`` builds the controller from its stage table
(:func:`drake_skin.controller.pipeline.controller_table`: one LeafSystem per
stage); ``build_diagram(scenario)`` connects it to the simulated station and
returns a :class:`BuiltDiagram` with handles to the parts; the hardware
station is connected the same way by
:func:`drake_skin.run.hardware.build_hardware_diagram` (both through
:func:`connect_closed_loop`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, Diagram, DiagramBuilder

from drake_skin.bus.sources import FrameRecorder, LogFrameSource, PressedSkin
from drake_skin.controller.autonomy.summary import autonomy_summary, export_environment_model
from drake_skin.controller.fused import FusedStages
from drake_skin.controller.pipeline import controller_table
from drake_skin.controller.stage import build_stage_diagram
from drake_skin.model import robot_model
from drake_skin.resources import built_from_files
from drake_skin.run.monitors.wiring import add_monitors
from drake_skin.run.recording import TimeSeriesLogs, add_time_series, collect_time_series
from drake_skin.scenario import Scenario, load_layout, resolve_model_path
from drake_skin.signals import (
    PORT_ARM_DESIRED_STATE,
    PORT_BASE_TWIST,
    PORT_GRIPPER_COMMAND,
    PORT_JOINT_TORQUES,
    PORT_LINK_WRENCHES,
    PORT_MODES_COMMAND,
    PORT_MODES_EVENTS,
    PORT_MOTION_CONTACTS,
    PORT_ROBOT_STATE,
    PORT_SKIN_CONTACTS,
    PORT_SKIN_FRAMES,
    PORT_SKIN_MODES,
    ROBOT_JOINTS,
)
from drake_skin.skin.layout import SkinLayout
from drake_skin.station.build import build_station, station_plant


def export_outputs(builder: DiagramBuilder, *systems) -> None:
    """Exports every output port of ``systems`` under its own name, in order; a name
    already exported (the controller's copy of the station's ``skin.frames``) is skipped."""
    names = set()
    for system in systems:
        for i in range(system.num_output_ports()):
            port = system.get_output_port(i)
            if port.get_name() not in names:
                names.add(port.get_name())
                builder.ExportOutput(port, port.get_name())


def connect_closed_loop(builder: DiagramBuilder, station, controller, *, frames=None) -> None:
    """Commands from the controller to the station; measured state and skin frames back.

    ``frames``: the output port that feeds the controller's ``skin.frames``
    (default: the station's, i.e. the simulated skin or the live skin bus).
    The same wiring for the simulated and the hardware station.
    """
    for port in (PORT_ARM_DESIRED_STATE, PORT_BASE_TWIST, PORT_GRIPPER_COMMAND):
        builder.Connect(controller.GetOutputPort(port), station.GetInputPort(port))
    builder.Connect(station.GetOutputPort(PORT_ROBOT_STATE),
                    controller.GetInputPort(PORT_ROBOT_STATE))
    builder.Connect(frames if frames is not None else station.GetOutputPort(PORT_SKIN_FRAMES),
                    controller.GetInputPort(PORT_SKIN_FRAMES))


def make_controller_plant(scenario: Scenario) -> MultibodyPlant:
    """The controller's own model of the robot (kinematics, limits): robot only.

    Never part of a diagram (its users make their own contexts), so one plant
    serves every controller built from the same, unchanged robot file."""
    model_file = resolve_model_path(scenario.robot.model)
    time_step = scenario.plant_config.time_step

    def build() -> MultibodyPlant:
        plant = MultibodyPlant(time_step=time_step)
        robot_model.add_robot(plant, model_file=model_file)
        plant.Finalize()
        return plant

    return built_from_files(build, (model_file,), key=time_step)


def build_controller(scenario: Scenario, *, layout: SkinLayout | None = None,
                     plant: MultibodyPlant | None = None, fused: bool | None = None) -> Diagram:
    """The controller: skin frames and measured state in, robot commands out.

    One LeafSystem per stage, built from
    :func:`~drake_skin.controller.pipeline.controller_table` (see there for
    its stages and ports): inputs ``skin.frames``, ``robot.state_measured``
    and ``modes.command`` (optional: Python API / keyboard commands); outputs
    the three command ports of the station and the stages' outputs
    (contacts, modes, wrenches, torques, status, events, the autonomy's and,
    with ``scenario.self_collision.enabled``, the self-collision ones).
    ``layout`` / ``plant`` default to the scenario's skin layout and
    :func:`make_controller_plant`.  ``fused`` (default
    ``scenario.controller.fused``, false): the same table run by one
    :class:`~drake_skin.controller.fused.FusedStages` system (same ports, same
    numbers), inside the returned Diagram.
    """
    from drake_skin.controller.self_collision.model import make_self_collision_model

    layout = layout if layout is not None else load_layout(scenario)
    plant = plant if plant is not None else make_controller_plant(scenario)
    avoid = scenario.self_collision
    # The self-collision model: the controller's own plant + SceneGraph of the robot,
    # built once and shared by the repulsion and the guard.
    collision_model = (make_self_collision_model(resolve_model_path(scenario.robot.model), avoid)
                       if avoid.enabled and (avoid.repulsion or avoid.guard) else None)
    table = controller_table(scenario, layout, plant, collision_model)
    if not (fused if fused is not None else scenario.controller.fused):
        return build_stage_diagram(table, "controller")
    builder = DiagramBuilder()
    system = builder.AddSystem(FusedStages(table, name="fused_stages"))
    for i in range(system.num_input_ports()):
        builder.ExportInput(system.get_input_port(i), system.get_input_port(i).get_name())
    for i in range(system.num_output_ports()):
        builder.ExportOutput(system.get_output_port(i), system.get_output_port(i).get_name())
    diagram = builder.Build()
    diagram.set_name("controller")
    return diagram


def controller_on_pressed_skin(scenario: Scenario, *, layout: SkinLayout | None = None,
                               skin=None, state=None) -> tuple[Diagram, object]:
    """The controller fed by a synthetic skin and a measured-state source, no robot:
    ``(diagram, skin)``.  ``skin`` default a :class:`~drake_skin.bus.sources.PressedSkin`
    (every segment pressed each tick); ``state`` default the scenario's initial
    state, held (a system whose output port 0 is ``[q; v]``)."""
    import numpy as np
    from pydrake.systems.primitives import ConstantVectorSource

    from drake_skin.station.build import initial_robot_positions

    layout = layout if layout is not None else load_layout(scenario)
    builder = DiagramBuilder()
    controller = builder.AddSystem(build_controller(scenario, layout=layout))
    skin = builder.AddSystem(skin if skin is not None
                             else PressedSkin(layout, scenario.mapper.period))
    builder.Connect(skin.frames_output, controller.GetInputPort(PORT_SKIN_FRAMES))
    if state is None:
        state = ConstantVectorSource(np.concatenate([initial_robot_positions(scenario),
                                                     np.zeros(13)]))
    builder.AddSystem(state)
    builder.Connect(state.get_output_port(0), controller.GetInputPort(PORT_ROBOT_STATE))
    return builder.Build(), skin


def warm_up_controller(scenario: Scenario, *, layout: SkinLayout | None = None,
                       duration: float = 0.6) -> float:
    """Runs a throw-away copy of the controller for ``duration`` s of simulated time
    with every segment pressed; returns the wall time it took.

    The stages' compiled kernels are compiled on their first call (then cached
    on disk, see :mod:`drake_skin.jit`): on a machine that has not run them yet
    that takes seconds, which a real-time loop must not spend in its first
    ticks (the watchdogs would trip).  :func:`drake_skin.run.hardware.build_hardware_diagram`
    calls this before it opens the buses.
    """
    import logging
    import time

    from pydrake.systems.analysis import Simulator

    layout = layout if layout is not None else load_layout(scenario)
    t0 = time.perf_counter()
    diagram, _ = controller_on_pressed_skin(scenario, layout=layout,
                                            skin=PressedSkin(layout, scenario.mapper.period,
                                                             faults=True))
    simulator = Simulator(diagram)
    quiet = logging.getLogger("drake_skin")  # the faults above are on purpose
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    try:
        simulator.Initialize()
        simulator.AdvanceTo(duration)
    finally:
        quiet.setLevel(level)
    return time.perf_counter() - t0


@dataclass
class BuiltDiagram:
    """A built diagram and the handles a user or a test needs."""

    diagram: Diagram
    station: Diagram
    controller: Diagram
    plant: MultibodyPlant
    layout: SkinLayout
    scenario: Scenario
    monitors: dict = field(default_factory=dict)
    # Time-series log sinks (drake_skin.run.recording), when asked for.
    time_series: TimeSeriesLogs | None = None
    # The skin visualizer on Meshcat, when a meshcat was given.
    visualizer: object = None
    # Systems holding files or buses (a CAN log recorder): shut down after the run.
    resources: list = field(default_factory=list)

    def collect_metrics(self, context: Context) -> dict:
        """Outcome metrics gathered by the diagram's monitors (for summary.json)."""
        return {name: monitor.metrics(monitor.GetMyContextFromRoot(context))
                for name, monitor in self.monitors.items()}

    def mode_events(self, context: Context) -> list[dict]:
        """The mode manager's event log (symbols, mode changes, phases) as dicts."""
        from drake_skin.controller.modes import events_to_dicts

        return events_to_dicts(self.controller.GetOutputPort(PORT_MODES_EVENTS).Eval(
            self.controller.GetMyContextFromRoot(context)))

    def final_state(self, context: Context) -> tuple[dict, dict]:
        """The robot's measured q and v at ``context``, by joint name (the summary's
        ``final_configuration`` and ``final_velocities``)."""
        state = self.diagram.GetOutputPort(PORT_ROBOT_STATE).Eval(context)
        nq = len(ROBOT_JOINTS)
        return (dict(zip(ROBOT_JOINTS, map(float, state[:nq]), strict=True)),
                dict(zip(ROBOT_JOINTS, map(float, state[nq:]), strict=True)))

    def outcomes(self, context: Context) -> dict:
        """What a run's summary reports of the run: ``metrics`` (the monitors),
        ``mode_events`` and the autonomy's events and environment model
        (:func:`~drake_skin.controller.autonomy.summary.autonomy_summary`)."""
        outcome = {"metrics": self.collect_metrics(context),
                   "mode_events": self.mode_events(context)}
        outcome.update(autonomy_summary(self.diagram, context))
        return outcome

    def collect_outputs(self, context: Context, out_dir: Path) -> tuple[dict, list[Path]]:
        """The time series (:func:`~drake_skin.run.recording.collect_time_series`;
        the diagram must log them) and the files written into ``out_dir``
        (``environment.ply`` when the autonomy built a model)."""
        series = collect_time_series(self.time_series, context)
        ply = export_environment_model(self.diagram, context, out_dir / "environment.ply")
        return series, [] if ply is None else [Path(ply)]

    def subsystem_context(self, system, root: Context) -> Context:
        return system.GetMyContextFromRoot(root)

    def shutdown(self) -> None:
        """Close what the diagram holds open (log files); idempotent."""
        for resource in self.resources:
            resource.shutdown()


def add_run_time_series(builder: DiagramBuilder, *, station, controller, layout: SkinLayout,
                        scenario: Scenario, duration: float) -> TimeSeriesLogs:
    """The time series of a run (:func:`drake_skin.run.recording.add_time_series`) of
    the ports a simulation logs: the controller's contacts, motion contacts, modes,
    wrenches, torques and commands and the station's ``robot.state_measured``, every
    control tick, sized for ``duration`` s."""
    out = controller.GetOutputPort
    return add_time_series(
        builder, layout=layout, period=scenario.controller.period, duration=duration,
        contacts=out(PORT_SKIN_CONTACTS), motion_contacts=out(PORT_MOTION_CONTACTS),
        modes=out(PORT_SKIN_MODES), link_wrenches=out(PORT_LINK_WRENCHES),
        joint_torques=out(PORT_JOINT_TORQUES),
        robot_state=station.GetOutputPort(PORT_ROBOT_STATE),
        commands=[out(p) for p in (PORT_ARM_DESIRED_STATE, PORT_BASE_TWIST,
                                   PORT_GRIPPER_COMMAND)])


def add_outcome_systems(builder: DiagramBuilder, *, station, controller, plant: MultibodyPlant,
                         layout: SkinLayout, scenario: Scenario, monitors: bool,
                         time_series: bool, duration: float) -> tuple[dict, TimeSeriesLogs | None]:
    """The outcome monitors (:func:`add_monitors`, when ``monitors``) and the time
    series (:func:`add_run_time_series`, when ``time_series``) of a run."""
    added = (add_monitors(builder, station=station, controller=controller, plant=plant,
                          layout=layout, scenario=scenario) if monitors else {})
    logs = (add_run_time_series(builder, station=station, controller=controller, layout=layout,
                                scenario=scenario, duration=duration) if time_series else None)
    return added, logs


def build_diagram(scenario: Scenario, *, meshcat=None, monitors: bool = True,
                  time_series: bool = False, skin_log: str | Path | None = None,
                  record_can: str | Path | None = None, mode_buttons: bool = False,
                  mode_commands=None) -> BuiltDiagram:
    """Station + controller (+ hand and obstacles from the station) as one Diagram.

    - ``monitors`` (default): the outcome monitors of :mod:`drake_skin.run.monitors`
      sample the run; ``BuiltDiagram.collect_metrics`` reads them.
    - ``time_series``: log pressures, modes, wrenches, torques, commands, state
      (:mod:`drake_skin.run.recording`).
    - ``skin_log``: feed the controller a recorded CAN log instead of the
      simulated skin (replay); ``record_can``: record the frames the controller
      gets to a python-can log (``.log``, ``.asc``, ``.blf``).
    - ``meshcat``: draw the robot and the skin; ``mode_buttons`` adds Meshcat
      buttons for the modes.  ``mode_commands``: a system whose output feeds
      ``modes.command`` (e.g. :class:`drake_skin.run.keyboard.KeyboardCommands`);
      otherwise ``modes.command`` is exported for the caller.
    """
    builder = DiagramBuilder()
    layout = load_layout(scenario)
    station = builder.AddNamedSystem("station", build_station(scenario, meshcat=meshcat,
                                                              layout=layout))
    controller = builder.AddNamedSystem("controller", build_controller(scenario, layout=layout))
    resources = []
    # 1. The closed loop: commands to the station, state and skin frames back (the
    #    simulated skin's, or a recorded log's in a replay).
    frames = station.GetOutputPort(PORT_SKIN_FRAMES)
    if skin_log is not None:
        source = builder.AddNamedSystem("skin_log", LogFrameSource(
            skin_log, period=scenario.mapper.period))
        frames = source.frames_output
    connect_closed_loop(builder, station, controller, frames=frames)
    if record_can is not None:
        recorder = builder.AddNamedSystem("can_recorder", FrameRecorder(
            record_can, period=scenario.mapper.period))
        builder.Connect(frames, recorder.frames_input)
        resources.append(recorder)
    # 2. Mode commands: Meshcat buttons, a given source (keyboard), or exported.
    command_input = controller.GetInputPort(PORT_MODES_COMMAND)
    if meshcat is not None and mode_buttons:
        from drake_skin.visualization.mode_controls import add_mode_controls

        add_mode_controls(builder, meshcat, layout, command_input)
    elif mode_commands is not None:
        builder.AddSystem(mode_commands)
        builder.Connect(mode_commands.get_output_port(0), command_input)
    else:
        builder.ExportInput(command_input, PORT_MODES_COMMAND)
    # 3. Exported outputs: the station's (incl. sim.*) and the controller's.
    export_outputs(builder, station, controller)
    # 4. Outcome monitors (summary.json metrics) and time series, every control tick.
    plant = station_plant(station)
    added, logs = add_outcome_systems(builder, station=station, controller=controller,
                                      plant=plant, layout=layout, scenario=scenario,
                                      monitors=monitors, time_series=time_series,
                                      duration=scenario.duration)
    # 5. The skin on Meshcat (the station already draws the robot).
    visualizer = None
    if meshcat is not None:
        from drake_skin.visualization.wiring import add_visualization

        visualizer = add_visualization(builder, station, controller, meshcat, layout, plant)
    diagram = builder.Build()
    diagram.set_name("drake_skin")
    return BuiltDiagram(diagram=diagram, station=station, controller=controller,
                        plant=plant, layout=layout, scenario=scenario, monitors=added,
                        time_series=logs, visualizer=visualizer, resources=resources)
