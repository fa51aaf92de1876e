"""A CANopen CiA 402 reference driver (python ``canopen``): one drive per axis.

:class:`Cia402Drive` is the master side of one axis: NMT start-up (reset
communication → boot-up → pre-operational → PDOs and parameters by SDO →
operational), heartbeat supervision as consumer, one RPDO (controlword +
target velocity, or + target position in CSP), two TPDOs (statusword +
position actual; velocity actual), and the CiA 402 state machine driven by the
controlword and read back from the statusword.

:class:`Cia402RobotDriver` is a :class:`~drake_skin.station.drivers.interface.JointDriver`
for the whole robot: 8 arm joints, the two wheels of the differential-drive
platform (``(v, ω)`` ↔ wheel speeds; odometry from the wheel encoders gives
``base_x, base_y, base_yaw``) and the gripper (one axis: the finger gap).

Threading: python-canopen receives in its notifier thread, which only stores
the latest TPDO, heartbeat and EMCY data.  ``read()`` and the per-tick writes
never wait; only the start-up (in the constructor) blocks, bounded by its
timeouts.  The drive emulator is :mod:`drake_skin.station.drivers.cia402_slave`.

Units on the bus are encoder counts and counts/s; the config says how many
per radian (arm joints, wheels) or per metre of gap (gripper).
"""

import dataclasses
import enum
import logging
import math
import threading
import time
import typing
from collections.abc import Callable
from dataclasses import dataclass

import canopen
import numpy as np
from canopen import objectdictionary as od
from canopen.nmt import NMT_STATES

from drake_skin.bus.connection import describe, open_bus
from drake_skin.errors import BusError
from drake_skin.signals import ARM_JOINTS, ROBOT_JOINTS
from drake_skin.station.base_driver import unicycle_step
from drake_skin.station.drivers.interface import DriverLimits, JointDriver, JointFeedback
from drake_skin.station.hardware_config import (  # noqa: F401 (the modes: part of this module's API)
    CYCLIC_SYNC_POSITION,
    CYCLIC_SYNC_VELOCITY,
    PROFILE_VELOCITY,
    SUPPORTED_MODES,
    VELOCITY_MODES,
    Cia402RobotConfig,
    HardwareConfig,
)

if typing.TYPE_CHECKING:
    from drake_skin.scenario import Scenario

log = logging.getLogger(__name__)

# Object indices (CiA 301 communication, CiA 402 drive profile).
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
PRODUCER_HEARTBEAT_TIME = 0x1017
RPDO_COMM, RPDO_MAP = 0x1400, 0x1600
TPDO_COMM, TPDO_MAP = 0x1800, 0x1A00
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_OF_OPERATION_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
TARGET_POSITION = 0x607A
PROFILE_ACCELERATION = 0x6083
QUICK_STOP_DECELERATION = 0x6085
TARGET_VELOCITY = 0x60FF

PDO_NOT_VALID = 1 << 31
NUM_PDOS = 2  # RPDO1/2 and TPDO1/2 exist in the built-in dictionary

INT32_MAX = 2**31 - 1


class State(enum.Enum):
    """The CiA 402 power state machine's states."""

    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


# (mask, value) of the statusword per state (CiA 402, table "statusword").
_STATUS_PATTERNS = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)

#: The statusword bits (low byte, plus "voltage enabled") a drive shows in each state.
STATUS_BITS = {
    State.NOT_READY_TO_SWITCH_ON: 0x00,
    State.SWITCH_ON_DISABLED: 0x40,
    State.READY_TO_SWITCH_ON: 0x21,
    State.SWITCHED_ON: 0x23,
    State.OPERATION_ENABLED: 0x27,
    State.QUICK_STOP_ACTIVE: 0x07,
    State.FAULT_REACTION_ACTIVE: 0x0F,
    State.FAULT: 0x08,
}
STATUS_VOLTAGE_ENABLED = 1 << 4
STATUS_REMOTE = 1 << 9
STATUS_TARGET_REACHED = 1 << 10

# Controlword commands (CiA 402, table "device control commands").
CW_SHUTDOWN = 0x06
CW_SWITCH_ON = 0x07
CW_ENABLE_OPERATION = 0x0F
CW_DISABLE_VOLTAGE = 0x00
CW_QUICK_STOP = 0x02
CW_FAULT_RESET = 0x80
#: Writes with bit 7 low before a repeated fault reset raises it again.
REARM_CYCLES = 3


def decode_statusword(statusword: int) -> State:
    """The state a statusword shows (unknown patterns read as NOT_READY_TO_SWITCH_ON)."""
    for mask, value, state in _STATUS_PATTERNS:
        if statusword & mask == value:
            return state
    return State.NOT_READY_TO_SWITCH_ON


class Goal(enum.Enum):
    """What the master wants from a drive."""

    DISABLED = "disabled"  # power stage off: READY_TO_SWITCH_ON
    ENABLED = "enabled"  # OPERATION_ENABLED
    QUICK_STOP = "quick stop"  # QUICK_STOP_ACTIVE (or SWITCH_ON_DISABLED if not running)


def next_controlword(state: State, goal: Goal, previous: int, *,
                     reset_fault: bool = False) -> int:
    """The controlword that moves a drive in ``state`` one step towards ``goal``.

    A drive in FAULT stays there unless ``reset_fault`` (the master arms it once
    per explicit enable): then bit 7 rises, which is the fault reset, and stays
    high while the drive is in FAULT, so a drive that samples its controlword
    once per cycle cannot miss it; any other goal lowers it again.
    """
    if goal is Goal.QUICK_STOP:
        return CW_QUICK_STOP
    if goal is Goal.DISABLED:
        return CW_DISABLE_VOLTAGE if state is State.QUICK_STOP_ACTIVE else CW_SHUTDOWN
    # Goal.ENABLED
    if state is State.FAULT:
        return CW_FAULT_RESET if reset_fault else CW_SHUTDOWN
    return {
        State.SWITCH_ON_DISABLED: CW_SHUTDOWN,
        State.READY_TO_SWITCH_ON: CW_SWITCH_ON,
        State.SWITCHED_ON: CW_ENABLE_OPERATION,
        State.OPERATION_ENABLED: CW_ENABLE_OPERATION,
        State.QUICK_STOP_ACTIVE: CW_DISABLE_VOLTAGE,
    }.get(state, CW_DISABLE_VOLTAGE)


# --------------------------------------------------------------------------------------
# The built-in object dictionary.


def _var(name: str, index: int, subindex: int, data_type: int, access: str = "rw",
         default: int | None = 0, mappable: bool = False) -> od.ODVariable:
    var = od.ODVariable(name, index, subindex)
    var.data_type = data_type
    var.access_type = access
    var.default = default
    var.pdo_mappable = mappable
    return var


def _record(name: str, index: int, members: list[od.ODVariable]) -> od.ODRecord:
    record = od.ODRecord(name, index)
    record.add_member(_var("Highest sub-index supported", index, 0, od.UNSIGNED8, "ro",
                           max(m.subindex for m in members)))
    for member in members:
        record.add_member(member)
    return record


def make_object_dictionary(node_id: int) -> od.ObjectDictionary:
    """The minimal CiA 402 object dictionary of one axis (master and emulator share it).

    Every PDO starts invalid (COB-ID bit 31); the master configures them by SDO.
    """
    d = od.ObjectDictionary()
    d.node_id = node_id
    d.add_object(_var("Device type", DEVICE_TYPE, 0, od.UNSIGNED32, "ro", 0x00020192))
    d.add_object(_var("Error register", ERROR_REGISTER, 0, od.UNSIGNED8, "ro", 0))
    d.add_object(_var("Producer heartbeat time", PRODUCER_HEARTBEAT_TIME, 0, od.UNSIGNED16))
    for n in range(NUM_PDOS):
        for comm, mapping, base, kind in ((RPDO_COMM, RPDO_MAP, 0x200, "RPDO"),
                                          (TPDO_COMM, TPDO_MAP, 0x180, "TPDO")):
            cob = base + 0x100 * n + node_id
            d.add_object(_record(f"{kind}{n + 1} communication parameter", comm + n, [
                _var("COB-ID", comm + n, 1, od.UNSIGNED32, default=PDO_NOT_VALID | cob),
                _var("Transmission type", comm + n, 2, od.UNSIGNED8, default=255),
                _var("Inhibit time", comm + n, 3, od.UNSIGNED16),
                _var("Event timer", comm + n, 5, od.UNSIGNED16),
            ]))
            d.add_object(_record(f"{kind}{n + 1} mapping parameter", mapping + n, [
                _var(f"Mapped object {k}", mapping + n, k, od.UNSIGNED32) for k in range(1, 9)
            ]))
            d[mapping + n][0].access_type = "rw"
            d[mapping + n][0].default = 0
    for name, index, data_type, access in (
            ("Error code", ERROR_CODE, od.UNSIGNED16, "ro"),
            ("Controlword", CONTROLWORD, od.UNSIGNED16, "rw"),
            ("Statusword", STATUSWORD, od.UNSIGNED16, "ro"),
            ("Quick stop option code", QUICK_STOP_OPTION, od.INTEGER16, "rw"),
            ("Modes of operation", MODES_OF_OPERATION, od.INTEGER8, "rw"),
            ("Modes of operation display", MODES_OF_OPERATION_DISPLAY, od.INTEGER8, "ro"),
            ("Position actual value", POSITION_ACTUAL, od.INTEGER32, "ro"),
            ("Velocity actual value", VELOCITY_ACTUAL, od.INTEGER32, "ro"),
            ("Target position", TARGET_POSITION, od.INTEGER32, "rw"),
            ("Profile acceleration", PROFILE_ACCELERATION, od.UNSIGNED32, "rw"),
            ("Quick stop deceleration", QUICK_STOP_DECELERATION, od.UNSIGNED32, "rw"),
            ("Target velocity", TARGET_VELOCITY, od.INTEGER32, "rw")):
        d.add_object(_var(name, index, 0, data_type, access, mappable=True))
    d[QUICK_STOP_OPTION].default = 6  # quick stop ramp, stay in QUICK_STOP_ACTIVE
    return d


# --------------------------------------------------------------------------------------
# One axis.


@dataclass(frozen=True)
class AxisFeedback:
    """The latest data of one axis, as received (counts)."""

    position: int = 0
    velocity: int = 0
    statusword: int = 0
    # time.monotonic() when the older of the two TPDOs arrived; -inf before both.
    stamp: float = -math.inf

    @property
    def state(self) -> State:
        return decode_statusword(self.statusword)


class Cia402Drive:
    """The master side of one CiA 402 axis on a canopen Network.

    ``configure()`` (blocking, bounded) brings the node from NMT boot to
    operational with its PDOs mapped; then every tick ``write(target)`` sends
    the RPDO with the controlword that moves the drive towards the goal set
    by :meth:`enable`, :meth:`disable` or :meth:`quick_stop`, and
    :meth:`feedback` / :meth:`faults` return what the notifier thread stored.
    """

    def __init__(self, network: canopen.Network, node_id: int, *, name: str | None = None,
                 mode: int = PROFILE_VELOCITY, heartbeat_period: float = 0.05,
                 heartbeat_timeout: float = 0.25, feedback_period: float = 0.005,
                 clock: Callable[[], float] = time.monotonic):
        if not 1 <= node_id <= 127:
            raise ValueError(f"CANopen node id must be 1..127, not {node_id}")
        if mode not in SUPPORTED_MODES:
            raise ValueError(f"mode of operation {mode} is not one of {SUPPORTED_MODES}")
        if not heartbeat_timeout > heartbeat_period > 0:
            raise ValueError("need heartbeat_timeout > heartbeat_period > 0")
        self.node_id = node_id
        self.name = name or f"node {node_id}"
        self.label = f"node {node_id} ({self.name})" if name else f"node {node_id}"
        self.mode = mode
        self.heartbeat_period = heartbeat_period
        self.heartbeat_timeout = heartbeat_timeout
        self.feedback_period = feedback_period
        self._clock = clock
        self.node = canopen.RemoteNode(node_id, make_object_dictionary(node_id))
        network.add_node(self.node)
        self.network = network
        self.goal = Goal.DISABLED
        self._controlword = CW_SHUTDOWN
        self._reset_armed = False
        self._reset_rearm = 0
        self._lock = threading.Lock()
        self._feedback = AxisFeedback()
        self._tpdo_stamps = [-math.inf, -math.inf]
        self._pending = [0, 0, 0]  # statusword, position, velocity as received
        self._heartbeat_stamp = -math.inf
        self._nmt_state: int | None = None
        self._bootups = 0
        self._emcy: list[str] = []
        self._configured = False
        self.node.nmt.add_heartbeat_callback(self._on_heartbeat)
        self.node.emcy.add_callback(self._on_emcy)

    # -- start-up (blocking) ---------------------------------------------------------
    def configure(self, *, timeout: float = 1.0, reset: bool = True) -> None:
        """NMT boot → pre-operational → SDO configuration → operational; raises BusError.

        Returns once the heartbeat reports OPERATIONAL and both TPDOs have arrived.
        """
        node = self.node
        try:
            if reset:
                bootups = self._bootups
                node.nmt.send_command(0x82)  # reset communication → boot-up → pre-op
                self._wait(lambda: self._bootups > bootups, timeout, "no boot-up after NMT "
                           "reset communication")
            else:
                node.nmt.state = "PRE-OPERATIONAL"
            node.sdo.RESPONSE_TIMEOUT = timeout
            node.sdo[PRODUCER_HEARTBEAT_TIME].raw = round(self.heartbeat_period * 1000)
            node.sdo[MODES_OF_OPERATION].raw = self.mode
            node.sdo[CONTROLWORD].raw = CW_DISABLE_VOLTAGE  # stay in SWITCH_ON_DISABLED
            self._configure_pdos()
            node.nmt.state = "OPERATIONAL"
            self._wait(lambda: self._nmt_state == 0x05, timeout,
                       "heartbeat does not report OPERATIONAL")
            self._wait(lambda: self.feedback().stamp > -math.inf, timeout, "no TPDO received")
        except canopen.SdoAbortedError as exc:
            raise BusError(f"CANopen {self.label}: SDO aborted during start-up: {exc}") from exc
        except canopen.SdoCommunicationError as exc:
            raise BusError(f"CANopen {self.label}: no SDO answer during start-up: {exc}") \
                from exc
        self._configured = True
        self._heartbeat_stamp = self._clock()

    def _configure_pdos(self) -> None:
        target = TARGET_POSITION if self.mode == CYCLIC_SYNC_POSITION else TARGET_VELOCITY
        layouts = (
            (self.node.rpdo, 0x200, [[CONTROLWORD, target], None]),
            (self.node.tpdo, 0x180, [[STATUSWORD, POSITION_ACTUAL], [VELOCITY_ACTUAL]]),
        )
        for pdos, base, maps in layouts:
            for n, variables in enumerate(maps):
                pdo = pdos[n + 1]
                pdo.clear()
                pdo.cob_id = base + 0x100 * n + self.node_id
                pdo.trans_type = 255
                pdo.event_timer = round(self.feedback_period * 1000) if base == 0x180 else 0
                pdo.enabled = variables is not None
                for index in variables or []:
                    pdo.add_variable(index)
                pdo.save()
        for n in range(NUM_PDOS):
            self.node.tpdo[n + 1].add_callback(self._on_tpdo)

    def _wait(self, condition: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise BusError(f"CANopen {self.label}: {what} within {timeout} s")
            time.sleep(0.002)

    # -- notifier-thread callbacks ---------------------------------------------------
    def _on_heartbeat(self, state: int) -> None:
        self._heartbeat_stamp = self._clock()
        self._nmt_state = state
        if state == 0:
            self._bootups += 1

    def _on_emcy(self, error) -> None:
        with self._lock:
            if error.code & 0xFF00 == 0:
                self._emcy.clear()
            else:
                self._emcy.append(f"EMCY 0x{error.code:04X} ({error.get_desc() or 'no text'})")

    def _on_tpdo(self, pdo) -> None:
        now = self._clock()
        with self._lock:
            which = (pdo.cob_id - self.node_id - 0x180) // 0x100
            if which == 0:
                self._pending[0] = pdo[0].raw
                self._pending[1] = pdo[1].raw
            else:
                self._pending[2] = pdo[0].raw
            self._tpdo_stamps[which] = now
            self._feedback = AxisFeedback(self._pending[1], self._pending[2], self._pending[0],
                                          min(self._tpdo_stamps))

    # -- per tick (non-blocking) -----------------------------------------------------
    def feedback(self) -> AxisFeedback:
        with self._lock:
            return self._feedback

    @property
    def enabled(self) -> bool:
        return self.feedback().state is State.OPERATION_ENABLED

    def faults(self) -> list[str]:
        """Active faults of this axis, each naming the node."""
        out = []
        if self._configured:
            age = self._clock() - self._heartbeat_stamp
            if age > self.heartbeat_timeout:
                out.append(f"{self.label}: heartbeat missing for {age:.3f} s "
                           f"> {self.heartbeat_timeout} s")
            elif self._nmt_state != 0x05:
                nmt = NMT_STATES.get(self._nmt_state, self._nmt_state)
                out.append(f"{self.label}: NMT state {nmt}, not OPERATIONAL")
        fb = self.feedback()
        if fb.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            with self._lock:
                detail = "; ".join(self._emcy) or f"statusword 0x{fb.statusword:04X}"
            out.append(f"{self.label}: drive fault: {detail}")
        return out

    def enable(self) -> None:
        """Requests OPERATION_ENABLED; a drive in FAULT gets one fault reset first."""
        self.goal = Goal.ENABLED
        self._reset_armed = True
        # Bit 7 still high from an earlier reset: drop it for a few cycles (a drive
        # that samples once per cycle must see it low), so this makes a new edge.
        self._reset_rearm = REARM_CYCLES if self._controlword & CW_FAULT_RESET else 0

    def disable(self) -> None:
        """Requests READY_TO_SWITCH_ON (power stage off)."""
        self.goal = Goal.DISABLED
        self._reset_armed = False

    def quick_stop(self) -> None:
        """Requests the drive's quick stop (QUICK_STOP_ACTIVE when it was running)."""
        self.goal = Goal.QUICK_STOP
        self._reset_armed = False

    def write(self, target: int = 0) -> None:
        """Sends the RPDO: the next controlword and ``target`` (counts/s, or counts in CSP).

        The target is zeroed unless the drive is (and stays) in OPERATION_ENABLED.
        """
        state = self.feedback().state
        cw = next_controlword(state, self.goal, self._controlword,
                              reset_fault=self._reset_armed and not self._reset_rearm)
        self._reset_rearm = max(self._reset_rearm - 1, 0)
        if cw & CW_FAULT_RESET and not self._controlword & CW_FAULT_RESET:
            with self._lock:  # the reset's rising edge: the old fault's EMCYs are history
                self._emcy.clear()
        if self._reset_armed and state not in (State.FAULT, State.FAULT_REACTION_ACTIVE) \
                and self.goal is Goal.ENABLED:
            self._reset_armed = False  # reset done (or nothing to reset): one per enable
        self._controlword = cw
        if self.goal is not Goal.ENABLED or state is not State.OPERATION_ENABLED:
            target = self.feedback().position if self.mode == CYCLIC_SYNC_POSITION else 0
        pdo = self.node.rpdo[1]
        pdo[0].raw = cw
        pdo[1].raw = int(max(-INT32_MAX, min(INT32_MAX, target)))
        pdo.transmit()


# --------------------------------------------------------------------------------------
# The robot.


def wheel_speeds(v: float, omega: float, wheel_radius: float, track_width: float
                 ) -> tuple[float, float]:
    """(left, right) wheel speeds [rad/s] for a platform twist (v [m/s], ω [rad/s])."""
    half = 0.5 * track_width
    return (v - omega * half) / wheel_radius, (v + omega * half) / wheel_radius


def platform_twist(left: float, right: float, wheel_radius: float, track_width: float
                   ) -> tuple[float, float]:
    """(v, ω) of the platform for (left, right) wheel speeds [rad/s]; inverse of the above."""
    return (0.5 * wheel_radius * (left + right),
            wheel_radius * (right - left) / track_width)


def odometry_step(pose: np.ndarray, d_left: float, d_right: float, wheel_radius: float,
                  track_width: float) -> np.ndarray:
    """The pose [x, y, θ] after the wheels turned by (d_left, d_right) [rad]."""
    ds, dth = platform_twist(d_left, d_right, wheel_radius, track_width)
    return unicycle_step(pose, ds, dth, 1.0)


class Cia402RobotDriver(JointDriver):
    """The robot on CiA 402 drives: 8 arm axes, 2 wheel axes, 1 gripper axis.

    The constructor opens the bus and brings every node to operational
    (blocking, bounded by ``startup_timeout`` per step; BusError naming the
    node otherwise).  Joints are ``signals.ROBOT_JOINTS``; the base joints come
    from wheel odometry; both fingers report half the gripper gap.
    """

    joint_names = ROBOT_JOINTS

    def __init__(self, config: Cia402RobotConfig | None = None,
                 limits: DriverLimits | None = None, *,
                 clock: Callable[[], float] = time.monotonic):
        super().__init__(limits)
        self.config = config if config is not None else Cia402RobotConfig()
        self.config.check()
        cfg = self.config
        self._clock = clock
        self._arm_scale = np.asarray(cfg.arm_counts_per_rad, dtype=float)
        self._pose = np.asarray(cfg.initial_base_pose, dtype=float).reshape(3).copy()
        self._wheel_counts: tuple[int, int] | None = None
        bus = open_bus(cfg.bus)
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = 0.05  # short, so that shutdown is quick
        self.network.connect()
        names = [*ARM_JOINTS, "left_wheel", "right_wheel", "gripper"]
        self.drives = [Cia402Drive(self.network, node_id, name=name, mode=cfg.mode,
                                   heartbeat_period=cfg.heartbeat_period,
                                   heartbeat_timeout=cfg.heartbeat_timeout,
                                   feedback_period=cfg.feedback_period, clock=clock)
                       for node_id, name in zip(cfg.node_ids(), names, strict=True)]
        try:
            for drive in self.drives:
                drive.configure(timeout=cfg.startup_timeout)
        except BusError as exc:
            self.network.disconnect()
            self._closed = True
            hint = self._startup_hint()
            if hint is None:
                raise
            raise BusError(f"{exc}; {hint}") from exc
        except BaseException:
            self.network.disconnect()
            self._closed = True
            raise

    def _startup_hint(self) -> str | None:
        """The likely cause when a drive sent no boot-up message (None otherwise)."""
        failed = next(d for d in self.drives if not d._configured)
        if failed._bootups:
            return None
        answered = [d.node_id for d in self.drives if d._bootups]
        if answered:
            return (f"nodes {answered} answered on the same bus, so check node "
                    f"{failed.node_id}'s id (hardware.cia402) and its power")
        bus = self.config.bus
        text = (f"no drive answered on {describe(bus)}: is the robot (or `drake-skin "
                "emulate` with the same scenario) running on that bus and channel, and the "
                "bus up?")
        if bus.interface == "socketcand":
            text += (" A socketcand hub left over from an earlier run accepts connections "
                     "but relays nothing; `drake-skin emulate` names a stale one when it "
                     "cannot start its own")
        return text

    @classmethod
    def from_hardware_config(cls, hardware: HardwareConfig,
                             scenario: "Scenario | None" = None) -> "Cia402RobotDriver":
        """The driver of a scenario's ``hardware`` section (what
        :func:`drake_skin.station.hardware.make_driver` calls): ``hardware.cia402`` with
        ``bus = hardware.drive_bus``, the scenario's base pose as odometry start,
        and ``hardware.limits``."""
        config = dataclasses.replace(hardware.cia402, bus=hardware.drive_bus)
        if scenario is not None:
            config.initial_base_pose = list(scenario.robot.base_pose)
        config.check(where="hardware.cia402")
        return cls(config, hardware.limits)

    @property
    def arm(self) -> list[Cia402Drive]:
        return self.drives[:8]

    def enable(self) -> None:
        for drive in self.drives:
            drive.enable()
            drive.write(0)

    def disable(self) -> None:
        for drive in self.drives:
            drive.disable()
            drive.write(0)

    def quick_stop(self) -> None:
        for drive in self.drives:
            drive.quick_stop()
            drive.write(0)

    def _read(self) -> JointFeedback:
        cfg = self.config
        fbs = [d.feedback() for d in self.drives]
        q = np.zeros(len(ROBOT_JOINTS))
        v = np.zeros(len(ROBOT_JOINTS))
        q[3:11] = [f.position for f in fbs[:8]] / self._arm_scale
        v[3:11] = [f.velocity for f in fbs[:8]] / self._arm_scale
        left, right = fbs[8], fbs[9]
        counts = (left.position, right.position)
        if self._wheel_counts is not None and left.stamp > -math.inf and right.stamp > -math.inf:
            d_left = (counts[0] - self._wheel_counts[0]) / cfg.wheel_counts_per_rad
            d_right = (counts[1] - self._wheel_counts[1]) / cfg.wheel_counts_per_rad
            self._pose = odometry_step(self._pose, d_left, d_right, cfg.wheel_radius,
                                       cfg.track_width)
        if left.stamp > -math.inf and right.stamp > -math.inf:
            self._wheel_counts = counts
        speed, omega = platform_twist(left.velocity / cfg.wheel_counts_per_rad,
                                      right.velocity / cfg.wheel_counts_per_rad,
                                      cfg.wheel_radius, cfg.track_width)
        q[0:3] = self._pose
        v[0:3] = [speed * math.cos(self._pose[2]), speed * math.sin(self._pose[2]), omega]
        gap = fbs[10].position / cfg.gripper_counts_per_m
        gap_rate = fbs[10].velocity / cfg.gripper_counts_per_m
        q[11:13] = 0.5 * gap
        v[11:13] = 0.5 * gap_rate
        faults = [text for d in self.drives for text in d.faults()]
        return JointFeedback(q, v, timestamp=min(f.stamp for f in fbs),
                             enabled=all(f.state is State.OPERATION_ENABLED for f in fbs),
                             faults=faults)

    def _send_velocity(self, v: np.ndarray) -> None:
        cfg = self.config
        for drive, rate, scale in zip(self.arm, v[3:11], self._arm_scale, strict=True):
            drive.write(round(rate * scale))
        yaw = self._pose[2]
        speed = v[0] * math.cos(yaw) + v[1] * math.sin(yaw)  # the lateral part cannot happen
        left, right = wheel_speeds(speed, v[2], cfg.wheel_radius, cfg.track_width)
        self.drives[8].write(round(left * cfg.wheel_counts_per_rad))
        self.drives[9].write(round(right * cfg.wheel_counts_per_rad))
        self.drives[10].write(round((v[11] + v[12]) * cfg.gripper_counts_per_m))

    def _close(self) -> None:
        try:
            for drive in self.drives:
                drive.disable()
                drive.write(0)
        except Exception as exc:  # the bus may already be gone; still disconnect
            log.warning("cia402 driver: could not disable the drives at shutdown: %s", exc)
        self.network.disconnect()
