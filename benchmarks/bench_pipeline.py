"""The whole pipeline: control tick, closed-loop cost against the plant, latency, memory.

1. ``tick``: one tick of the whole controller diagram (frames → mapper → modes →
   aggregator → Jᵀ → controller) with all 45 segments pressed, each sending a
   frame every tick (worst case), stepped by a Simulator.  Goal ≤ 200 µs median
   as the stage diagram (the default), ≤ 100 µs in the fused form.
   ``tick_moving``: the same with every reading moving and the arm's joints all
   moving at the velocity limit.
2. ``closed_loop``: wall time of the Push scenario (the full diagram) against
   the plant alone (same model, same hand and contacts, the robot held by
   constant set-points, no skin, no controller) in the same run.  Goal: ratio ≤ 2.0.
3. ``latency``: simulated time from the first frame that reports a contact to the
   first non-zero command, for a segment in an immediate mode (Obstacle) and in
   Push (which holds a new press back for the alphabet's pulse length by design).
   Goal (immediate): ≤ one control period plus one frame interval.
4. ``memory``: peak RSS of a 60 s simulated run and its growth from 10 s to 60 s.
"""

from __future__ import annotations

import resource
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from benchmarks.runner import Row
from drake_skin.bus.sources import PressedSkin
from drake_skin.run.builder import build_controller, build_diagram, controller_on_pressed_skin
from drake_skin.scenario import load_layout, load_scenario
from drake_skin.signals import ARM_SLICE, NUM_ROBOT_DOFS, PORT_ROBOT_STATE, PORT_SKIN_FRAMES
from drake_skin.skin.frames import FrameList
from drake_skin.station.build import add_robot_and_scene, initial_robot_positions

TICK_GOAL_US = 200.0
#: [us] the same tick with the stage table run by one LeafSystem (FusedStages)
FUSED_GOAL_US = 100.0
#: the closed loop's wall time over the plant's alone
RATIO_GOAL = 2.0


#: the readings of the moving tick: 16 positions on every patch, cycled
MOVING_READINGS = tuple((0.3 + 0.02 * k, 0.6 - 0.015 * k) for k in range(16))


class _MovingState(LeafSystem):
    """The measured state with every arm joint swinging at the velocity limit.

    q_i(t) = q0_i + A sin(w t + phi_i) with A w = 1 rad/s (``arm_v_max``), so q
    changes every tick as fast as the controller lets the arm move, smoothly
    (a real robot's state cannot jump), and no two ticks repeat.
    """

    def __init__(self, q0, *, speed: float = 1.0, amplitude: float = 0.05):
        super().__init__()
        self._q0 = np.asarray(q0, float)
        self._w = speed / amplitude
        self._amplitude = amplitude
        self._phase = np.linspace(0.0, np.pi, ARM_SLICE.stop - ARM_SLICE.start)
        self.DeclareVectorOutputPort("x", 26, self._calc, prerequisites_of_calc={
            self.time_ticket()})

    def state_at(self, t: float) -> np.ndarray:
        x = np.concatenate([self._q0, np.zeros(13)])
        angle = self._w * t + self._phase
        x[ARM_SLICE] += self._amplitude * np.sin(angle)
        x[13 + ARM_SLICE.start:13 + ARM_SLICE.stop] = self._amplitude * self._w * np.cos(angle)
        return x

    def _calc(self, context, output):
        output.SetFromVector(self.state_at(context.get_time()))


def _tick_diagram(scenario, *, moving: bool = False):
    """The controller on a PressedSkin (every segment pressed, one frame each per
    tick); ``moving``: the readings and the arm move every tick."""
    layout = load_layout(scenario)
    if not moving:
        return controller_on_pressed_skin(scenario, layout=layout)
    return controller_on_pressed_skin(
        scenario, layout=layout, skin=PressedSkin(layout, readings=MOVING_READINGS),
        state=_MovingState(initial_robot_positions(scenario)))


def bench_tick_moving() -> list[Row]:
    """The tick with nothing repeating: every reading moves every tick and every arm
    joint moves at the velocity limit (``bench_tick`` holds q and the readings still)."""
    controller_us = _fixed_tick_us(load_scenario(), moving=True)
    return [_tick_row("tick_45_pressed_moving", controller_us,
                      "readings move, arm at 1 rad/s on every joint (controller alone, "
                      "inputs fixed before each tick)")]


def _timed(fn, spent: list[float]):
    """``fn`` that adds the wall time of each call to ``spent[0]``."""
    def call(*args):
        t0 = time.perf_counter()
        try:
            return fn(*args)
        finally:
            spent[0] += time.perf_counter() - t0
    return call


def _tick_us(diagram, source) -> tuple[float, float]:
    """Median controller cost per tick and the source's own encoding cost [us].

    The source's ``_poll`` is timed inside the very ticks it serves and taken off
    each sample (a separate measurement of it would carry other noise).
    """
    polled = [0.0]
    source._poll = _timed(source._poll, polled)
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(0.3)  # past the hold-back: every segment is motion input
    samples, sources = [], []
    k = round(simulator.get_context().get_time() / 1e-3) - 1  # the tick now due is next
    for _ in range(9):
        polled[0] = 0.0
        t0 = time.perf_counter()
        for _ in range(200):  # each AdvanceTo ends half-way between ticks: one tick each
            k += 1
            simulator.AdvanceTo((k + 0.5) * 1e-3)
        samples.append((time.perf_counter() - t0 - polled[0]) / 200)
        sources.append(polled[0] / 200)
    del source._poll
    return float(np.median(samples) * 1e6), float(np.median(sources) * 1e6)


def _fixed_tick_us(scenario, *, moving: bool = False) -> float:
    """Median cost of one tick of the controller diagram by itself [us].

    A Simulator of ``build_controller(scenario)`` alone; before each tick its
    ``skin.frames`` input is fixed to the next batch (every segment pressed,
    counters counting) and, ``moving``, its measured state to the next sample
    of :class:`_MovingState`; only ``AdvanceTo`` over the tick is timed.  So
    nothing but the controller is measured (no source system's event, state
    copies or output calculation).
    """
    layout = load_layout(scenario)
    controller = build_controller(scenario, layout=layout)
    skin = PressedSkin(layout, readings=MOVING_READINGS if moving else ((0.45, 0.55),))
    motion = _MovingState(initial_robot_positions(scenario))
    simulator = Simulator(controller)
    context = simulator.get_mutable_context()
    frames_port = controller.GetInputPort(PORT_SKIN_FRAMES)
    state_port = controller.GetInputPort(PORT_ROBOT_STATE)
    held = np.concatenate([initial_robot_positions(scenario), np.zeros(13)])
    state_port.FixValue(context, motion.state_at(0.0) if moving else held)
    frames_port.FixValue(context, FrameList())
    simulator.Initialize()
    dt = 1e-3
    k = 0

    def ticks(count: int) -> float:
        # Each AdvanceTo ends half-way between two ticks: exactly tick k runs in it.
        nonlocal k
        total = 0.0
        for _ in range(count):
            frames_port.FixValue(context, skin.frames_at(k, (k - 1) * dt))
            if moving:
                state_port.FixValue(context, motion.state_at(k * dt))
            t0 = time.perf_counter()
            simulator.AdvanceTo((k + 0.5) * dt)
            total += time.perf_counter() - t0
            k += 1
        return total / count

    ticks(300)  # past the hold-back: every segment is motion input
    return float(np.median([ticks(200) for _ in range(9)]) * 1e6)


def _tick_row(case: str, us: float, note: str) -> Row:
    return Row(f"pipeline/{case}", us, "us", f"<= {TICK_GOAL_US:g} us", us <= TICK_GOAL_US,
               note)


def bench_tick() -> list[Row]:
    controller_us = _fixed_tick_us(load_scenario())
    fused_us = _fixed_tick_us(load_scenario(overrides="{controller: {fused: true}}"))
    onset_us = _fixed_tick_us(load_scenario("push_onset"))
    task_us = _fixed_tick_us(load_scenario("carry_and_guide"))
    with_source_us, source_us = _tick_us(*_tick_diagram(load_scenario()))
    return [
        Row("pipeline/tick_45_pressed_fused", fused_us, "us", f"<= {FUSED_GOAL_US:g} us",
            fused_us <= FUSED_GOAL_US,
            "the same tick with the stage table in one LeafSystem (controller.fused: true)"),
        _tick_row("tick_45_pressed", controller_us,
                  "the controller (one LeafSystem per stage) per 1 ms tick: its diagram "
                  "alone, inputs fixed before each tick"),
        _tick_row("tick_45_pressed_onset", onset_us,
                  "the same with push_onset's force laws (Push at once, the onset ramp)"),
        _tick_row("tick_45_pressed_task", task_us,
                  "the same with carry_and_guide's task stage (the gripper's pose held, "
                  "the touch in its null space)"),
        Row("pipeline/tick_share_of_1kHz_core", controller_us / 10.0, "%",
            f"<= {TICK_GOAL_US / 10:g} %", controller_us <= TICK_GOAL_US, "one core, 1 kHz loop"),
        Row("pipeline/tick_45_pressed_with_source", with_source_us, "us", "", None,
            f"the same with a PressedSkin system feeding it (Simulator step minus the "
            f"source's {source_us:.0f} us encoding; its event and output remain)"),
    ]


class _IdlePythonSystem(LeafSystem):
    """A Python system that reads the robot state and counts, once a tick, by the
    events given: what pydrake charges a Python stage before it does any work."""

    def __init__(self, period: float, *, unrestricted: bool, discrete: bool):
        super().__init__()
        self._count = self.DeclareDiscreteState(1)
        self.state_input = self.DeclareVectorInputPort(PORT_ROBOT_STATE, 2 * NUM_ROBOT_DOFS)
        if unrestricted:
            self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._on_unrestricted)
        if discrete:
            self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._on_discrete)

    def _on_unrestricted(self, context, state):
        self.state_input.Eval(context)
        state.get_mutable_discrete_state(self._count).get_mutable_value()[0] += 1.0

    def _on_discrete(self, context, discrete_state):
        self.state_input.Eval(context)
        discrete_state.get_mutable_value(self._count)[0] += 1.0


#: The Push loop's Python systems with a per-tick event, by kind (unrestricted,
#: discrete): the mapper, modes, autonomy, environment model and simulated skin
#: (unrestricted); the aggregator, P-controller, gripper behaviour and the
#: monitors' sampler (discrete).
_LOOP_PYTHON_EVENTS = ((True, False),) * 5 + ((False, True),) * 4


def _plant_alone(scenario, *, idle_python: bool = False):
    """The plant alone; ``idle_python``: with an idle stand-in for each of the
    loop's Python systems (``_LOOP_PYTHON_EVENTS``) reading the robot state."""
    builder = DiagramBuilder()
    plant, _, robot = add_robot_and_scene(builder, scenario)
    if idle_python:
        for unrestricted, discrete in _LOOP_PYTHON_EVENTS:
            idle = builder.AddSystem(_IdlePythonSystem(
                scenario.controller.period, unrestricted=unrestricted, discrete=discrete))
            builder.Connect(plant.get_state_output_port(robot), idle.state_input)
    q0 = initial_robot_positions(scenario)
    from drake_skin.station.build import ActuatorCommandMux

    actuated = [plant.get_joint(plant.get_joint_actuator(a).joint().index()).name()
                for a in plant.GetJointActuatorIndices(robot)]
    mux = builder.AddSystem(ActuatorCommandMux(actuated))
    for port, value in ((mux.base_input, np.concatenate([q0[:3], np.zeros(3)])),
                        (mux.arm_input, np.concatenate([q0[ARM_SLICE], np.zeros(8)])),
                        (mux.gripper_input, [scenario.robot.gripper_opening])):
        src = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(src.get_output_port(), port)
    builder.Connect(mux.output, plant.get_desired_state_input_port(robot))
    if scenario.hand.enabled:
        from pydrake.systems.primitives import TrajectorySource

        from drake_skin.station.sim_hand import compile_hand_script, make_spot_resolver

        trajectory = compile_hand_script(scenario.hand,
                                         make_spot_resolver(plant, load_layout(scenario), robot))
        script = builder.AddSystem(TrajectorySource(trajectory, output_derivative_order=1))
        builder.Connect(script.get_output_port(),
                        plant.get_desired_state_input_port(plant.GetModelInstanceByName("hand")))
    return builder.Build()


def _wall(diagram, duration: float) -> float:
    simulator = Simulator(diagram)
    simulator.Initialize()
    t0 = time.perf_counter()
    simulator.AdvanceTo(duration)
    return time.perf_counter() - t0


def _station_alone(scenario):
    """The simulated station (plant, simulated skin, base driver, hand) with the
    robot held by constant commands: the plant alone plus what simulates the robot."""
    from drake_skin.station.build import build_station, hold_robot

    builder = DiagramBuilder()
    hold_robot(builder, builder.AddSystem(build_station(scenario)), scenario)
    return builder.Build()


def bench_closed_loop(rounds: int = 5) -> list[Row]:
    """Each round runs the plant alone, the plant with idle Python stand-ins for
    the loop's Python systems, the station, the loop without monitors and the
    whole diagram back to back; the rows are medians over the rounds (of the
    per-round ratio, so that a machine that slows down between rounds does not
    count as a cost)."""
    scenario = load_scenario("push")
    duration = min(scenario.duration, 3.0)
    builds = {"plant": lambda: _plant_alone(scenario),
              "idle": lambda: _plant_alone(scenario, idle_python=True),
              "station": lambda: _station_alone(scenario),
              "bare": lambda: build_diagram(scenario, monitors=False).diagram,
              "full": lambda: build_diagram(scenario).diagram}
    walls = {name: [] for name in builds}
    # Load every compiled kernel first (numba loads a cached kernel on its first
    # call, ~0.3 s for the skin's), so that no round pays for it.
    _wall(builds["full"](), 0.05)
    for _ in range(rounds):
        for name, build in builds.items():
            walls[name].append(_wall(build(), duration))
    w = {name: np.array(v) for name, v in walls.items()}
    ratio = float(np.median(w["full"] / w["plant"]))
    per_ms = 1e3 / duration  # [s per run] -> [us per ms of simulated time]

    def extra(a: str, b: str) -> float:
        return float(np.median(w[a] - w[b]) * per_ms)

    return [
        Row("closed_loop/push_real_time_factor", float(np.median(duration / w["full"])),
            "x realtime", "", None,
            f"{duration:g} s of the push scenario, whole diagram, median of {rounds} rounds"),
        Row("closed_loop/plant_alone_real_time_factor", float(np.median(duration / w["plant"])),
            "x realtime", "", None,
            "same model, hand and contacts, robot held, no skin/controller"),
        Row("closed_loop/ratio_to_plant", ratio, "x", f"<= {RATIO_GOAL:g}", ratio <= RATIO_GOAL,
            "wall time of the whole diagram / the plant alone (median of the rounds' ratios)"),
        Row("closed_loop/plant_us_per_ms", float(np.median(w["plant"]) * per_ms), "us", "", None,
            "the plant alone per 1 ms of simulated time"),
        Row("closed_loop/idle_python_ratio", float(np.median(w["idle"] / w["plant"])), "x", "",
            None, f"the plant with {len(_LOOP_PYTHON_EVENTS)} Python systems that only read "
            "the state, by the loop's events a tick: pydrake's cost before any work"),
        Row("closed_loop/station_extra_us_per_ms", extra("station", "plant"), "us", "", None,
            "+ simulated skin and base driver (robot held, no controller)"),
        Row("closed_loop/controller_extra_us_per_ms", extra("bare", "station"), "us", "", None,
            "+ the controller closing the loop (no monitors)"),
        Row("closed_loop/monitors_extra_us_per_ms", extra("full", "bare"), "us", "", None,
            "+ the outcome monitors (the whole diagram)"),
    ]


def _latency(overrides: str, name: str = "push") -> float:
    """Sim time from the mapper's first reported contact to the first arm command."""
    scenario = load_scenario(name, overrides=overrides)
    built = build_diagram(scenario)
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    d = built.diagram
    first_contact = None
    t, dt = 0.0, scenario.controller.period
    while t < 2.0:
        t += dt
        simulator.AdvanceTo(t)
        if first_contact is None and d.GetOutputPort("skin.contacts").Eval(context).active.any():
            first_contact = t
        if first_contact is not None:
            v = d.GetOutputPort("arm.desired_state").Eval(context)[8:]
            if np.any(np.abs(v) > 0):
                return t - first_contact
    return float("nan")


def bench_latency() -> list[Row]:
    scenario = load_scenario("push")
    frame = scenario.sim_skin.min_interval
    goal = scenario.controller.period + frame
    # Push made an immediate mode: the pipeline's own latency, without the hold-back.
    immediate = _latency("{modes: {immediate_modes: [PUSH]}}")
    push = _latency("{}")
    onset = _latency("{}", "push_onset")
    return [
        Row("latency/touch_to_command_immediate", immediate * 1e3, "ms",
            f"<= {goal * 1e3:g} ms", bool(immediate <= goal + 1e-9),
            "mapper reports contact -> first non-zero arm velocity command (no hold-back)"),
        Row("latency/touch_to_command_push", push * 1e3, "ms", "", None,
            "Push holds a new press back for the alphabet's pulse (250 ms) by design"),
        Row("latency/touch_to_command_push_onset", onset * 1e3, "ms",
            f"<= {goal * 1e3:g} ms", bool(onset <= goal + 1e-9),
            "push_onset: Push at once, its force growing from 0 over the onset"),
    ]


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def bench_memory() -> list[Row]:
    scenario = load_scenario("push", overrides="{duration: 60.0}")
    built = build_diagram(scenario)
    simulator = Simulator(built.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(10.0)
    rss10 = _rss_mb()
    simulator.AdvanceTo(60.0)
    rss60 = _rss_mb()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    growth = (rss60 - rss10) / rss10 * 100.0
    return [
        Row("memory/peak_rss_60s_run", peak, "MB", "", None, "whole process (benchmarks too)"),
        Row("memory/rss_growth_10s_to_60s", growth, "%", "<= 3 %", growth <= 3.0,
            f"RSS {rss10:.0f} MB after 10 s, {rss60:.0f} MB after 60 s of simulated time"),
    ]
