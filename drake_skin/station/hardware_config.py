"""The configuration of the real robot: plain dataclasses, nothing that opens hardware.

``Scenario.hardware`` is a :class:`HardwareConfig`: the driver's name, its CiA 402
section, the joint limits, both CAN buses, the control loop and the watchdogs.
Loading a scenario needs these types but none of the hardware code, so they live
here, apart from the modules that use them: :mod:`drake_skin.station.hardware` (the
hardware station), :mod:`drake_skin.station.drivers.interface` and
:mod:`drake_skin.station.drivers.cia402` (python ``canopen``), which import them from here
(and still export them).  Besides numpy it imports only
:mod:`drake_skin.bus.sources` (``CanBusConfig``; the simulated skin needs that
module anyway), so ``load_scenario`` loads neither canopen, the drivers nor the
CAN transport; they load when a run asks for the hardware
(``build_station(scenario, hardware=True)``, ``load_driver_class("cia402")``).
"""

# No `from __future__ import annotations` here: these dataclasses are loaded from
# YAML by yaml_load_typed.

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from drake_skin.bus.config import SOCKETCAND_DEFAULT_PORT, CanBusConfig, socketcand_config
from drake_skin.checks import (
    FINITE,
    NON_NEGATIVE,
    NON_NEGATIVE_INT,
    POSITIVE,
    POSITIVE_INT,
    check_config,
    checked,
    dotted,
)
from drake_skin.errors import ConfigError
from drake_skin.signals import ARM_JOINTS, ROBOT_JOINTS

__all__ = [
    "CYCLIC_SYNC_POSITION",
    "CYCLIC_SYNC_VELOCITY",
    "PROFILE_VELOCITY",
    "SUPPORTED_MODES",
    "VELOCITY_MODES",
    "Cia402RobotConfig",
    "DriverLimits",
    "HardwareConfig",
    "HardwareInterfaceConfig",
    "SkinWatchdogConfig",
]

_INF = math.inf


# --------------------------------------------------------------------------------------
# Joint limits at the driver boundary (drake_skin.station.drivers.interface).


def _robot_default(base: Sequence[float], arm: float, finger: float) -> Callable[[], list]:
    return lambda: [*base, *([arm] * 8), finger, finger]


@dataclass
class DriverLimits:
    """Per-joint limits enforced at the driver boundary, in the driver's joint order.

    The defaults are for the 13 robot joints (``signals.ROBOT_JOINTS``); a driver
    of other joints must give its own.  Use ``.inf`` in YAML for "no limit".
    """

    # Lowest position [rad or m] per joint.
    position_lower: list[float] = field(
        default_factory=_robot_default([-_INF, -_INF, -_INF], -2.9, 0.0))
    # Highest position [rad or m] per joint.
    position_upper: list[float] = field(
        default_factory=_robot_default([_INF, _INF, _INF], 2.9, 0.05))
    # Largest |velocity| [rad/s or m/s] per joint (0 holds the joint).
    velocity: list[float] = checked(
        NON_NEGATIVE, default_factory=_robot_default([0.5, 0.5, 1.0], 1.5, 0.05))
    # Largest |acceleration| [rad/s² or m/s²] per joint.
    acceleration: list[float] = checked(
        NON_NEGATIVE, default_factory=_robot_default([1.0, 1.0, 2.0], 5.0, 0.5))

    def arrays(self, num_joints: int, *, where: str = "driver limits",
               prefix: str = "") -> tuple[np.ndarray, ...]:
        """(lower, upper, velocity, acceleration) as arrays, after the declared rules
        (:func:`~drake_skin.checks.check_config`), one entry per joint and lower <= upper;
        ConfigError otherwise (``prefix``: the dotted path of these limits in errors)."""
        check_config(self, where=where, prefix=prefix)
        out = []
        for name in ("position_lower", "position_upper", "velocity", "acceleration"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (num_joints,):
                raise ConfigError(f"has {value.size} entries, the driver has {num_joints} joints",
                                  where=where, field=dotted(prefix, name))
            out.append(value)
        lower, upper, velocity, acceleration = out
        if np.any(lower > upper):
            j = int(np.argmax(lower > upper))
            raise ConfigError(f"joint {j}: lower {lower[j]} > upper {upper[j]}", where=where,
                              field=dotted(prefix, "position_lower"))
        return lower, upper, velocity, acceleration


@dataclass
class HardwareInterfaceConfig:
    """How the HardwareInterface runs its driver."""

    # Control period [s]: one feedback read, watchdog check and command per period.
    period: float = checked(POSITIVE, default=0.01)
    # Trip when the oldest joint reading is older than this [s].
    feedback_timeout: float = checked(POSITIVE, default=0.1)
    # Trip when the drives have not reached operation this long after enable [s].
    enable_timeout: float = checked(POSITIVE, default=2.0)
    # Arm: v = v_d + gain · (q_d − q) [1/s] (0: feed-forward only).
    arm_position_gain: float = checked(NON_NEGATIVE, default=5.0)
    # Gripper fingers: v = gain · (gap/2 − q) [1/s].
    gripper_position_gain: float = checked(NON_NEGATIVE, default=5.0)
    # A tick is late (an overrun) when it comes more than (1 + this) periods after the last.
    overrun_tolerance: float = checked(NON_NEGATIVE, default=0.5)
    # Without a `hardware.enable` input: True enables at the first tick (still explicit).
    enable_on_start: bool = False

    def check(self, where: str = "hardware interface", prefix: str = "") -> None:
        """The declared rules (:func:`~drake_skin.checks.check_config`); ConfigError
        (``prefix``: the dotted path of this config in errors)."""
        check_config(self, where=where, prefix=prefix)


# --------------------------------------------------------------------------------------
# The CiA 402 reference driver (drake_skin.station.drivers.cia402).

# Modes of operation (0x6060).
PROFILE_VELOCITY = 3
CYCLIC_SYNC_POSITION = 8
CYCLIC_SYNC_VELOCITY = 9
VELOCITY_MODES = (PROFILE_VELOCITY, CYCLIC_SYNC_VELOCITY)
SUPPORTED_MODES = (PROFILE_VELOCITY, CYCLIC_SYNC_POSITION, CYCLIC_SYNC_VELOCITY)


def _eight(value: float) -> Callable[[], list[float]]:
    return lambda: [value] * 8


@dataclass
class Cia402RobotConfig:
    """The robot's CiA 402 drives: bus, node ids, units, platform geometry, timing."""

    # The CAN bus the drives are on.
    bus: CanBusConfig = field(default_factory=CanBusConfig)
    # Node ids of arm_joint1..8 (every node id of the robot distinct, in 1..127).
    arm_node_ids: list[int] = checked(POSITIVE_INT, default_factory=lambda: list(range(1, 9)))
    # Node ids of the platform's left and right wheel drives.
    left_wheel_node_id: int = checked(POSITIVE_INT, default=9)
    right_wheel_node_id: int = checked(POSITIVE_INT, default=10)
    # Node id of the gripper drive (its position is the finger gap).
    gripper_node_id: int = checked(POSITIVE_INT, default=11)
    # Encoder counts per radian of each arm joint.
    arm_counts_per_rad: list[float] = checked(
        POSITIVE, default_factory=_eight(2**17 / (2 * math.pi)))
    # Encoder counts per radian of wheel rotation.
    wheel_counts_per_rad: float = checked(POSITIVE, default=2**14 / (2 * math.pi))
    # Counts per metre of finger gap.
    gripper_counts_per_m: float = checked(POSITIVE, default=1e6)
    # Wheel radius [m] and distance between the wheels [m].
    wheel_radius: float = checked(POSITIVE, default=0.1)
    track_width: float = checked(POSITIVE, default=0.5)
    # The platform pose [x, y, yaw] odometry starts from.
    initial_base_pose: list[float] = checked(FINITE, default_factory=lambda: [0.0, 0.0, 0.0])
    # Mode of operation for every axis: 3 (profile velocity) or 9 (cyclic sync velocity).
    mode: int = PROFILE_VELOCITY
    # Heartbeat producer period written to each drive [s], and the consumer timeout [s]
    # (> heartbeat_period).
    heartbeat_period: float = checked(POSITIVE, default=0.05)
    heartbeat_timeout: float = checked(POSITIVE, default=0.25)
    # TPDO event timer [s]: how often each drive sends its feedback.  11 axes with one
    # RPDO per 10 ms tick and two TPDOs per 10 ms load a 1 Mbit/s bus to about 45 %.
    feedback_period: float = checked(POSITIVE, default=0.01)
    # Bound of each blocking start-up step (boot-up, SDO answer, first TPDO) [s].
    startup_timeout: float = checked(POSITIVE, default=1.0)

    def node_ids(self) -> list[int]:
        return [*self.arm_node_ids, self.left_wheel_node_id, self.right_wheel_node_id,
                self.gripper_node_id]

    def check(self, where: str = "cia402 driver", prefix: str = "") -> None:
        """The declared rules (:func:`~drake_skin.checks.check_config`), then the node
        ids, the sizes, the mode and the heartbeat timing; ConfigError (``prefix``: the
        dotted path of this config in errors)."""
        check_config(self, where=where, prefix=prefix)

        def fail(name: str, message: str) -> None:
            raise ConfigError(message, where=where, field=dotted(prefix, name))

        ids = self.node_ids()
        if len(self.arm_node_ids) != len(ARM_JOINTS):
            fail("arm_node_ids", f"needs {len(ARM_JOINTS)} ids, has {len(self.arm_node_ids)}")
        if len(set(ids)) != len(ids) or not all(1 <= i <= 127 for i in ids):
            fail("node ids", f"node ids must be distinct and in 1..127: {ids}")
        if len(self.arm_counts_per_rad) != len(ARM_JOINTS):
            fail("arm_counts_per_rad",
                 f"needs {len(ARM_JOINTS)} values, has {len(self.arm_counts_per_rad)}")
        if len(self.initial_base_pose) != 3:
            fail("initial_base_pose",
                 f"needs [x, y, yaw], has {len(self.initial_base_pose)} values")
        if self.mode not in VELOCITY_MODES:
            fail("mode", f"must be one of {VELOCITY_MODES}, is {self.mode}")
        if not self.heartbeat_timeout > self.heartbeat_period:
            fail("heartbeat_timeout", f"must be > heartbeat_period ({self.heartbeat_period}), "
                                      f"is {self.heartbeat_timeout}")


# --------------------------------------------------------------------------------------
# The hardware station (drake_skin.station.hardware).


def _hub_bus(channel: str) -> Callable[[], CanBusConfig]:
    return lambda: socketcand_config(channel, host="127.0.0.1", port=SOCKETCAND_DEFAULT_PORT)


@dataclass
class SkinWatchdogConfig:
    """When the skin counts as not ok (and the robot stops)."""

    # A segment is stale after this long without a valid frame [s]; segments send a
    # keep-alive every 100 ms (docs/can_protocol.md), so 2.5 periods by default.
    segment_timeout: float = checked(POSITIVE, default=0.25)
    # Trip when more than this many segments are stale (0: every segment must be heard;
    # the layout's segment count or more: only bus-off / error passive trip).
    max_stale_segments: int = checked(NON_NEGATIVE_INT, default=0)
    # Trip when more than this many segments are heard but deliver no usable reading
    # for longer than segment_timeout: every frame faulted (fault bit, a voltage out
    # of range, a non-finite timestamp) or stuck (the mapper's max_repeats and
    # stuck_timeout).  0: every heard segment must be usable; the layout's segment
    # count or more: never.  Readings outside their quad count as usable here (the
    # electronics work; the mapper drops the reading).
    max_unusable_segments: int = checked(NON_NEGATIVE_INT, default=0)
    # Trip on error passive as well (bus off always trips).
    trip_on_error_passive: bool = True

    def check(self, where: str = "hardware.skin_watchdog", prefix: str = "") -> None:
        """The declared rules (:func:`~drake_skin.checks.check_config`); ConfigError
        (``prefix``: the dotted path of this config in errors)."""
        check_config(self, where=where, prefix=prefix)


def _default_interface() -> HardwareInterfaceConfig:
    # The interface's defaults, with a feedback timeout that survives the 0.1-0.2 s
    # scheduling stalls seen on a loaded machine (docs/hardware.md).
    return HardwareInterfaceConfig(period=0.01, feedback_timeout=0.25)


@dataclass
class HardwareConfig:
    """The real robot: its driver, its buses, the control loop and the watchdogs."""

    # The driver class: "cia402" (the CiA 402 reference driver) or "package.module:Class"
    # naming a JointDriver subclass of your own.
    driver: str = "cia402"
    # Keyword arguments of a user driver's constructor (scalars).  Besides these, the
    # constructor gets `bus` (drive_bus), `limits` and `scenario` when it has
    # parameters of those names.  Not used by the cia402 driver (see `cia402`).
    driver_kwargs: dict[str, str | int | float | bool] = field(default_factory=dict)
    # The CiA 402 driver: node ids, encoder scaling, wheel radius and track width,
    # heartbeat and feedback timing.  Its `bus` is replaced by `drive_bus` and its
    # `initial_base_pose` by the scenario's robot.base_pose.
    cia402: Cia402RobotConfig = field(default_factory=Cia402RobotConfig)
    # Joint limits enforced at the driver boundary (driver joint order).
    limits: DriverLimits = field(default_factory=DriverLimits)
    # The drives' CAN bus (default: a socketcand hub on loopback, channel "drives").
    drive_bus: CanBusConfig = field(default_factory=_hub_bus("drives"))
    # The skin's CAN bus (may be the same bus as the drives'; then the mapper counts the
    # drives' frames as unknown ids).
    skin_bus: CanBusConfig = field(default_factory=_hub_bus("skin"))
    # The control loop: period [s], feedback / enable timeouts, gains, overrun
    # tolerance, and enable_on_start (False: start-up needs hardware.enable).
    interface: HardwareInterfaceConfig = field(default_factory=_default_interface)
    # The skin watchdog.
    skin_watchdog: SkinWatchdogConfig = field(default_factory=SkinWatchdogConfig)
    # Simulator real-time rate when running against the robot (1.0: real time).
    realtime_rate: float = checked(POSITIVE, default=1.0)
    # Most frames taken from the skin bus in one tick (the rest wait for the next).
    max_frames_per_tick: int = checked(POSITIVE_INT, default=1024)

    def check(self, where: str = "hardware", prefix: str = "") -> None:
        """The declared rules of every field, nested ones too
        (:func:`~drake_skin.checks.check_config`), then the driver's name and, for the
        cia402 driver, its section (:meth:`Cia402RobotConfig.check`) and the limits of
        the robot's joints (:meth:`DriverLimits.arrays`).  Raises ConfigError naming the
        field (``prefix``: the dotted path of this config in errors)."""
        check_config(self, where=where, prefix=prefix)
        if not self.driver.strip():
            raise ConfigError("names no driver class", where=where,
                              field=dotted(prefix, "driver"))
        if self.driver == "cia402":
            self.cia402.check(where=where, prefix=dotted(prefix, "cia402"))
            self.limits.arrays(len(ROBOT_JOINTS), where=where, prefix=dotted(prefix, "limits"))
