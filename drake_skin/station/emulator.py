"""The robot emulator: the simulated robot behind CiA 402 drives and a skin bus.

The emulator is the "real robot" for the hardware path when there is no robot.
It runs, normally in its own OS process, the simulated station
(``build_station(scenario)``: the plant, the scripted hand, the simulated skin)
stepped in real time, and puts it on two CAN buses the way the robot's
electronics would::

    ┌─────────────────────────── emulator process ────────────────────────────┐
    │ DriveEmulator: one CiA 402 axis per joint ◄──── drives bus ────► master │
    │   (8 arm joints, left/right wheel, gripper; node ids, units from        │
    │    scenario.hardware.cia402)                                            │
    │      │ target velocities            ▲ actual position / velocity        │
    │      ▼                              │                                   │
    │ sim station: arm.desired_state   robot.state_measured                   │
    │   (q_d integrates the targets)   (wheel angles from the base's motion)  │
    │   base.twist_command (from the wheel speeds), gripper.position_command  │
    │   skin.frames ───────────────────────────── skin bus ────► skin source  │
    └─────────────────────────────────────────────────────────────────────────┘

Each step (``EmulatorConfig.period``, 5 ms by default): the drives' latest
target velocities become the station's commands (the arm's set-point
integrates them, the base twist follows from the wheel speeds through the
differential-drive kinematics of :mod:`drake_skin.station.drivers.cia402`, the
gripper's gap integrates its rate); the plant advances one period; its
measured joints become the axes' actual values; the drives run their state
machines and send their TPDOs; the simulated skin's frames of the step go out
on the skin bus.  The simulated skin's period is set to the step, so it ticks
exactly once per step.

Start: with ``start_on_enable`` (default) the scenario's clock (and so the
hand's script) starts when every drive first reaches OPERATION ENABLED; until
then the plant stands still and the skin sends its idle keep-alives, as a
powered robot whose drives are off.  Then sim time 0 of the emulator is the
moment the robot was enabled, so its recorded trajectory compares directly
with a simulation of the same scenario.

The CAN buses are any python-can buses that cross processes; here the
socketcand hub of :mod:`drake_skin.bus.transport` on loopback (its own process
via ``start_hub_process``, or a thread; ``drake-skin emulate`` starts one
unless ``--hub`` names a running one).

Fault injection (tests, demos), on :class:`RobotEmulator` and through
:class:`EmulatorProcess`: the skin goes silent (:meth:`~RobotEmulator.stop_skin`),
a drive faults (:meth:`~RobotEmulator.inject_fault`), a drive goes silent
(:meth:`~RobotEmulator.mute_drive`: no heartbeat, no feedback), the e-stop
circuit removes drive power (:meth:`~RobotEmulator.estop`).  Bus-off and error
passive are states of the *receiving* CAN controller; python-can's socketcand
client cannot send error frames, so :class:`FaultInjectingHub` (a socketcand
hub) injects them as socketcand ``< error … >`` messages, which python-can's
client delivers as error frames.

Errors: :class:`~drake_skin.errors.BusError` (a bus cannot be opened, the
emulator process does not answer or failed to start, naming the bus or the
failure); ``ValueError`` for bad arguments.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import multiprocessing
import queue
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np

from drake_skin.bus.config import CanBusConfig
from drake_skin.bus.connection import describe, open_bus
from drake_skin.bus.transport import SocketcandHub, supervise_child
from drake_skin.checks import POSITIVE, check_config, checked
from drake_skin.errors import BusError
from drake_skin.signals import (
    ARM_SLICE,
    NUM_ROBOT_DOFS,
    PORT_ARM_DESIRED_STATE,
    PORT_BASE_TWIST,
    PORT_GRIPPER_COMMAND,
    PORT_ROBOT_STATE,
    PORT_SKIN_FRAMES,
    PORT_SKIN_TRUTH,
)
from drake_skin.skin.frames import SkinFrameCodec, Status
from drake_skin.skin.protocol import SkinTransmitter, TransmitConfig
from drake_skin.station.drivers.cia402 import TARGET_VELOCITY, State, platform_twist, wheel_speeds
from drake_skin.station.drivers.cia402_slave import AxisModel, DriveEmulator

log = logging.getLogger(__name__)

__all__ = [
    "CAN_ERR_BUSOFF",
    "CAN_ERR_RESTARTED",
    "EMULATOR_PROCESS_NAME",
    "ESTOP_ERROR_CODE",
    "EmulatorConfig",
    "EmulatorProcess",
    "EmulatorResult",
    "FaultInjectingHub",
    "PlantAxis",
    "RobotEmulator",
    "serve_emulator_process",
    "start_emulator_process",
]

#: SocketCAN error classes (linux/can/error.h) for :meth:`FaultInjectingHub.inject_error_frame`.
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100
#: EMCY code of the emulated e-stop: 0x5400, device hardware / power section.
ESTOP_ERROR_CODE = 0x5400
#: The emulator process's OS-level name (``/proc/PID/comm``, ``ps``; Linux).
EMULATOR_PROCESS_NAME = "drake-skin-emu"
#: Gripper gap range of the model's fingers [m] (each finger travels 0 .. 5 cm).
_GAP_RANGE = (0.0, 0.1)


@dataclass
class EmulatorConfig:
    """How the emulator runs the simulated robot."""

    # Emulator step [s]: the plant advances this much, the drives step once and the
    # simulated skin ticks once (its period is set to this).  A multiple of the plant's
    # time step.
    period: float = checked(POSITIVE, default=0.005)
    # Start the scenario's clock when every drive first reaches operation enabled; until
    # then the plant stands still and the skin sends keep-alives.  False: start at once.
    start_on_enable: bool = True
    # The axes' integrated set-point stays within this of the measured joint [rad]
    # (a drive's position loop saturates instead of winding up).
    tracking_bound: float = checked(POSITIVE, default=0.05)
    # Sim seconds per wall second; None: the scenario's hardware.realtime_rate (1.0, as a
    # real robot).  Below 1 the emulated world runs in slow motion, which is consistent
    # only if the controller's simulator runs at the same rate: for a machine too busy
    # to run both in real time.
    realtime_rate: float | None = checked(POSITIVE, default=None)
    # Record the robot's state every this many seconds of sim time ...
    record_period: float = checked(POSITIVE, default=0.01)
    # ... and keep the last this many seconds of records and step trace.
    record_seconds: float = checked(POSITIVE, default=300.0)
    # When the emulator falls more than this behind real time [s], it stops catching up
    # (the plant then runs slower than real time; reported as lag).
    max_catch_up: float = checked(POSITIVE, default=0.1)
    # Stop after this much wall time [s], whatever happens (bounds a forgotten process).
    max_seconds: float = checked(POSITIVE, default=600.0)

    def check(self, where: str = "EmulatorConfig") -> None:
        """The declared rules (:func:`~drake_skin.checks.check_config`); ConfigError."""
        check_config(self, where=where)


@dataclass
class EmulatorResult:
    """What the emulator recorded (sim time 0 = the start of the scenario).

    Records and trace keep the last ``EmulatorConfig.record_seconds``.
    """

    # Sim times of the samples [s], every record_period.
    time: np.ndarray
    # Robot positions and velocities (signals.ROBOT_JOINTS order), (K, 13) each.
    q: np.ndarray
    v: np.ndarray
    # True normal force on every skin segment [N], (K, segments) (sim.skin_truth).
    skin_force: np.ndarray
    # time.monotonic() of every step, and the largest |target velocity| the master
    # commanded an axis that hears it then [counts/s] (0: every drive commanded to
    # stand still; a muted drive hears no RPDO and is left out).
    trace_wall: np.ndarray
    trace_command: np.ndarray
    # time.monotonic() at which the scenario started (nan: it never did).
    start_wall: float
    # Sim time reached [s], steps run, skin frames sent.
    sim_time: float
    steps: int
    frames_sent: int
    # Largest lag of sim time behind wall time since the start [s].
    max_lag: float
    # Sim seconds per wall second since the start.
    realtime_factor: float
    # Injected faults: (time.monotonic(), description).
    events: list[tuple[float, str]] = field(default_factory=list)


class PlantAxis(AxisModel):
    """An axis whose motion is the plant's: ``step`` keeps only the target velocity.

    The emulator sets ``position`` and ``velocity`` (counts, counts/s) from the plant.
    """

    def step(self, target_velocity: float, dt: float, *, quick_stop: bool = False) -> None:
        self.target_velocity = float(target_velocity)


def _wheel_increments(pose_old: np.ndarray, pose_new: np.ndarray, wheel_radius: float,
                      track_width: float) -> tuple[float, float]:
    """Wheel turns (left, right) [rad] that move the platform from one pose to the next.

    The inverse of the master's odometry step (arc of the mean heading); any lateral
    part of the motion (slip) is not seen by the wheels.
    """
    dx, dy = pose_new[0] - pose_old[0], pose_new[1] - pose_old[1]
    dth = pose_new[2] - pose_old[2]
    mid = pose_old[2] + 0.5 * dth
    ds = dx * math.cos(mid) + dy * math.sin(mid)
    half = 0.5 * track_width
    return (ds - dth * half) / wheel_radius, (ds + dth * half) / wheel_radius


class RobotEmulator:
    """The simulated station on a drives bus and a skin bus (see the module docstring).

    Takes over both buses (``shutdown()`` closes them; idempotent; a context
    manager).  :meth:`step` runs one period; :meth:`run` paces steps in real time.
    """

    def __init__(self, scenario, drive_bus: can.BusABC, skin_bus: can.BusABC,
                 config: EmulatorConfig | None = None, *,
                 clock: Callable[[], float] = time.monotonic):
        self.config = dataclasses.replace(config) if config is not None else EmulatorConfig()
        self.config.check()
        cfg = self.config
        if cfg.realtime_rate is None:
            cfg.realtime_rate = float(scenario.hardware.realtime_rate)
        self._clock = clock
        self._closed = False
        self.skin_bus = skin_bus
        try:
            self._build(scenario, drive_bus)
        except BaseException:
            if hasattr(self, "drives"):
                self.drives.shutdown()  # its notifier thread too
            skin_bus.shutdown()
            drive_bus.shutdown()
            raise

    def _build(self, scenario, drive_bus: can.BusABC) -> None:
        from pydrake.systems.analysis import Simulator

        from drake_skin.scenario import load_layout
        from drake_skin.station.build import build_station, initial_robot_positions

        cfg, clock = self.config, self._clock
        # 1. The simulated station, its skin ticking once per step.
        scenario = dataclasses.replace(scenario, sim_skin=dataclasses.replace(
            scenario.sim_skin, period=cfg.period))
        step_ratio = cfg.period / scenario.plant_config.time_step
        if abs(step_ratio - round(step_ratio)) > 1e-6:
            raise ValueError(f"EmulatorConfig.period {cfg.period} is not a multiple of the "
                             f"plant time step {scenario.plant_config.time_step}")
        self.scenario = scenario
        self.layout = load_layout(scenario)
        self.station = build_station(scenario)
        self.simulator = Simulator(self.station)
        self.context = self.simulator.get_mutable_context()
        self._ports = {name: self.station.GetInputPort(name) for name in
                       (PORT_ARM_DESIRED_STATE, PORT_BASE_TWIST, PORT_GRIPPER_COMMAND)}
        self._state_port = self.station.GetOutputPort(PORT_ROBOT_STATE)
        self._frames_port = self.station.GetOutputPort(PORT_SKIN_FRAMES)
        self._truth_port = self.station.GetOutputPort(PORT_SKIN_TRUTH)
        # 2. The drives (units and node ids as the master's), a plant behind each axis.
        self.drive_config = scenario.hardware.cia402
        dc = self.drive_config
        dc.check(where="hardware.cia402")
        self.node_ids = dc.node_ids()
        self._arm_scale = np.asarray(dc.arm_counts_per_rad, float)
        self._models = {i: PlantAxis() for i in self.node_ids}
        self.drives = DriveEmulator(drive_bus, self.node_ids, period=cfg.period,
                                    models=self._models, clock=clock)
        # 3. Set-points and the plant's state at t = 0.
        q0 = initial_robot_positions(scenario)
        self._q_d = q0[ARM_SLICE].copy()
        self._gap_d = float(scenario.robot.gripper_opening)
        self._q = q0.copy()
        self._wheels = np.zeros(2)  # wheel angles [rad]
        self._pose = q0[:3].copy()
        self._fix_commands(np.zeros(8), (0.0, 0.0))
        self.simulator.Initialize()
        self._sync_axes()
        # Compile the simulated skin's kernels now, not in the real-time loop (a stall
        # there silences the skin for seconds on a fresh machine): a throw-away run
        # of a copy of the station through the scenario's first touch, reading every
        # output the loop reads, as the loop does (the truth's kernel takes the
        # state as a read-only array, compiled apart).
        warm = Simulator(self.station, self.context.Clone())
        for k in range(1, round(min(scenario.duration, 1.0) / cfg.period) + 1):
            warm.AdvanceTo(k * cfg.period)
            for port in (self._state_port, self._frames_port, self._truth_port):
                port.Eval(warm.get_context())
        # 4. Keep-alives before the start, by the skin's own transmit rule.
        self._codec = SkinFrameCodec(can_ids=self.layout.can_ids)
        self._idle = SkinTransmitter(self.layout.num_segments, TransmitConfig(
            min_interval=scenario.sim_skin.min_interval,
            keepalive_period=scenario.sim_skin.keepalive_period))
        self._idle_u = np.clip(self.layout.voltages.mean(axis=1), 0.0, 5.0)
        self._idle_up = np.clip(self.layout.tare, 0.0, 5.0)
        self._born = clock()
        # Bookkeeping.
        self.started = not cfg.start_on_enable
        self.start_wall = self._born if self.started else math.nan
        self.sim_time = 0.0
        self._sim_ticks = 0
        self.steps = 0
        self.frames_sent = 0
        self.send_errors = 0
        self.max_lag = 0.0
        self.skin_stopped = False
        self.events: list[tuple[float, str]] = []
        samples = math.ceil(cfg.record_seconds / cfg.record_period)
        self._record: dict[str, deque] = {k: deque(maxlen=samples)
                                          for k in ("time", "q", "v", "force")}
        self._next_record = 0.0
        steps = math.ceil(cfg.record_seconds / cfg.period)
        self._trace_wall: deque[float] = deque(maxlen=steps)
        self._trace_command: deque[float] = deque(maxlen=steps)
        self._estop = False

    # -- fault injection -------------------------------------------------------------
    def stop_skin(self, stopped: bool = True) -> None:
        """The skin goes silent (or speaks again): no frame leaves for the skin bus."""
        self.skin_stopped = bool(stopped)
        self._event(f"skin {'stopped' if stopped else 'resumed'}")

    def inject_fault(self, node_id: int, code: int = 0x5530, *,
                     persistent: bool = False) -> None:
        """Drive ``node_id`` faults with EMCY ``code`` (cleared by the master's fault reset,
        or with ``persistent`` only after :meth:`clear_fault`)."""
        self._axis(node_id).inject_fault(code, persistent=persistent)
        self._event(f"node {node_id}: fault 0x{code:04X}" + (" (persistent)" if persistent
                                                              else ""))

    def clear_fault(self, node_id: int) -> None:
        """Removes a persistent fault's cause (the master still has to reset it)."""
        self._axis(node_id).clear_fault()
        self._event(f"node {node_id}: fault cause cleared")

    def mute_drive(self, node_id: int, muted: bool = True) -> None:
        """Drive ``node_id`` goes silent (no heartbeat, no feedback) or speaks again."""
        self._axis(node_id).mute(muted)
        self._event(f"node {node_id}: {'muted' if muted else 'unmuted'}")

    def estop(self, pressed: bool = True) -> None:
        """The e-stop circuit removes (or gives back) the drives' power.

        Pressed: every drive faults (EMCY :data:`ESTOP_ERROR_CODE`) and stays faulted
        until released and reset by the master's next enable.
        """
        self._estop = bool(pressed)
        for node_id in self.node_ids:
            axis = self._axis(node_id)
            if pressed:
                axis.inject_fault(ESTOP_ERROR_CODE, persistent=True)
            else:
                axis.clear_fault()
        self._event(f"e-stop {'pressed' if pressed else 'released'}")

    def _axis(self, node_id: int):
        if node_id not in self.drives.axes:
            raise ValueError(f"no drive with node id {node_id}; the emulator has "
                             f"{self.node_ids}")
        return self.drives[node_id]

    def _event(self, text: str) -> None:
        self.events.append((self._clock(), text))
        log.info("emulator: %s", text)

    # -- one step --------------------------------------------------------------------
    def step(self) -> None:
        """One period: commands → plant → axes → drives (TPDOs) → skin frames."""
        cfg = self.config
        if self.started:
            self._apply_targets()
            # k * period, as Drake times the skin's periodic tick: a sum of periods
            # drifts below it and would send a tick's frames twice.
            self._sim_ticks += 1
            self.sim_time = self._sim_ticks * cfg.period
            self.simulator.AdvanceTo(self.sim_time)
            self._sync_axes()
            frames = self._frames_port.Eval(self.context)
            self._maybe_record()
        else:
            frames = self._idle_frames(self._clock() - self._born)
        self.drives.step()
        now = self._clock()
        self._trace_wall.append(now)
        # What the master commands the drives that hear it (a muted one keeps its
        # last target: it hears no RPDO, and its silence is the master's to notice).
        self._trace_command.append(max((abs(self._commanded(i)) for i in self.node_ids
                                        if not self.drives[i].muted), default=0))
        if not self.started and all(
                self.drives[i].state is State.OPERATION_ENABLED for i in self.node_ids):
            self.started = True
            self.start_wall = now
            # The skin's frames go on counting from the keep-alives' counters.
            skin = self.station.GetSubsystemByName("sim_skin")
            skin.continue_counters(self.station.GetMutableSubsystemContext(skin, self.context),
                                   self._idle.counter)
            self._event("all drives in operation: the scenario starts")
        if self.started:
            behind = (now - self.start_wall) * self.config.realtime_rate - self.sim_time
            self.max_lag = max(self.max_lag, behind)
        if not self.skin_stopped:
            for msg in frames:
                try:
                    self.skin_bus.send(msg)
                    self.frames_sent += 1
                except can.CanError as exc:
                    self.send_errors += 1
                    if self.send_errors == 1:
                        log.warning("emulator: skin bus send failed: %s", exc)
        self.steps += 1

    def _commanded(self, node_id: int) -> int:
        """The target velocity the master last sent drive ``node_id`` [counts/s]."""
        raw = self.drives[node_id].node.data_store.get(TARGET_VELOCITY, {}).get(0)
        return int.from_bytes(raw, "little", signed=True) if raw else 0

    def _apply_targets(self) -> None:
        dc, dt = self.drive_config, self.config.period
        target = np.array([self._models[i].target_velocity for i in self.node_ids])
        arm_v = target[:8] / self._arm_scale
        bound = self.config.tracking_bound
        q_arm = self._q[ARM_SLICE]
        self._q_d = np.clip(self._q_d + arm_v * dt, q_arm - bound, q_arm + bound)
        left, right = target[8:10] / dc.wheel_counts_per_rad
        twist = platform_twist(left, right, dc.wheel_radius, dc.track_width)
        self._gap_d = float(np.clip(self._gap_d + target[10] / dc.gripper_counts_per_m * dt,
                                    *_GAP_RANGE))
        self._fix_commands(arm_v, twist)

    def _fix_commands(self, arm_v: np.ndarray, twist) -> None:
        ctx = self.context
        self._ports[PORT_ARM_DESIRED_STATE].FixValue(ctx, np.concatenate([self._q_d, arm_v]))
        self._ports[PORT_BASE_TWIST].FixValue(ctx, np.asarray(twist, float))
        self._ports[PORT_GRIPPER_COMMAND].FixValue(ctx, [self._gap_d])

    def _sync_axes(self) -> None:
        dc = self.drive_config
        x = self._state_port.Eval(self.context)
        q, v = x[:NUM_ROBOT_DOFS], x[NUM_ROBOT_DOFS:]
        self._q = q.copy()
        models = [self._models[i] for i in self.node_ids]
        for k, model in enumerate(models[:8]):
            model.position = q[3 + k] * self._arm_scale[k]
            model.velocity = v[3 + k] * self._arm_scale[k]
        d_left, d_right = _wheel_increments(self._pose, q[:3], dc.wheel_radius, dc.track_width)
        self._wheels += (d_left, d_right)
        self._pose = q[:3].copy()
        yaw = q[2]
        forward = v[0] * math.cos(yaw) + v[1] * math.sin(yaw)
        rates = wheel_speeds(forward, v[2], dc.wheel_radius, dc.track_width)
        for model, angle, rate in zip(models[8:10], self._wheels, rates, strict=True):
            model.position = angle * dc.wheel_counts_per_rad
            model.velocity = rate * dc.wheel_counts_per_rad
        models[10].position = (q[11] + q[12]) * dc.gripper_counts_per_m
        models[10].velocity = (v[11] + v[12]) * dc.gripper_counts_per_m

    def _idle_frames(self, t: float) -> list[can.Message]:
        idx = self._idle.step(t, np.zeros(self.layout.num_segments, bool))
        if not len(idx):
            return []
        return self._codec.encode_batch(
            self.layout.can_ids[idx], self._idle_u[idx, 0], self._idle_u[idx, 1],
            self._idle_up[idx], self._idle.counter[idx], int(Status.IDLE), t)

    def _maybe_record(self) -> None:
        if self.sim_time + 1e-9 < self._next_record:
            return
        self._next_record += self.config.record_period
        x = self._state_port.Eval(self.context)
        truth = self._truth_port.Eval(self.context)
        rec = self._record
        rec["time"].append(self.sim_time)
        rec["q"].append(x[:NUM_ROBOT_DOFS].copy())
        rec["v"].append(x[NUM_ROBOT_DOFS:].copy())
        rec["force"].append(np.asarray(truth.force, float).copy())

    # -- running ---------------------------------------------------------------------
    def run(self, duration: float | None = None, *,
            between_steps: Callable[[], bool] | None = None) -> None:
        """Steps in real time (``realtime_rate``) for ``duration`` wall seconds.

        At most ``max_seconds``.  ``between_steps()`` is called while waiting and
        after every step; returning True stops the loop.  When the emulator falls
        behind it catches up by stepping back to back, by at most ``max_catch_up`` s.
        """
        cfg = self.config
        limit = cfg.max_seconds if duration is None else min(duration, cfg.max_seconds)
        begin = self._clock()
        next_step = begin
        while True:
            now = self._clock()
            if now - begin >= limit:
                break
            if between_steps is not None and between_steps():
                break
            if now < next_step:
                time.sleep(min(next_step - now, 0.001))
                continue
            self.step()
            next_step += cfg.period / cfg.realtime_rate
            if now - next_step > cfg.max_catch_up:
                next_step = now

    def status(self) -> dict:
        """A snapshot: started, sim time, drive states and targets, frames, lag."""
        wall = self._clock() - self.start_wall if self.started else 0.0
        return {
            "started": self.started,
            "sim_time": self.sim_time,
            "steps": self.steps,
            "frames_sent": self.frames_sent,
            "skin_stopped": self.skin_stopped,
            "estop": self._estop,
            "max_lag": self.max_lag,
            "realtime_factor": self.sim_time / wall if wall > 0 else math.nan,
            "drive_states": {i: self.drives[i].state.value for i in self.node_ids},
            "targets": {i: self._models[i].target_velocity for i in self.node_ids},
            "commanded": {i: self._commanded(i) for i in self.node_ids},
            "q": self._q.tolist(),
            "cpu_time": time.process_time(),
        }

    def result(self) -> EmulatorResult:
        """Everything recorded so far."""
        rec = self._record
        n = self.layout.num_segments
        wall = self._clock() - self.start_wall if self.started else 0.0
        return EmulatorResult(
            time=np.asarray(rec["time"], float),
            q=np.asarray(rec["q"], float).reshape(-1, NUM_ROBOT_DOFS),
            v=np.asarray(rec["v"], float).reshape(-1, NUM_ROBOT_DOFS),
            skin_force=np.asarray(rec["force"], float).reshape(-1, n),
            trace_wall=np.asarray(self._trace_wall, float),
            trace_command=np.asarray(self._trace_command, float),
            start_wall=self.start_wall, sim_time=self.sim_time, steps=self.steps,
            frames_sent=self.frames_sent, max_lag=self.max_lag,
            realtime_factor=self.sim_time / wall if wall > 0 else math.nan,
            events=list(self.events))

    def shutdown(self) -> None:
        """Stops the drives (heartbeats) and closes both buses; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self.drives.shutdown()
        finally:
            self.skin_bus.shutdown()

    def __enter__(self) -> RobotEmulator:
        return self

    def __exit__(self, *exc) -> None:
        self.shutdown()


# --------------------------------------------------------------------------------------
# The emulator as a process.

_COMMANDS = {
    "stop_skin": lambda e, stopped=True: e.stop_skin(stopped),
    "inject_fault": lambda e, node_id, code=0x5530, persistent=False: e.inject_fault(
        node_id, code, persistent=persistent),
    "clear_fault": lambda e, node_id: e.clear_fault(node_id),
    "mute_drive": lambda e, node_id, muted=True: e.mute_drive(node_id, muted),
    "estop": lambda e, pressed=True: e.estop(pressed),
    "status": lambda e: e.status(),
    "result": lambda e: e.result(),
}


def serve_emulator_process(conn, scenario_yaml: str, drive_bus: CanBusConfig,
                           skin_bus: CanBusConfig, config: EmulatorConfig | None = None
                           ) -> None:
    """The emulator process's entry point: build, report ready, serve until told to stop.

    ``conn`` is one end of a ``multiprocessing.Pipe``: the process sends
    ``("ready", status)`` (or ``("error", text)``), then answers every request
    ``(name, args, kwargs)`` with ``("ok", value)`` or ``("error", text)``; ``("stop",
    (), {})`` is answered with the :class:`EmulatorResult` and ends the process.  A
    closed pipe, ``max_seconds``, SIGTERM, or the parent's end however it ends
    (:func:`~drake_skin.bus.transport.supervise_child`, also while the station is
    still being built) end it as well, with the buses closed.  SIGINT is ignored:
    the parent stops it.
    """
    supervise_child(EMULATOR_PROCESS_NAME)
    from drake_skin.scenario import load_scenario

    try:
        scenario = load_scenario(overrides=scenario_yaml)
        drives = open_bus(drive_bus)
        try:
            skin = open_bus(skin_bus)
        except BaseException:
            drives.shutdown()
            raise
        emulator = RobotEmulator(scenario, drives, skin, config)
    except Exception as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    stop = []

    def between_steps() -> bool:
        try:
            while conn.poll():
                name, args, kwargs = conn.recv()
                if name == "stop":
                    stop.append(True)
                    conn.send(("ok", emulator.result()))
                    return True
                try:
                    conn.send(("ok", _COMMANDS[name](emulator, *args, **kwargs)))
                except Exception as exc:  # a bad request: answer, keep running
                    conn.send(("error", f"{type(exc).__name__}: {exc}"))
        except (EOFError, OSError):
            return True  # the parent is gone
        return False

    with emulator:
        conn.send(("ready", emulator.status()))
        emulator.run(between_steps=between_steps)


class EmulatorProcess:
    """The parent's handle on an emulator process (see :func:`start_emulator_process`).

    Every method is a request answered by the process within ``timeout``
    (BusError otherwise).  :meth:`stop` (idempotent) ends it and returns its
    :class:`EmulatorResult`; use it as a context manager.
    """

    def __init__(self, process, conn, ready: dict):
        self.process = process
        self._conn = conn
        self.ready_status = ready
        self._result: EmulatorResult | None = None
        self._stopped = False

    def _call(self, name: str, *args, timeout: float = 10.0, **kwargs):
        if self._stopped:
            raise BusError(f"emulator process: {name}: the process was stopped")
        try:
            self._conn.send((name, args, kwargs))
            if not self._conn.poll(timeout):
                raise BusError(f"emulator process: no answer to {name!r} within {timeout} s")
            kind, value = self._conn.recv()
        except (EOFError, OSError) as exc:
            raise BusError(f"emulator process: {name}: the process is gone ({exc})") from exc
        if kind == "error":
            raise BusError(f"emulator process: {name}: {value}")
        return value

    def stop_skin(self, stopped: bool = True) -> None:
        self._call("stop_skin", stopped)

    def inject_fault(self, node_id: int, code: int = 0x5530, *, persistent: bool = False):
        self._call("inject_fault", node_id, code, persistent=persistent)

    def clear_fault(self, node_id: int) -> None:
        self._call("clear_fault", node_id)

    def mute_drive(self, node_id: int, muted: bool = True) -> None:
        self._call("mute_drive", node_id, muted)

    def estop(self, pressed: bool = True) -> None:
        self._call("estop", pressed)

    def status(self) -> dict:
        return self._call("status")

    def result(self) -> EmulatorResult:
        return self._call("result")

    def stop(self, timeout: float = 20.0) -> EmulatorResult | None:
        """Ends the process; returns its result (None if it had already died)."""
        if not self._stopped:
            try:
                self._result = self._call("stop", timeout=timeout)
            except BusError as exc:
                log.warning("%s", exc)
            self._stopped = True
            self._conn.close()
            self.process.join(timeout)
            if self.process.is_alive():
                self.process.terminate()
                self.process.join(timeout)
        return self._result

    def __enter__(self) -> EmulatorProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_emulator_process(scenario, *, drive_bus: CanBusConfig | None = None,
                           skin_bus: CanBusConfig | None = None,
                           config: EmulatorConfig | None = None,
                           ready_timeout: float = 120.0) -> EmulatorProcess:
    """Starts a :class:`RobotEmulator` of ``scenario`` in a new (spawned) process.

    The buses default to the scenario's ``hardware.drive_bus`` / ``hardware.skin_bus``
    and must cross processes (socketcand or a real interface).  Returns once the
    emulator has built its station and its drives are on the bus.

    Raises:
        BusError: the process reported an error (a bus that cannot be opened, …) or
            was not ready within ``ready_timeout`` s.
    """
    from pydrake.common.yaml import yaml_dump_typed

    drive_bus = drive_bus if drive_bus is not None else scenario.hardware.drive_bus
    skin_bus = skin_bus if skin_bus is not None else scenario.hardware.skin_bus
    for bus in (drive_bus, skin_bus):
        if bus.interface == "virtual":
            raise ValueError(f"{describe(bus)} is in-process only; the emulator process "
                             "cannot join it (use socketcand with a hub)")
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe(duplex=True)
    process = ctx.Process(target=serve_emulator_process, name="robot-emulator", daemon=True,
                          args=(child, yaml_dump_typed(scenario, defaults=type(scenario)()),
                                drive_bus, skin_bus, config))
    process.start()
    child.close()
    try:
        if not parent.poll(ready_timeout):
            raise BusError(f"emulator process not ready within {ready_timeout} s")
        kind, value = parent.recv()
    except (EOFError, OSError) as exc:
        process.join(5.0)
        raise BusError(f"emulator process died while starting (exit code "
                       f"{process.exitcode}): {exc}") from exc
    except BaseException:  # not ready in time, or SIGTERM / Ctrl-C while waiting
        process.terminate()
        process.join(5.0)
        raise
    if kind == "error":
        process.join(5.0)
        raise BusError(f"emulator process failed to start: {value}")
    return EmulatorProcess(process, parent, value)


# --------------------------------------------------------------------------------------
# Error frames through the socketcand protocol.


class FaultInjectingHub(SocketcandHub):
    """A :class:`SocketcandHub` that can also put error frames on a channel.

    :meth:`inject_error_frame` sends every raw-mode client of the channel a
    socketcand ``< error id sec.usec >`` message, which python-can's socketcand
    client turns into an error frame (``is_error_frame``, the id carrying the
    SocketCAN error class, e.g. :data:`CAN_ERR_BUSOFF`).  The socketcand message
    carries no data bytes, so only classes told by the id (bus off, restarted)
    can be injected, not error passive.  Thread-safe: the injection is handed to
    the hub's own loop (served within one poll, ≤ 50 ms when run by ``start()``).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        super().__init__(host, port)
        self._injections: queue.SimpleQueue = queue.SimpleQueue()
        #: Error frames injected so far.
        self.error_frames_injected = 0

    def inject_error_frame(self, channel: str, error_class: int = CAN_ERR_BUSOFF) -> None:
        """Queues an error frame of ``error_class`` for every client on ``channel``."""
        if not 0 <= error_class <= 0x1FFFFFFF:
            raise ValueError(f"error class 0x{error_class:X} does not fit a CAN id")
        self._injections.put((channel, int(error_class)))

    def poll(self, timeout: float = 0.0) -> None:
        while True:
            try:
                channel, error_class = self._injections.get_nowait()
            except queue.Empty:
                break
            line = f"< error {error_class:08X} {time.time():.6f} >"
            for client in list(self._clients.values()):
                if client.raw and client.channel == channel:
                    self._queue(client, line)
            self.error_frames_injected += 1
        super().poll(timeout)
