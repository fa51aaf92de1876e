"""Modes, alphabet, autonomy, hand-over, environment model: cost per 1 kHz control tick.

The systems after the segment mapper that are not on the reactive force path
(:class:`ModeManager`, :class:`AutonomousMotion`, :class:`HandoverBehaviour`
when the scenario enables it, :class:`EnvironmentModelSystem`), wired as in
``builder.add_autonomy``, fed by a source of :class:`SkinContacts` with all 45
segments active (a fresh read-only value every tick, like the mapper's) and a
constant measured state, stepped by a Simulator one 1 ms tick at a time after
0.3 s (past the alphabet's hold-back: every press is motion input), the
outputs the pipeline reads evaluated each tick.  The cost of the same diagram
without the measured systems (the sources alone, their outputs evaluated) is
subtracted.  Times are the process's CPU time (the median of 31 samples of 100
ticks): the benchmark machine is shared, and wall time there is too noisy for
differences of a few microseconds.

``*/after_long_run`` repeats the measurement with the logs full (an event log
with ``max_events`` entries, an environment model with 500 vertices): a tick
must not cost more the longer a run has gone on.
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from benchmarks.bench_reactive import _touch_everything
from benchmarks.runner import Row
from drake_skin.controller.autonomy.environment_model import (
    EnvironmentModelSystem,
    WorldContact,
)
from drake_skin.controller.autonomy.handover import HandoverBehaviour
from drake_skin.controller.autonomy.system import AutonomousMotion
from drake_skin.controller.modes import ModeEvent, ModeManager
from drake_skin.controller.stage import StageSystem
from drake_skin.run.builder import make_controller_plant
from drake_skin.scenario import load_layout, load_scenario
from drake_skin.signals import (
    NUM_ROBOT_DOFS,
    PORT_AUTONOMY_VELOCITY,
    PORT_BEHAVIOUR_COMMAND,
    PORT_HANDOVER_VELOCITY,
    PORT_MODES_MOTION,
    PORT_MODES_PHASE,
    PORT_MOTION_CONTACTS,
    PORT_RECORDED_CONTACTS,
    PORT_ROBOT_STATE,
    PORT_SKIN_CONTACTS,
    PORT_SKIN_MODES,
    SkinContacts,
)
from drake_skin.station.build import initial_robot_positions

GOAL_US = 15.0  # all of them together, 45 pressed
TICKS = 100  # per sample
SAMPLES = 31


class _AllActive(LeafSystem):
    """SkinContacts with every segment active at its patch centre, a new value every tick."""

    def __init__(self, layout, period: float = 1e-3):
        super().__init__()
        n = layout.num_segments
        contacts, _ = _touch_everything(layout)
        self._contacts = contacts
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._tick)
        self._counter = self.DeclareDiscreteState(1)
        self.contacts_output = self.DeclareAbstractOutputPort(
            "skin.contacts", lambda: AbstractValue.Make(SkinContacts.zeros(n)), self._calc,
            prerequisites_of_calc={self.discrete_state_ticket(self._counter)})

    def _tick(self, context, state):
        state.get_mutable_discrete_state(self._counter)[0] += 1.0

    def _calc(self, context, output):
        new = self._contacts.copy()  # the mapper hands out a new read-only value per tick
        new.stamp[:] = context.get_time()
        for array in new.__dict__.values():
            array.setflags(write=False)
        output.set_value(new)


def _diagram(scenario, *, systems: bool = True, records: tuple = ()):
    """The measured systems (or, ``systems=False``, only the sources) in one diagram."""
    layout = load_layout(scenario)
    builder = DiagramBuilder()
    source = builder.AddSystem(_AllActive(layout, scenario.controller.period))
    q0 = initial_robot_positions(scenario)
    state = builder.AddSystem(ConstantVectorSource(np.concatenate([q0,
                                                                   np.zeros(NUM_ROBOT_DOFS)])))
    found = {}
    if not systems:  # what the measured systems read: the sources' outputs
        builder.ExportOutput(source.contacts_output, "skin.contacts")
        builder.ExportOutput(state.get_output_port(), "robot.state_measured")
    else:
        config = scenario.autonomy
        contacts = source.contacts_output
        x = state.get_output_port()
        modes = found["modes"] = builder.AddSystem(StageSystem(ModeManager(layout,
                                                                           scenario.modes)))
        builder.Connect(contacts, modes.GetInputPort(PORT_SKIN_CONTACTS))
        auto = found["autonomy"] = builder.AddSystem(StageSystem(AutonomousMotion(
            make_controller_plant(scenario), layout, config,
            pulse_max=scenario.modes.alphabet.pulse[1])))
        for port in (PORT_MODES_MOTION, PORT_MODES_PHASE, PORT_SKIN_MODES):
            builder.Connect(modes.GetOutputPort(port), auto.GetInputPort(port))
        builder.Connect(contacts, auto.GetInputPort(PORT_SKIN_CONTACTS))
        builder.Connect(x, auto.GetInputPort(PORT_ROBOT_STATE))
        if config.handover.enabled:
            handover = found["handover"] = builder.AddSystem(StageSystem(
                HandoverBehaviour(config.handover, layout, period=config.period)))
            builder.Connect(contacts, handover.GetInputPort(PORT_SKIN_CONTACTS))
            builder.Connect(modes.GetOutputPort(PORT_BEHAVIOUR_COMMAND),
                            handover.GetInputPort(PORT_BEHAVIOUR_COMMAND))
            builder.Connect(x, handover.GetInputPort(PORT_ROBOT_STATE))
            builder.ExportOutput(handover.GetOutputPort(PORT_HANDOVER_VELOCITY),
                                 PORT_HANDOVER_VELOCITY)
        environment = found["environment"] = builder.AddSystem(StageSystem(
            EnvironmentModelSystem(config.environment)))
        records_input = environment.GetInputPort(PORT_RECORDED_CONTACTS)
        if records:
            recorded = builder.AddSystem(_Records(records))
            builder.Connect(recorded.get_output_port(), records_input)
        else:
            builder.Connect(auto.GetOutputPort(PORT_RECORDED_CONTACTS), records_input)
        builder.ExportOutput(auto.GetOutputPort(PORT_AUTONOMY_VELOCITY), PORT_AUTONOMY_VELOCITY)
        builder.ExportOutput(modes.GetOutputPort(PORT_MOTION_CONTACTS), PORT_MOTION_CONTACTS)
        builder.ExportOutput(modes.GetOutputPort(PORT_SKIN_MODES), PORT_SKIN_MODES)
    return builder.Build(), found


class _Records(LeafSystem):
    """A fixed tuple of recorded contacts (as if an exploration had made them)."""

    def __init__(self, records: tuple):
        super().__init__()
        self._records = records
        self.DeclareAbstractOutputPort("records", lambda: AbstractValue.Make(()),
                                       lambda context, output: output.set_value(self._records))


def _per_tick_us(diagram, prepare=None) -> float:
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(0.3)  # past the hold-back: every segment is motion input
    if prepare is not None:
        prepare(simulator.get_mutable_context())
    t = simulator.get_context().get_time()
    # Evaluate what the pipeline reads each tick (held-back contacts, modes, velocities).
    ports = [diagram.get_output_port(i) for i in range(diagram.num_output_ports())]
    context = simulator.get_context()
    samples = []
    for _ in range(SAMPLES):
        t0 = time.process_time()  # CPU time: the machine is shared, wall time is noisy
        for _ in range(TICKS):
            t += 1e-3
            simulator.AdvanceTo(t)
            for port in ports:
                port.Eval(context)
        samples.append((time.process_time() - t0) / TICKS)
    return float(np.median(samples) * 1e6)


def _fill_logs(found, n_vertices: int):
    """A ``prepare`` that fills the mode manager's event log to its limit."""

    def prepare(context):
        modes = found["modes"]
        state = modes.state_of(context)["mode_state"]
        limit = modes.stage.config.max_events
        state.events = tuple(ModeEvent(0.0, "symbol", (1,), "filler")
                             for _ in range(limit - 1))
    return prepare


def _grid_records(count: int) -> tuple:
    side = int(np.ceil(np.sqrt(count)))
    out = []
    for k in range(count):
        i, j = divmod(k, side)
        out.append(WorldContact(0.0, 1, (0.8 + 0.01 * i, 0.01 * j, 0.3), (0.0, 0.0, 1.0), 2.0,
                                "explore"))
    return tuple(out)


def _case(name: str, scenario) -> list[Row]:
    base, _ = _diagram(scenario, systems=False)
    base_us = _per_tick_us(base)
    full, found = _diagram(scenario)
    full_us = _per_tick_us(full) - base_us
    rows = [Row(f"modes/{name}_45_pressed", full_us, "us", f"<= {GOAL_US:g} us",
                full_us <= GOAL_US,
                f"{', '.join(found)} per 1 ms tick (minus the sources' {base_us:.0f} us)")]
    records = _grid_records(500)
    long_run, found = _diagram(scenario, records=records)
    long_us = _per_tick_us(long_run, _fill_logs(found, 500)) - base_us
    rows.append(Row(f"modes/{name}_after_long_run", long_us, "us", f"<= {GOAL_US:g} us",
                    long_us <= GOAL_US,
                    f"event log full ({scenario.modes.max_events}), environment model with "
                    f"{len(records)} records"))
    return rows


def bench_default() -> list[Row]:
    return _case("default", load_scenario())


def bench_grasp_handover() -> list[Row]:
    return _case("grasp_handover", load_scenario("grasp_handover"))
