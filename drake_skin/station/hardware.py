"""The hardware station: the real robot behind the simulated station's port names.

``build_hardware_station(scenario)`` (also ``build_station(scenario,
hardware=True)``) returns a :class:`HardwareStation`, a Diagram with exactly
the command and measured-state ports of the simulated station plus a few
``hardware.*`` extras and ``skin.bus_status``:

=========================================  ======  ===================================
port                                       size    meaning
=========================================  ======  ===================================
input  ``arm.desired_state``               16      [q_d (8); v_d (8)] of the arm joints
input  ``base.twist_command``              2       [v (m/s); ω (rad/s)] of the platform
input  ``gripper.position_command``        1       gap between the fingers [m]
input  ``hardware.enable``  (optional)     1       > 0.5: run (a rising edge enables)
input  ``hardware.estop``   (optional)     1       > 0.5: emergency stop
output ``robot.state_measured``            26      [q (13); v (13)], signals.ROBOT_JOINTS
output ``skin.frames``                     —       the skin bus's frames of this tick
output ``skin.bus_status``                 —       :class:`~drake_skin.bus.sources.BusStatus`
output ``hardware.status``                 —       :class:`~.drivers.HardwareStatus`
output ``hardware.skin_ok``                1       1 while the skin watchdog is satisfied
output ``hardware.skin_status``            —       :class:`SkinWatchdogStatus` (why not)
=========================================  ======  ===================================

Inside::

    arm.desired_state ───────►┌────────────────────┐
    base.twist_command ──────►│ HardwareInterface  ├──► robot.state_measured
    gripper.position_command ►│  (the scenario's   ├──► hardware.status ──────┐
    hardware.estop ──────────►│   JointDriver)     │◄── skin_ok ◄──┐          │
                   ┌─────────►└────────────────────┘               │          │
                   │ enable                                        │          │
    hardware.enable ─► EnableGate ◄── skin_ok, hardware.status ◄───┼──────────┘
    ┌────────────────┐ skin.frames ┌──────────────┐                │
    │ BusFrameSource ├────────────►│ SkinWatchdog ├── skin_ok ─────┴─► hardware.skin_ok
    │  (skin bus)    ├─bus_status─►│              ├──► hardware.skin_status
    └────────────────┘             └──────────────┘
          └──► skin.frames, skin.bus_status

Watchdogs (each trips the interface, which latches, quick-stops the drives and
then writes zero velocity until enable is released and raised again):

- skin: a segment is stale after ``skin_watchdog.segment_timeout`` without a
  valid frame (keep-alives come every 100 ms); more than
  ``max_stale_segments`` stale segments (no frames at all: all of them) → skin
  not ok; a segment heard but without a usable reading for as long (every frame
  with the fault bit, a voltage out of range, or stuck) is unusable, and more
  than ``max_unusable_segments`` of them → skin not ok, saying how many are
  usable and the most common fault kinds; the skin bus in bus-off, or in error
  passive (``trip_on_error_passive``), from ``skin.bus_status`` → skin not ok;
- the interface's own: joint feedback older than ``interface.feedback_timeout``,
  a drive fault, ``hardware.estop``, drives not in operation after enable, a
  driver call raising (see :mod:`drake_skin.station.drivers.interface`).

Enable is explicit: a rising edge of ``hardware.enable``; or, with that port
unconnected and ``interface.enable_on_start: true``, the :class:`EnableGate`
raises it once at the first tick where no watchdog cause (other than a drive
fault, which the enable resets) is active.  Nothing is commanded before.

Real time: the diagram must run at ``hardware.realtime_rate`` (1.0) against a
robot (``simulator.set_target_realtime_rate``); the interface counts late ticks
(``hardware.status.overruns``); :func:`hardware_summary` reports them.

Resources: the station owns the driver and the skin bus;
:meth:`HardwareStation.shutdown` (idempotent; also a context manager) disables
the drives and closes both.  Errors: :class:`~drake_skin.errors.ConfigError`
(bad config, driver spec or driver arguments, naming the field),
:class:`~drake_skin.errors.BusError` (a bus or a drive that cannot be reached,
naming interface, channel and node).
"""

# HardwareConfig and SkinWatchdogConfig live in drake_skin.station.hardware_config (light, so
# that loading a scenario does not load this module's python-can, drivers and
# transport); they are exported here too.

import collections
import dataclasses
import inspect
import logging
import math
import time
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import can
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

from drake_skin.bus.connection import open_bus
from drake_skin.bus.sources import BusFrameSource, BusStatus
from drake_skin.controller.config import MapperConfig
from drake_skin.controller.frame_sequence import frame_kinds, new_sequence, sequence_batch
from drake_skin.errors import ConfigError
from drake_skin.signals import (
    PORT_ARM_DESIRED_STATE,
    PORT_BASE_TWIST,
    PORT_BUS_STATUS,
    PORT_GRIPPER_COMMAND,
    PORT_HARDWARE_ENABLE,
    PORT_HARDWARE_ESTOP,
    PORT_HARDWARE_SKIN_OK,
    PORT_HARDWARE_SKIN_STATUS,
    PORT_HARDWARE_STATUS,
    PORT_ROBOT_STATE,
    PORT_SKIN_FRAMES,
)
from drake_skin.skin.frames import DBC_PATH, PAYLOAD_KINDS, FaultKind, FrameList, SkinFrameCodec
from drake_skin.station.drivers.interface import (
    HardwareInterface,
    HardwareStatus,
    JointDriver,
    load_driver_class,
)
from drake_skin.station.hardware_config import HardwareConfig, SkinWatchdogConfig

if typing.TYPE_CHECKING:
    from drake_skin.scenario import Scenario

log = logging.getLogger(__name__)

__all__ = [
    "PORT_HARDWARE_SKIN_OK",
    "EnableGate",
    "HardwareConfig",
    "HardwareStation",
    "SkinWatchdog",
    "SkinWatchdogConfig",
    "SkinWatchdogStatus",
    "build_hardware_station",
    "hardware_summary",
    "make_driver",
]


_INF = math.inf
_OK, _DUPLICATE = int(FaultKind.OK), int(FaultKind.DUPLICATE)
_PAYLOAD = np.zeros(len(FaultKind), bool)  # by kind: the codec decoded the payload
_PAYLOAD[[int(k) for k in PAYLOAD_KINDS]] = True


# --------------------------------------------------------------------------------------
# The skin watchdog.


@dataclass(frozen=True)
class SkinWatchdogStatus:
    """The ``hardware.skin_status`` output."""

    # The skin is fine (the value of hardware.skin_ok).
    ok: bool = False
    # Why not, when not ok.
    reasons: tuple[str, ...] = ("no skin frame yet",)
    # CAN ids of the segments without a valid frame for longer than segment_timeout.
    stale_segments: tuple[int, ...] = ()
    # CAN ids of the segments heard, but without a usable reading for that long.
    unusable_segments: tuple[int, ...] = ()
    # Valid skin frames seen so far.
    frames: int = 0
    # The skin bus's state (from skin.bus_status): "ACTIVE", "PASSIVE" or "ERROR" (bus off).
    bus_state: str = "ACTIVE"
    # Times the watchdog went from ok to not ok.
    trips: int = 0
    # Age of the newest valid frame at the last tick [s].
    newest_frame_age: float = _INF


@dataclass
class _SkinSight:
    """The watchdog's state: per segment, when it was last heard and last usable, the
    kind of its last unusable frame, and its counter and data (the sequence state of
    :mod:`~drake_skin.controller.frame_sequence`)."""

    seen: np.ndarray
    usable: np.ndarray
    last_bad: np.ndarray
    sequence: np.ndarray
    since: np.ndarray

    @classmethod
    def start(cls, n: int) -> "_SkinSight":
        return cls(np.full(n, -_INF), np.full(n, -_INF), np.zeros(n, np.int64),
                   *new_sequence(n))

    def copy(self) -> "_SkinSight":
        return _SkinSight(*(a.copy() for a in dataclasses.astuple(self)))


class SkinWatchdog(LeafSystem):
    """Is the skin alive?  Every segment heard recently and usable, and the bus healthy.

    .. code-block:: text

                               ┌──────────────┐
        skin.frames ──────────►│ SkinWatchdog ├─► hardware.skin_ok (1)
        skin.bus_status (opt) ►│              ├─► hardware.skin_status
                               └──────────────┘      (SkinWatchdogStatus)

    A periodic unrestricted update (``period``: the frame source's, so that no
    tick's frames are missed) decodes the frames (the codec of ``mapper.dbc_path``)
    and stamps with ``clock()`` (wall time, like the HardwareInterface) each
    segment it hears (a valid frame: a segment's id, 8 data bytes, a classic data
    frame) and each that delivers a usable reading: a frame the mapper's checks
    before the quad accept (the codec's, the counter, the fault bit, stuck data:
    :func:`~drake_skin.controller.frame_sequence.frame_kinds` with the ``mapper``
    config's ``max_repeats`` and ``stuck_timeout``), idle keep-alives included.
    skin_ok goes low when more than ``max_stale_segments`` segments were not heard
    for ``segment_timeout`` (before any frame, none was), when more than
    ``max_unusable_segments`` were heard but not usable that long, or when the bus
    is off / error passive.  The update runs half a period after the source's
    (offset ``period / 2``), so it sees the frames the source drained at once:
    after a stall of the control loop, the frames that queued up meanwhile count,
    and only a silent skin looks stale (the interface's own watchdogs judge the
    stall).  The outputs only copy state.  skin_ok is not latched; the interface
    latches the trip.
    """

    def __init__(self, can_ids: Sequence[int], config: SkinWatchdogConfig | None = None, *,
                 period: float, clock: Callable[[], float] = time.monotonic,
                 mapper: MapperConfig | None = None):
        super().__init__()
        self._config = dataclasses.replace(config) if config else SkinWatchdogConfig()
        self._config.check()
        self._mapper = mapper or MapperConfig()
        self._mapper.validate()
        if not period > 0:
            raise ValueError(f"period must be > 0, got {period}")
        self._can_ids = np.asarray(can_ids, np.int64)
        self._codec = SkinFrameCodec(self._mapper.dbc_path or DBC_PATH,
                                     can_ids=[int(i) for i in self._can_ids])
        self._clock = clock
        self.frames_input = self.DeclareAbstractInputPort(PORT_SKIN_FRAMES,
                                                          AbstractValue.Make(FrameList()))
        self.bus_status_input = self.DeclareAbstractInputPort(PORT_BUS_STATUS,
                                                              AbstractValue.Make(BusStatus()))
        n = len(self._can_ids)
        self._ok_index = self.DeclareDiscreteState(1)
        self._sight_index = self.DeclareAbstractState(AbstractValue.Make(_SkinSight.start(n)))
        self._status_index = self.DeclareAbstractState(
            AbstractValue.Make(SkinWatchdogStatus()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.5 * period, self._on_tick)
        self.skin_ok_output = self.DeclareStateOutputPort(PORT_HARDWARE_SKIN_OK,
                                                          self._ok_index)
        self.status_output = self.DeclareStateOutputPort(PORT_HARDWARE_SKIN_STATUS,
                                                         self._status_index)

    def _look(self, sight: _SkinSight, frames, now: float) -> int:
        """Stamps ``sight`` with this tick's frames; returns how many were valid."""
        d = self._codec.decode_batch(frames)
        if not len(d):
            return 0
        m = self._mapper
        repeats, _, age = sequence_batch(d, self._codec.data_mask, sight.sequence,
                                         sight.since, now)
        kind = frame_kinds(d, repeats, age, m.max_repeats, m.stuck_timeout)
        heard = (d.index >= 0) & _PAYLOAD[d.error]
        sight.seen[d.index[heard]] = now
        usable = kind == _OK
        sight.usable[d.index[usable]] = now
        bad = heard & ~usable & (kind != _DUPLICATE)  # a tolerated repeat tells nothing
        sight.last_bad[d.index[bad]] = kind[bad]
        return int(np.count_nonzero(heard))

    def _on_tick(self, context, state) -> None:
        cfg = self._config
        now = self._clock()
        sight = context.get_abstract_state(self._sight_index).get_value().copy()
        old: SkinWatchdogStatus = context.get_abstract_state(self._status_index).get_value()
        valid = self._look(sight, self.frames_input.Eval(context), now)
        seen = sight.seen
        reasons = []
        n = len(seen)
        stale = np.flatnonzero(now - seen > cfg.segment_timeout)
        if len(stale) > cfg.max_stale_segments:
            if np.all(np.isinf(seen)):
                reasons.append(f"no skin frame yet from any of {n} segments")
            else:
                reasons.append(f"no valid skin frame for > {cfg.segment_timeout} s from "
                               f"{len(stale)} of {n} segments (CAN ids "
                               f"{self._ids(stale)}); at most {cfg.max_stale_segments} "
                               f"may be stale")
        unusable = np.flatnonzero((now - seen <= cfg.segment_timeout)
                                  & (now - sight.usable > cfg.segment_timeout))
        if len(unusable) > cfg.max_unusable_segments:
            kinds = collections.Counter(FaultKind(int(k)).name for k in sight.last_bad[unusable])
            why = ", ".join(f"{name} on {count}" for name, count in kinds.most_common(3))
            reasons.append(f"usable skin readings from {n - len(stale) - len(unusable)} of {n} "
                           f"segments: {len(unusable)} heard but unusable for > "
                           f"{cfg.segment_timeout} s ({why}; CAN ids {self._ids(unusable)}); "
                           f"at most {cfg.max_unusable_segments} may be unusable")
        bus_state = can.BusState.ACTIVE
        if self.bus_status_input.HasValue(context):
            bus: BusStatus = self.bus_status_input.Eval(context)
            bus_state = bus.state
            detail = f" ({bus.last_error})" if bus.last_error else ""
            if bus_state is can.BusState.ERROR:
                reasons.append(f"skin bus off{detail}")
            elif bus_state is can.BusState.PASSIVE and cfg.trip_on_error_passive:
                reasons.append(f"skin bus error passive{detail}")
        ok = not reasons
        if old.ok and not ok:
            log.warning("skin watchdog: %s", "; ".join(reasons))
        newest = float(now - seen.max()) if n else _INF
        status = SkinWatchdogStatus(
            ok=ok, reasons=tuple(reasons),
            stale_segments=tuple(int(i) for i in self._can_ids[stale]),
            unusable_segments=tuple(int(i) for i in self._can_ids[unusable]),
            frames=old.frames + valid, bus_state=bus_state.name,
            trips=old.trips + (1 if old.ok and not ok else 0), newest_frame_age=newest)
        state.get_mutable_abstract_state(self._sight_index).set_value(sight)
        state.get_mutable_abstract_state(self._status_index).set_value(status)
        state.get_mutable_discrete_state(self._ok_index).set_value([1.0 if ok else 0.0])

    def _ids(self, segments: np.ndarray) -> str:
        """The CAN ids of ``segments``, at most six."""
        ids = ", ".join(f"0x{int(i):03X}" for i in self._can_ids[segments[:6]])
        return ids + (", …" if len(segments) > 6 else "")


class EnableGate(LeafSystem):
    """The interface's enable: ``hardware.enable``, or enable-on-start once all is clear.

    .. code-block:: text

                                  ┌────────────┐
        hardware.enable (1, opt) ►│            │
        hardware.skin_ok (1) ────►│ EnableGate ├─► enable (1)
        hardware.status ─────────►│            │
                                  └────────────┘

    With ``hardware.enable`` connected, its value passes through (sampled each
    ``period``).  Without it, the output is 0 until, with ``enable_on_start``, a
    tick finds the skin ok and the interface reporting no watchdog cause other
    than a drive fault (which the enable resets); from then on it is 1.  So
    ``enable_on_start`` enables once, as soon as the robot can run; a later trip
    stays latched.
    """

    def __init__(self, *, period: float, enable_on_start: bool = False):
        super().__init__()
        self._enable_on_start = bool(enable_on_start)
        self.enable_input = self.DeclareVectorInputPort(PORT_HARDWARE_ENABLE, 1)
        self.skin_ok_input = self.DeclareVectorInputPort(PORT_HARDWARE_SKIN_OK, 1)
        self.status_input = self.DeclareAbstractInputPort(
            PORT_HARDWARE_STATUS, AbstractValue.Make(HardwareStatus()))
        self._enable_index = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._on_tick)
        self.enable_output = self.DeclareStateOutputPort("enable", self._enable_index)

    def _on_tick(self, context, discrete_state) -> None:
        if self.enable_input.HasValue(context):
            level = float(self.enable_input.Eval(context)[0] > 0.5)
        elif context.get_discrete_state(self._enable_index).get_value()[0] > 0.5:
            level = 1.0
        else:
            level = float(self._enable_on_start and self._ready(context))
        discrete_state.set_value(self._enable_index, [level])

    def _ready(self, context) -> bool:
        if not (self.skin_ok_input.HasValue(context)
                and self.skin_ok_input.Eval(context)[0] >= 0.5):
            return False
        status: HardwareStatus = self.status_input.Eval(context)
        blocking = [c for c in status.causes if not c.startswith("drive fault: ")]
        return status.ticks > 0 and not blocking


# --------------------------------------------------------------------------------------
# The driver.


def make_driver(hardware: HardwareConfig, scenario: "Scenario | None" = None) -> JointDriver:
    """The driver ``hardware.driver`` names, constructed (and so started) from the config.

    A driver class with a ``from_hardware_config(hardware, scenario)`` classmethod
    builds itself from the config (the cia402 driver: ``hardware.cia402`` with
    ``bus = drive_bus`` and the scenario's base pose as odometry start).  Any
    other JointDriver class is called
    with ``driver_kwargs`` plus ``bus``, ``limits`` and ``scenario`` for the
    parameters of those names it has.

    Raises:
        ConfigError: the spec cannot be loaded, or the constructor rejects the arguments.
        BusError: (from the driver) a bus or drive cannot be reached.
    """
    cls = load_driver_class(hardware.driver)
    from_hardware_config = getattr(cls, "from_hardware_config", None)
    if from_hardware_config is not None:  # a driver with its own section (cia402)
        return from_hardware_config(hardware, scenario)
    kwargs: dict[str, typing.Any] = dict(hardware.driver_kwargs)
    try:
        parameters = inspect.signature(cls).parameters
    except (TypeError, ValueError):
        parameters = {}
    for name, value in (("bus", hardware.drive_bus), ("limits", hardware.limits),
                        ("scenario", scenario)):
        if name in parameters and name not in kwargs:
            kwargs[name] = value
    try:
        inspect.signature(cls).bind(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"{cls.__module__}.{cls.__qualname__} does not take "
                          f"{sorted(kwargs)}: {exc}", where="hardware",
                          item=f"driver {hardware.driver!r}", field="driver_kwargs") from None
    except ValueError:
        pass  # no signature to check against: let the call tell
    return cls(**kwargs)


# --------------------------------------------------------------------------------------
# The station.


class HardwareStation(Diagram):
    """The hardware station Diagram (see the module docstring); owns driver and skin bus.

    Attributes: ``interface`` (HardwareInterface), ``driver`` (its JointDriver),
    ``skin_source`` (BusFrameSource), ``skin_watchdog``, ``enable_gate``, ``config``
    (the HardwareConfig used).  ``shutdown()`` is idempotent; use it as a context
    manager.
    """

    def __init__(self, scenario: "Scenario", *, driver: JointDriver | None = None,
                 skin_bus: can.BusABC | None = None,
                 clock: Callable[[], float] = time.monotonic):
        super().__init__()
        from drake_skin.scenario import load_layout

        hw = scenario.hardware
        hw.check()
        self.config = hw
        self._closed = False
        layout = load_layout(scenario)
        self._mapper = scenario.mapper
        frame_period = scenario.mapper.period
        # 1. The skin bus first (it fails fast), then the driver (its start-up blocks).
        bus = skin_bus if skin_bus is not None else open_bus(hw.skin_bus)
        self.skin_source = BusFrameSource(hw.skin_bus, period=frame_period, bus=bus,
                                          max_frames_per_tick=hw.max_frames_per_tick)
        try:
            self.driver = driver if driver is not None else make_driver(hw, scenario)
        except BaseException:
            self.skin_source.shutdown()
            raise
        try:
            self._build(layout.can_ids, frame_period, clock)
        except BaseException:
            self.shutdown()
            raise

    def _build(self, can_ids, frame_period: float, clock) -> None:
        hw = self.config
        builder = DiagramBuilder()
        # 2. The systems: interface (driver), skin source, skin watchdog, enable gate.
        self.interface = builder.AddNamedSystem(
            "hardware_interface", HardwareInterface(self.driver, hw.interface, clock=clock))
        builder.AddNamedSystem("skin_source", self.skin_source)
        self.skin_watchdog = builder.AddNamedSystem("skin_watchdog", SkinWatchdog(
            can_ids, hw.skin_watchdog, period=frame_period, clock=clock, mapper=self._mapper))
        self.enable_gate = builder.AddNamedSystem("enable_gate", EnableGate(
            period=hw.interface.period, enable_on_start=hw.interface.enable_on_start))
        # 3. Skin → watchdog → interface; the gate drives the interface's enable.
        builder.Connect(self.skin_source.frames_output, self.skin_watchdog.frames_input)
        builder.Connect(self.skin_source.bus_status_output,
                        self.skin_watchdog.bus_status_input)
        builder.Connect(self.skin_watchdog.skin_ok_output, self.interface.skin_ok_input)
        builder.Connect(self.skin_watchdog.skin_ok_output, self.enable_gate.skin_ok_input)
        builder.Connect(self.interface.status_output, self.enable_gate.status_input)
        builder.Connect(self.enable_gate.enable_output, self.interface.enable_input)
        # 4. Exported ports: the sim station's names, then the hardware extras.
        builder.ExportInput(self.interface.arm_input, PORT_ARM_DESIRED_STATE)
        builder.ExportInput(self.interface.base_input, PORT_BASE_TWIST)
        builder.ExportInput(self.interface.gripper_input, PORT_GRIPPER_COMMAND)
        builder.ExportInput(self.enable_gate.enable_input, PORT_HARDWARE_ENABLE)
        builder.ExportInput(self.interface.estop_input, PORT_HARDWARE_ESTOP)
        builder.ExportOutput(self.interface.state_output, PORT_ROBOT_STATE)
        builder.ExportOutput(self.skin_source.frames_output, PORT_SKIN_FRAMES)
        builder.ExportOutput(self.skin_source.bus_status_output, PORT_BUS_STATUS)
        builder.ExportOutput(self.interface.status_output, PORT_HARDWARE_STATUS)
        builder.ExportOutput(self.skin_watchdog.skin_ok_output, PORT_HARDWARE_SKIN_OK)
        builder.ExportOutput(self.skin_watchdog.status_output, PORT_HARDWARE_SKIN_STATUS)
        builder.BuildInto(self)
        self.set_name("station")

    def shutdown(self) -> None:
        """Disables the drives, closes the driver and the skin bus; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            if getattr(self, "driver", None) is not None:
                self.driver.shutdown()
        finally:
            self.skin_source.shutdown()

    def __enter__(self) -> "HardwareStation":
        return self

    def __exit__(self, *exc) -> None:
        self.shutdown()


def build_hardware_station(scenario: "Scenario", **kwargs) -> HardwareStation:
    """The hardware station of ``scenario.hardware`` (see the module docstring).

    Opens the skin bus and starts the driver (for cia402: every drive to
    operational, bounded by its timeouts).  ``kwargs`` go to :class:`HardwareStation`
    (``driver=`` an already built JointDriver, ``skin_bus=`` an open bus,
    ``clock=``).  The caller owns the result: ``shutdown()`` it, or use ``with``.
    """
    return HardwareStation(scenario, **kwargs)


def hardware_summary(station: HardwareStation, root_context) -> dict:
    """The station's health for a summary: interface, timing, skin watchdog, skin bus."""
    context = station.GetMyContextFromRoot(root_context)
    status: HardwareStatus = station.GetOutputPort(PORT_HARDWARE_STATUS).Eval(context)
    skin: SkinWatchdogStatus = station.GetOutputPort(PORT_HARDWARE_SKIN_STATUS).Eval(context)
    bus: BusStatus = station.GetOutputPort(PORT_BUS_STATUS).Eval(context)
    period = station.config.interface.period
    return {
        "mode": status.mode,
        "enabled": status.enabled,
        "reasons": list(status.reasons),
        "causes": list(status.causes),
        "faults": list(status.faults),
        "control_period_s": period,
        "ticks": status.ticks,
        "overruns": status.overruns,
        "overrun_fraction": status.overruns / status.ticks if status.ticks else 0.0,
        "max_tick_interval_s": status.max_tick_interval,
        "feedback_age_s": status.feedback_age if math.isfinite(status.feedback_age) else None,
        "skin": {"ok": skin.ok, "reasons": list(skin.reasons), "trips": skin.trips,
                 "frames": skin.frames, "stale_segments": list(skin.stale_segments),
                 "unusable_segments": list(skin.unusable_segments),
                 "bus_state": skin.bus_state},
        "skin_bus": {"state": bus.state.name, "frames": bus.frames,
                     "error_frames": bus.error_frames, "bus_errors": bus.bus_errors,
                     "drain_overruns": bus.overruns, "last_error": bus.last_error},
    }
