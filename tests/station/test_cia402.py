"""Tests of the CiA 402 driver (drivers/cia402.py) against its emulator (cia402_slave.py).

Master and slaves are real python-canopen nodes on real python-can buses:
``virtual`` in-process, and socketcand through a SocketcandHub across processes.
Loops are bounded by tick counts; no assertion is on timing.
"""

import itertools
import math
import multiprocessing
import time

import can
import canopen
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource
from support.refusal import assert_refused

from drake_skin.bus.config import CanBusConfig, socketcand_config
from drake_skin.bus.transport import SocketcandHub, spawn_on_bus
from drake_skin.errors import BusError, ConfigError
from drake_skin.signals import ARM_SLICE, NUM_ROBOT_DOFS, PORT_ARM_DESIRED_STATE
from drake_skin.station.drivers import HardwareInterface, HardwareInterfaceConfig
from drake_skin.station.drivers.cia402 import (
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    CW_QUICK_STOP,
    CW_SHUTDOWN,
    CYCLIC_SYNC_POSITION,
    MODES_OF_OPERATION_DISPLAY,
    POSITION_ACTUAL,
    STATUS_BITS,
    STATUS_REMOTE,
    STATUS_TARGET_REACHED,
    STATUS_VOLTAGE_ENABLED,
    STATUSWORD,
    Cia402Drive,
    Cia402RobotConfig,
    Cia402RobotDriver,
    Goal,
    State,
    decode_statusword,
    make_object_dictionary,
    next_controlword,
    odometry_step,
    platform_twist,
    wheel_speeds,
)
from drake_skin.station.drivers.cia402_slave import DriveEmulator, _transition, serve_emulator

_channels = itertools.count()


def _virtual_channel() -> str:
    return f"cia402_test_{next(_channels)}"


def _tick_until(drive: Cia402Drive, condition, target: int = 0, max_ticks: int = 400,
                period: float = 0.005) -> bool:
    """Writes the RPDO every ``period`` until ``condition()``; at most ``max_ticks`` ticks."""
    for _ in range(max_ticks):
        drive.write(target)
        if condition():
            return True
        time.sleep(period)
    return False


# -- pure functions ----------------------------------------------------------------------

@pytest.mark.parametrize("state", list(State))
def test_statusword_round_trip(state):
    for extra in (0, STATUS_REMOTE, STATUS_REMOTE | STATUS_TARGET_REACHED, 0x8000):
        bits = STATUS_BITS[state] | extra
        if state in (State.SWITCHED_ON, State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE):
            bits |= STATUS_VOLTAGE_ENABLED
        assert decode_statusword(bits) is state


@given(start=st.sampled_from([State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON,
                              State.SWITCHED_ON, State.OPERATION_ENABLED,
                              State.QUICK_STOP_ACTIVE, State.FAULT]))
def test_master_and_drive_state_machines_reach_operation(start):
    """Master controlwords against the drive-side transitions: OE within 5 words."""
    state, cw = start, CW_SHUTDOWN
    reset = True
    for _ in range(5):
        cw = next_controlword(state, Goal.ENABLED, cw, reset_fault=reset)
        reset = False
        if state is State.FAULT:
            state = State.SWITCH_ON_DISABLED if cw & CW_FAULT_RESET else state
        else:
            state = _transition(state, cw, mode_ok=True)
    assert state is State.OPERATION_ENABLED


def test_controlwords_for_stop_disable_and_fault():
    assert next_controlword(State.OPERATION_ENABLED, Goal.QUICK_STOP, 0) == CW_QUICK_STOP
    assert _transition(State.OPERATION_ENABLED, CW_QUICK_STOP, True) is State.QUICK_STOP_ACTIVE
    assert _transition(State.SWITCHED_ON, CW_QUICK_STOP, True) is State.SWITCH_ON_DISABLED
    assert next_controlword(State.OPERATION_ENABLED, Goal.DISABLED, 0) == CW_SHUTDOWN
    assert _transition(State.OPERATION_ENABLED, CW_SHUTDOWN, True) is State.READY_TO_SWITCH_ON
    # A fault is not reset unless asked; then bit 7 rises and is held while the drive
    # is in FAULT (a drive sampling once per cycle cannot miss the edge).
    assert next_controlword(State.FAULT, Goal.ENABLED, 0) == CW_SHUTDOWN
    assert next_controlword(State.FAULT, Goal.ENABLED, 0, reset_fault=True) == CW_FAULT_RESET
    assert next_controlword(State.FAULT, Goal.ENABLED, CW_FAULT_RESET,
                            reset_fault=True) == CW_FAULT_RESET
    # An unsupported mode of operation never reaches OPERATION_ENABLED.
    assert _transition(State.SWITCHED_ON, CW_ENABLE_OPERATION, False) is State.SWITCHED_ON


@given(v=st.floats(-2.0, 2.0), omega=st.floats(-3.0, 3.0))
def test_wheel_speeds_and_platform_twist_are_inverse(v, omega):
    left, right = wheel_speeds(v, omega, 0.1, 0.5)
    v2, omega2 = platform_twist(left, right, 0.1, 0.5)
    assert v2 == pytest.approx(v, abs=1e-9) and omega2 == pytest.approx(omega, abs=1e-9)


def test_odometry():
    # Both wheels one radian forward: straight 0.1 m along the heading.
    pose = odometry_step(np.array([1.0, 2.0, math.pi / 2]), 1.0, 1.0, 0.1, 0.5)
    np.testing.assert_allclose(pose, [1.0, 2.1, math.pi / 2], atol=1e-12)
    # Opposite wheels: turn in place by 2 r / b.
    pose = odometry_step(np.zeros(3), -1.0, 1.0, 0.1, 0.5)
    np.testing.assert_allclose(pose, [0.0, 0.0, 0.4], atol=1e-12)
    # A quarter circle of radius 1 in 10 steps ends at (1, 1).
    pose = np.zeros(3)
    r, b, radius = 0.1, 0.5, 1.0
    arc = (math.pi / 2) / 10
    for _ in range(10):
        pose = odometry_step(pose, arc * (radius - b / 2) / r, arc * (radius + b / 2) / r, r, b)
    np.testing.assert_allclose(pose, [1.0, 1.0, math.pi / 2], atol=1e-9)


def test_robot_config_bus_loads_from_yaml():
    config = yaml_load_typed(schema=Cia402RobotConfig, data="""
        bus: {interface: socketcand, channel: robot, kwargs: {port: 30001}}
    """)
    assert config.bus.interface == "socketcand" and config.bus.kwargs == {"port": 30001}


def test_object_dictionary_has_the_drive_objects_and_invalid_pdos():
    d = make_object_dictionary(7)
    for index in (0x6040, 0x6041, 0x6060, 0x6061, 0x6064, 0x606C, 0x60FF, 0x607A, 0x1017,
                  0x1400, 0x1600, 0x1800, 0x1A00):
        assert index in d
    assert d[0x1800][1].default == (1 << 31) | 0x187
    assert d[0x6064].pdo_mappable


def test_robot_config_loads_from_yaml_and_is_checked():
    config = yaml_load_typed(schema=Cia402RobotConfig, data="""
        gripper_node_id: 20
        wheel_radius: 0.08
        arm_counts_per_rad: [1, 2, 3, 4, 5, 6, 7, 8]
    """)
    assert config.gripper_node_id == 20 and config.arm_counts_per_rad[7] == 8.0
    config.check()
    config.right_wheel_node_id = config.left_wheel_node_id
    with pytest.raises(ConfigError, match="node ids must be distinct"):
        config.check()
    with pytest.raises(ConfigError, match="mode: must be one of"):
        Cia402RobotConfig(mode=8).check()


@pytest.mark.parametrize("overrides, message", [
    ("{hardware: {cia402: {wheel_radius: -0.1}}}",
     "hardware.cia402.wheel_radius: must be a finite number > 0, got -0.1"),
    ("{hardware: {cia402: {arm_counts_per_rad: [1, 2, .nan, 4, 5, 6, 7, 8]}}}",
     "hardware.cia402.arm_counts_per_rad[2]: must be a number, got nan"),
    ("{hardware: {cia402: {gripper_node_id: 0}}}",
     "hardware.cia402.gripper_node_id: must be a whole number >= 1, got 0"),
    ("{hardware: {cia402: {heartbeat_period: -0.05}}}",
     "hardware.cia402.heartbeat_period: must be a finite number > 0"),
    ("{hardware: {cia402: {initial_base_pose: [0, .inf, 0]}}}",
     "hardware.cia402.initial_base_pose[1]: must be a finite number, got inf"),
    ("{hardware: {interface: {feedback_timeout: 0}}}",
     "hardware.interface.feedback_timeout: must be a finite number > 0, got 0.0"),
    ("{hardware: {interface: {arm_position_gain: -5}}}",
     "hardware.interface.arm_position_gain: must be a finite number >= 0, got -5.0"),
    ("{hardware: {limits: {velocity: [.nan]}}}", "hardware.limits.velocity[0]: must be a number"),
    ("{hardware: {limits: {acceleration: [-1]}}}",
     "hardware.limits.acceleration[0]: must be a finite number >= 0, got -1.0"),
    ("{hardware: {skin_watchdog: {segment_timeout: .inf}}}",
     "hardware.skin_watchdog.segment_timeout: must be a finite number > 0, got inf"),
    ("{hardware: {skin_watchdog: {max_stale_segments: -1}}}",
     "hardware.skin_watchdog.max_stale_segments: must be a whole number >= 0, got -1"),
    ("{hardware: {drive_bus: {bitrate: -500000}}}",
     "hardware.drive_bus.bitrate: must be a whole number >= 1, got -500000"),
    ("{hardware: {realtime_rate: 0}}", "hardware.realtime_rate: must be a finite number > 0"),
    ("{hardware: {max_frames_per_tick: 0}}",
     "hardware.max_frames_per_tick: must be a whole number >= 1, got 0"),
])
def test_bad_hardware_settings_fail_at_load_naming_the_field(overrides, message):
    assert_refused(overrides, message)


def test_a_driver_built_from_hardware_runs_the_same_rules():
    from drake_skin.station.hardware_config import HardwareConfig

    hardware = HardwareConfig(cia402=Cia402RobotConfig(startup_timeout=-1.0))
    with pytest.raises(ConfigError, match=r"^hardware\.cia402: startup_timeout: must be a finite"):
        Cia402RobotDriver.from_hardware_config(hardware)  # refused before the bus opens


# -- one axis over virtual --------------------------------------------------------------------

NODE = 5


@pytest.fixture
def axis():
    """(emulator, drive): one emulated axis and its master, configured, on a virtual bus."""
    channel = _virtual_channel()
    emulator = DriveEmulator(can.Bus(interface="virtual", channel=channel), [NODE]).start()
    network = canopen.Network(can.Bus(interface="virtual", channel=channel))
    network.NOTIFIER_CYCLE = 0.05
    network.connect()
    try:
        drive = Cia402Drive(network, NODE, name="arm_joint1", heartbeat_period=0.02,
                            heartbeat_timeout=0.5)
        drive.configure(timeout=1.0)
        yield emulator, drive
    finally:
        network.disconnect()
        emulator.shutdown()


def _enable(drive: Cia402Drive) -> list[State]:
    seen = [drive.feedback().state]

    def record():
        state = drive.feedback().state
        if state is not seen[-1]:
            seen.append(state)
        return state is State.OPERATION_ENABLED

    drive.enable()
    assert _tick_until(drive, record), f"not enabled; states seen: {seen}"
    return seen


def test_boot_to_operation_enabled(axis):
    emulator, drive = axis
    slave = emulator[NODE]
    assert slave.boots >= 2  # power-on, then the master's NMT reset communication
    assert slave.node.nmt.state == "OPERATIONAL" and drive.faults() == []
    # The master mapped the PDOs by SDO; the slave reads its mapping from its own OD.
    assert [v.index for v in slave.node.tpdo[1].map] == [STATUSWORD, POSITION_ACTUAL]
    assert slave.node.sdo[0x1017].raw == 20  # ms
    assert drive.node.sdo[MODES_OF_OPERATION_DISPLAY].raw == 3
    seen = _enable(drive)
    assert seen == [State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON, State.SWITCHED_ON,
                    State.OPERATION_ENABLED]


def test_commanded_velocity_is_followed(axis):
    emulator, drive = axis
    _enable(drive)
    assert _tick_until(drive, lambda: abs(drive.feedback().velocity - 20000) < 50, 20000)
    p0 = drive.feedback().position
    assert _tick_until(drive, lambda: drive.feedback().position > p0 + 2000, 20000)
    assert _tick_until(drive, lambda: abs(drive.feedback().velocity + 5000) < 50, -5000)
    assert drive.faults() == []


def test_fault_injection_is_reported_and_reset_by_enable(axis):
    emulator, drive = axis
    _enable(drive)
    assert _tick_until(drive, lambda: drive.feedback().velocity > 5000, 10000)
    emulator[NODE].inject_fault(0x2310)
    assert _tick_until(drive, lambda: drive.faults() != [], 10000)
    assert drive.faults()[0].startswith("node 5 (arm_joint1): drive fault: EMCY 0x2310")
    assert drive.feedback().state in (State.FAULT, State.FAULT_REACTION_ACTIVE)
    # Without a new enable the fault stays, and the axis stops.
    assert not _tick_until(drive, lambda: drive.faults() == [], 10000, max_ticks=40)
    assert _tick_until(drive, lambda: abs(drive.feedback().velocity) < 50, 10000)
    _enable(drive)
    assert drive.faults() == []


def test_persistent_fault_survives_the_reset(axis):
    emulator, drive = axis
    _enable(drive)
    emulator[NODE].inject_fault(0x4310, persistent=True)
    assert _tick_until(drive, lambda: drive.feedback().state is State.FAULT)
    drive.enable()
    assert not _tick_until(drive, lambda: drive.enabled, max_ticks=60)
    assert drive.feedback().state is State.FAULT
    emulator[NODE].clear_fault()
    _enable(drive)


def test_heartbeat_loss_is_a_fault(axis):
    emulator, drive = axis
    _enable(drive)
    emulator[NODE].mute()
    assert _tick_until(drive, lambda: any("heartbeat missing" in f for f in drive.faults()))
    assert drive.faults()[0].startswith("node 5 (arm_joint1): heartbeat missing for")
    emulator[NODE].mute(False)
    assert _tick_until(drive, lambda: drive.faults() == [])


def test_quick_stop_then_enable_again(axis):
    emulator, drive = axis
    _enable(drive)
    assert _tick_until(drive, lambda: drive.feedback().velocity > 15000, 20000)
    drive.quick_stop()
    assert _tick_until(drive, lambda: drive.feedback().state is State.QUICK_STOP_ACTIVE, 20000)
    assert _tick_until(drive, lambda: abs(drive.feedback().velocity) < 50, 20000)
    seen = _enable(drive)
    assert seen[:2] == [State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED]


def test_disable(axis):
    emulator, drive = axis
    _enable(drive)
    assert _tick_until(drive, lambda: drive.feedback().velocity > 5000, 10000)
    drive.disable()
    assert _tick_until(drive, lambda: drive.feedback().state is State.READY_TO_SWITCH_ON, 10000)
    assert _tick_until(drive, lambda: abs(drive.feedback().velocity) < 50, 10000)
    assert not drive.enabled and drive.faults() == []


def test_cyclic_synchronous_position_mode():
    channel = _virtual_channel()
    with DriveEmulator(can.Bus(interface="virtual", channel=channel), [3]) as emulator:
        emulator.start()
        network = canopen.Network(can.Bus(interface="virtual", channel=channel))
        network.NOTIFIER_CYCLE = 0.05
        with network.connect():
            drive = Cia402Drive(network, 3, mode=CYCLIC_SYNC_POSITION)
            drive.configure()
            _enable(drive)
            assert _tick_until(drive, lambda: abs(drive.feedback().position - 5000) < 5, 5000)


def test_configure_without_a_drive_is_a_bus_error_naming_the_node():
    network = canopen.Network(can.Bus(interface="virtual", channel=_virtual_channel()))
    network.NOTIFIER_CYCLE = 0.05
    with network.connect():
        drive = Cia402Drive(network, 9, name="left_wheel")
        with pytest.raises(BusError, match=r"node 9 \(left_wheel\): no boot-up .* 0.2 s"):
            drive.configure(timeout=0.2)


# -- the robot driver ---------------------------------------------------------------------------

# Timeouts generous enough for a loaded 2-core machine (stalls of 0.1-0.2 s were seen).
FAST = dict(heartbeat_period=0.05, heartbeat_timeout=0.5, feedback_period=0.01)


@pytest.fixture
def robot():
    """(emulator, driver): the 11-axis robot on a virtual bus."""
    channel = _virtual_channel()
    config = Cia402RobotConfig(bus=CanBusConfig(channel=channel), **FAST)
    emulator = DriveEmulator(can.Bus(interface="virtual", channel=channel),
                             config.node_ids()).start()
    try:
        with Cia402RobotDriver(config) as driver:
            yield emulator, driver
    finally:
        emulator.shutdown()


def _drive_robot(driver, v, max_ticks=300, until=None):
    fb = None
    for _ in range(max_ticks):
        fb = driver.read()
        driver.write_velocity(v, dt=0.01)
        if until is not None and until(fb):
            return fb
        time.sleep(0.01)
    return fb


def test_robot_driver_enables_moves_and_reads_in_joint_units(robot):
    emulator, driver = robot
    fb = driver.read()
    assert not fb.enabled and fb.faults == [] and fb.timestamp > -math.inf
    driver.enable()
    fb = _drive_robot(driver, np.zeros(NUM_ROBOT_DOFS), until=lambda f: f.enabled)
    assert fb.enabled
    v = np.zeros(NUM_ROBOT_DOFS)
    v[3] = 0.2  # arm_joint1 [rad/s]
    v[0] = 0.1  # forward, the robot faces +x [m/s]
    v[11:13] = 0.004  # each finger [m/s]: the gap opens at 8 mm/s
    fb = _drive_robot(driver, v, until=lambda f: f.position[0] > 0.02 and f.position[3] > 0.05)
    assert fb.position[0] > 0.02 and fb.position[3] > 0.05
    assert fb.velocity[3] == pytest.approx(0.2, abs=1e-3)
    assert fb.velocity[0] == pytest.approx(0.1, abs=1e-3)
    # Straight ahead: no sideways motion, and the yaw is r / track = 0.2 times the wheels'
    # angle difference.  The two wheels report in TPDOs of their own, up to a feedback
    # period apart and more when the machine stalls a thread, and their targets reach them
    # in two frames: 25 ms of skew at 1 rad/s is 5 mrad of yaw (CI saw 1.5 mrad).
    assert abs(fb.position[1]) < 1e-3 and abs(fb.position[2]) < 5e-3
    assert fb.position[11] == fb.position[12] > 0.001
    # The wheels turned at v / r = 1 rad/s each, in counts on the bus.
    wheel = emulator[driver.config.left_wheel_node_id].model.velocity
    assert wheel == pytest.approx(driver.config.wheel_counts_per_rad, rel=1e-2)
    driver.quick_stop()
    fb = _drive_robot(driver, np.zeros(NUM_ROBOT_DOFS),
                      until=lambda f: np.all(np.abs(f.velocity) < 1e-3))
    assert np.all(np.abs(fb.velocity) < 1e-3)


def test_robot_driver_reports_a_faulted_wheel(robot):
    emulator, driver = robot
    emulator[driver.config.right_wheel_node_id].inject_fault(0x7121)
    fb = _drive_robot(driver, np.zeros(NUM_ROBOT_DOFS), until=lambda f: f.faults)
    assert any(f.startswith("node 10 (right_wheel): drive fault: EMCY 0x7121")
               for f in fb.faults), fb.faults
    assert driver.faults() == fb.faults


def test_robot_driver_without_drives_is_a_bus_error():
    config = Cia402RobotConfig(bus=CanBusConfig(channel=_virtual_channel()),
                               startup_timeout=0.1)
    with pytest.raises(BusError, match=r"node 1 \(arm_joint1\): no boot-up"):
        Cia402RobotDriver(config)


def test_hardware_interface_closes_the_loop_through_canopen(robot):
    emulator, driver = robot
    builder = DiagramBuilder()
    hw = builder.AddSystem(HardwareInterface(
        driver, HardwareInterfaceConfig(period=0.01, feedback_timeout=0.5)))
    q_d = np.zeros(16)
    q_d[2] = 0.15  # arm_joint3
    arm = builder.AddSystem(ConstantVectorSource(q_d))
    builder.Connect(arm.get_output_port(), hw.GetInputPort(PORT_ARM_DESIRED_STATE))
    enable = builder.AddSystem(ConstantVectorSource([1.0]))
    builder.Connect(enable.get_output_port(), hw.enable_input)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(1.0)
    simulator.AdvanceTo(1.5)
    context = hw.GetMyContextFromRoot(simulator.get_context())
    status = hw.status_output.Eval(context)
    q = hw.state_output.Eval(context)[:NUM_ROBOT_DOFS]
    print(f"status {status}")
    assert status.mode == "enabled", status
    assert q[ARM_SLICE][2] > 0.1  # on its way to 0.15 rad, through 11 CANopen nodes
    assert np.all(np.abs(np.delete(q[ARM_SLICE], 2)) < 1e-3)


# -- across processes -----------------------------------------------------------------------------

def test_robot_driver_against_an_emulator_process():
    with SocketcandHub() as hub:
        hub.start()
        bus_config = socketcand_config("robot", port=hub.port)
        config = Cia402RobotConfig(bus=bus_config, **FAST)
        ctx = multiprocessing.get_context("spawn")
        stop = ctx.Event()
        child = spawn_on_bus(bus_config, serve_emulator, config.node_ids(), 60.0, stop)
        try:
            deadline = time.monotonic() + 30
            driver = None
            while driver is None:
                try:
                    driver = Cia402RobotDriver(config)
                except BusError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.2)  # the emulator process is still starting
            with driver:
                driver.enable()
                fb = _drive_robot(driver, np.zeros(NUM_ROBOT_DOFS), until=lambda f: f.enabled)
                assert fb.enabled
                v = np.zeros(NUM_ROBOT_DOFS)
                v[10] = -0.3  # arm_joint8
                fb = _drive_robot(driver, v, until=lambda f: f.position[10] < -0.05)
                assert fb.position[10] < -0.05
                assert fb.velocity[10] == pytest.approx(-0.3, abs=1e-3)
                assert fb.faults == []
        finally:
            stop.set()
            child.join(20)
        assert child.exitcode == 0
