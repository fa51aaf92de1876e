"""Tests of drake_skin.station.drivers.interface: limits, the driver registry, HardwareInterface."""

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_skin.errors import ConfigError
from drake_skin.signals import (
    ARM_SLICE,
    FINGER_SLICE,
    NUM_ROBOT_DOFS,
    PORT_ARM_DESIRED_STATE,
    PORT_BASE_TWIST,
    PORT_GRIPPER_COMMAND,
    PORT_ROBOT_STATE,
    ROBOT_JOINTS,
)
from drake_skin.station.drivers import (
    DriverLimits,
    HardwareInterface,
    HardwareInterfaceConfig,
    JointDriver,
    JointFeedback,
    limit_velocity,
    load_driver_class,
)


class MinimalIntegratorDriver(JointDriver):
    """A user's driver in a few lines: joints that integrate the commanded velocity.

    Test knobs: ``stalled`` freezes the feedback timestamp, ``fault`` reports a
    drive fault, ``fail_read`` makes read() raise.
    """

    def __init__(self, clock, q0=None, limits=None, joint_names=None):
        if joint_names is not None:
            self.joint_names = tuple(joint_names)
        super().__init__(limits)
        n = len(self.joint_names)
        self.clock = clock
        self.q = np.zeros(n) if q0 is None else np.array(q0, float)
        self.v = np.zeros(n)
        self.t = clock()
        self.stamp = self.t
        self.enabled = False
        self.stalled = False
        self.fault = ""
        self.fail_read = False
        self.calls: list[str] = []
        self.sent: list[np.ndarray] = []

    def enable(self):
        self.calls.append("enable")
        self.enabled = not self.fault

    def disable(self):
        self.calls.append("disable")
        self.enabled = False

    def quick_stop(self):
        self.calls.append("quick_stop")
        self.v[:] = 0.0

    def _read(self):
        if self.fail_read:
            raise OSError("cable unplugged")
        now = self.clock()
        if self.enabled:
            self.q += self.v * (now - self.t)
        self.t = now
        if not self.stalled:
            self.stamp = now
        return JointFeedback(self.q.copy(), self.v.copy(), timestamp=self.stamp,
                             enabled=self.enabled, faults=[self.fault] if self.fault else [])

    def _send_velocity(self, v):
        self.sent.append(v.copy())
        self.v = v.copy() if self.enabled else np.zeros_like(v)


def _limits(n, q=2.0, v=1.0, a=10.0):
    return DriverLimits(position_lower=[-q] * n, position_upper=[q] * n, velocity=[v] * n,
                        acceleration=[a] * n)


# -- limits ------------------------------------------------------------------------------

def _limit(v, q, v_prev, dt=0.01, lower=-1.0, upper=1.0, v_max=2.0, a_max=100.0):
    n = len(v)
    return limit_velocity(np.array(v, float), np.array(q, float), np.array(v_prev, float), dt,
                          np.full(n, lower), np.full(n, upper), np.full(n, v_max),
                          np.full(n, a_max))


def test_limit_velocity_non_finite_becomes_zero():
    out = _limit([math.nan, math.inf, -math.inf, 0.5], [0, 0, 0, 0], [0, 0, 0, 0], a_max=1e9)
    np.testing.assert_array_equal(out, [0.0, 0.0, 0.0, 0.5])


def test_limit_velocity_clamps_speed_position_and_acceleration():
    # Speed: ±2; position: at the upper limit only motion back; accel: 100 · 0.01 = 1 per tick.
    out = _limit([5.0, -5.0, 1.0, -1.0, 3.0], [0, 0, 1.0, 1.0, 0], [2, -2, 0, 0, 0])
    np.testing.assert_allclose(out, [2.0, -2.0, 0.0, -1.0, 1.0])
    # Near a limit the position bound wins over the deceleration bound.
    out = _limit([2.0], [0.995], [2.0])
    np.testing.assert_allclose(out, [0.5])
    # Non-finite position: no motion.
    np.testing.assert_array_equal(_limit([1.0], [math.nan], [0.0]), [0.0])


finite = st.floats(-1e6, 1e6)


@settings(max_examples=200, deadline=None)
@given(v=st.one_of(finite, st.just(math.nan), st.just(math.inf)), q=st.floats(-1.0, 1.0),
       v_prev=st.floats(-2.0, 2.0), dt=st.floats(1e-4, 0.1))
def test_limit_velocity_result_is_always_safe(v, q, v_prev, dt):
    out = _limit([v], [q], [v_prev], dt=dt)[0]
    assert math.isfinite(out)
    assert abs(out) <= 2.0 + 1e-12
    assert -1.0 - 1e-9 <= q + out * dt <= 1.0 + 1e-9


def test_driver_limits_are_checked_and_load_from_yaml():
    limits = yaml_load_typed(schema=DriverLimits, data="""
        position_lower: [-.inf, -1]
        position_upper: [.inf, 1]
        velocity: [1, 2]
        acceleration: [3, 4]
    """)
    lower, upper, _, _ = limits.arrays(2)
    assert lower[0] == -math.inf and upper[1] == 1.0
    with pytest.raises(ConfigError, match="position_lower: has 2 entries, the driver has 3 joints"):
        limits.arrays(3)
    with pytest.raises(ConfigError, match="lower 1.0 > upper 0.0"):
        DriverLimits([1.0], [0.0], [1.0], [1.0]).arrays(1)
    with pytest.raises(ConfigError, match=r"acceleration\[0\]: must be a finite number >= 0"):
        DriverLimits([0.0], [1.0], [1.0], [math.inf]).arrays(1)
    assert len(DriverLimits().velocity) == NUM_ROBOT_DOFS


def test_a_bad_command_never_reaches_the_driver():
    clock = [0.0]
    driver = MinimalIntegratorDriver(lambda: clock[0], limits=_limits(NUM_ROBOT_DOFS))
    driver.enable()
    driver.read()
    sent = driver.write_velocity(np.full(NUM_ROBOT_DOFS, math.nan), dt=0.01)
    assert np.all(sent == 0.0)
    sent = driver.write_velocity(np.full(NUM_ROBOT_DOFS, 1e9), dt=0.01)
    np.testing.assert_allclose(sent, 0.1)  # 10 rad/s² · 0.01 s
    np.testing.assert_array_equal(driver.sent[-1], sent)
    with pytest.raises(ValueError, match="dt"):
        driver.write_velocity(np.zeros(NUM_ROBOT_DOFS), dt=0.0)
    assert not driver.supports_position
    with pytest.raises(NotImplementedError):
        driver.write_position(np.zeros(NUM_ROBOT_DOFS), dt=0.01)


def test_driver_shutdown_is_idempotent_and_a_context_manager():
    closed = []

    class Closing(MinimalIntegratorDriver):
        def _close(self):
            closed.append(1)

    with Closing(lambda: 0.0) as driver:
        pass
    driver.shutdown()
    assert closed == [1]


# -- the registry --------------------------------------------------------------------------

def test_load_driver_class():
    from drake_skin.station.drivers.cia402 import Cia402RobotDriver

    assert load_driver_class("cia402") is Cia402RobotDriver
    name = "drake_skin.station.drivers.cia402:Cia402RobotDriver"
    assert load_driver_class(name) is Cia402RobotDriver
    assert load_driver_class(f"{__name__}:MinimalIntegratorDriver") is MinimalIntegratorDriver


@pytest.mark.parametrize(("spec", "message"), [
    ("no_colon_here", "expected 'package.module:Class'"),
    ("no_such_module_xyz:Driver", "cannot import module 'no_such_module_xyz'"),
    ("drake_skin.station.drivers.interface:Missing", "has no 'Missing'"),
    ("drake_skin.signals:Mode", "is not a JointDriver subclass"),
])
def test_load_driver_class_errors_name_the_spec(spec, message):
    with pytest.raises(ConfigError, match=message) as info:
        load_driver_class(spec)
    assert f"driver {spec!r}" in str(info.value)


# -- the HardwareInterface -----------------------------------------------------------------

PERIOD = 0.01


class Rig:
    """A HardwareInterface on a MinimalIntegratorDriver, with a clock = simulation time.

    ``extra`` is added to the clock (a test makes ticks late or feedback old with it).
    """

    def __init__(self, *, connect_enable=True, config=None, driver=None, q0=None):
        self.extra = 0.0
        self.simulator = None
        q0 = np.zeros(NUM_ROBOT_DOFS) if q0 is None else q0
        self.driver = driver or MinimalIntegratorDriver(self.clock, q0=q0,
                                                        limits=_limits(NUM_ROBOT_DOFS))
        cfg = config or HardwareInterfaceConfig(period=PERIOD, feedback_timeout=0.05)
        builder = DiagramBuilder()
        self.hw = builder.AddSystem(HardwareInterface(self.driver, cfg, clock=self.clock))
        for port in (PORT_ARM_DESIRED_STATE, PORT_BASE_TWIST, PORT_GRIPPER_COMMAND):
            builder.ExportInput(self.hw.GetInputPort(port), port)
        for port in ("hardware.enable", "hardware.estop", "hardware.skin_ok"):
            builder.ExportInput(self.hw.GetInputPort(port), port)
        builder.ExportOutput(self.hw.state_output, PORT_ROBOT_STATE)
        builder.ExportOutput(self.hw.status_output, "hardware.status")
        self.diagram = builder.Build()
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        self.connect_enable = connect_enable
        self.set(arm=np.concatenate([q0[ARM_SLICE], np.zeros(8)]), twist=[0.0, 0.0],
                 gap=float(np.sum(q0[FINGER_SLICE])), enable=0.0)

    def clock(self):
        t = 0.0 if self.simulator is None else self.simulator.get_context().get_time()
        return t + self.extra

    def set(self, *, arm=None, twist=None, gap=None, enable=None, estop=None, skin_ok=None):
        values = {PORT_ARM_DESIRED_STATE: arm, PORT_BASE_TWIST: twist,
                  PORT_GRIPPER_COMMAND: None if gap is None else [gap],
                  "hardware.enable": None if enable is None or not self.connect_enable
                  else [enable],
                  "hardware.estop": None if estop is None else [estop],
                  "hardware.skin_ok": None if skin_ok is None else [skin_ok]}
        for name, value in values.items():
            if value is not None:
                self.diagram.GetInputPort(name).FixValue(self.context, np.asarray(value, float))

    def run(self, duration):
        self.simulator.AdvanceTo(self.context.get_time() + duration)

    @property
    def status(self):
        return self.diagram.GetOutputPort("hardware.status").Eval(self.context)

    @property
    def measured(self):
        return self.diagram.GetOutputPort(PORT_ROBOT_STATE).Eval(self.context)


def test_ports_are_the_station_ports_plus_hardware_ones():
    hw = HardwareInterface(MinimalIntegratorDriver(lambda: 0.0))
    inputs = {hw.get_input_port(i).get_name(): hw.get_input_port(i).size()
              for i in range(hw.num_input_ports())}
    outputs = {hw.get_output_port(i).get_name() for i in range(hw.num_output_ports())}
    assert inputs == {PORT_ARM_DESIRED_STATE: 16, PORT_BASE_TWIST: 2, PORT_GRIPPER_COMMAND: 1,
                      "hardware.enable": 1, "hardware.estop": 1, "hardware.skin_ok": 1}
    assert outputs == {PORT_ROBOT_STATE, "hardware.status"}
    assert hw.GetOutputPort(PORT_ROBOT_STATE).size() == 2 * NUM_ROBOT_DOFS


def test_nothing_is_commanded_before_enable():
    q0 = np.linspace(0.0, 0.6, NUM_ROBOT_DOFS)
    q0[FINGER_SLICE] = 0.02
    rig = Rig(q0=q0)
    rig.set(arm=np.concatenate([q0[ARM_SLICE] + 0.5, np.ones(8)]), twist=[0.3, 0.1])
    rig.run(0.2)
    assert rig.driver.sent == [] and rig.driver.calls == []
    assert rig.status.mode == "idle" and not rig.status.enabled
    assert rig.status.ticks == 20  # ticks at 0, 0.01, .., 0.19
    np.testing.assert_allclose(rig.measured[:NUM_ROBOT_DOFS], q0)


def test_enable_then_track_arm_base_and_gripper():
    rig = Rig()
    q_d = np.linspace(-0.4, 0.4, 8)
    rig.set(arm=np.concatenate([q_d, np.zeros(8)]), twist=[0.2, 0.0], gap=0.04, enable=1.0)
    rig.run(3.0)
    status = rig.status
    assert status.mode == "enabled" and status.enabled and status.reasons == ()
    assert rig.driver.calls == ["enable"]
    q = rig.measured[:NUM_ROBOT_DOFS]
    np.testing.assert_allclose(q[ARM_SLICE], q_d, atol=1e-3)
    np.testing.assert_allclose(q[FINGER_SLICE], [0.02, 0.02], atol=1e-3)
    assert 0.45 < q[0] < 0.6 and abs(q[1]) < 1e-9  # 0.2 m/s for ~2.9 s (accel ramp)
    assert status.overruns == 0


def test_releasing_enable_disables_and_stops_commanding():
    rig = Rig()
    rig.set(enable=1.0)
    rig.run(0.1)
    rig.set(enable=0.0)
    rig.run(0.05)
    n_sent = len(rig.driver.sent)
    rig.run(0.1)
    assert rig.status.mode == "disabled"
    assert rig.driver.calls == ["enable", "disable"]
    assert len(rig.driver.sent) == n_sent


def _trip_and_check(rig, reason_part, *, quick_stop=True):
    status = rig.status
    assert status.mode == "tripped" and not status.enabled
    assert any(reason_part in r for r in status.reasons), status.reasons
    assert ("quick_stop" in rig.driver.calls) == quick_stop


def test_estop_trips_latches_and_needs_release_and_reenable():
    rig = Rig()
    rig.set(arm=np.concatenate([np.full(8, 1.0), np.zeros(8)]), enable=1.0)
    rig.run(0.2)
    rig.set(estop=1.0)
    rig.run(0.3)
    _trip_and_check(rig, "e-stop")
    # After the trip every command written is a (limited) stop: it ramps down to zero.
    assert np.all(rig.driver.sent[-1] == 0.0)
    q_stopped = rig.measured[:NUM_ROBOT_DOFS].copy()
    rig.set(estop=0.0)
    rig.run(0.2)
    assert rig.status.mode == "tripped"  # latched: the e-stop is gone, enable still high
    np.testing.assert_allclose(rig.measured[:NUM_ROBOT_DOFS], q_stopped)
    rig.set(enable=0.0)
    rig.run(0.05)
    rig.set(enable=1.0)
    rig.run(0.1)
    assert rig.status.mode == "enabled" and rig.status.reasons == ()


def test_enable_is_refused_while_a_cause_is_active():
    rig = Rig()
    rig.set(estop=1.0, enable=1.0)
    rig.run(0.1)
    assert rig.status.mode == "tripped"
    assert rig.driver.calls == [] and rig.driver.sent == []


def test_feedback_timeout_trips():
    rig = Rig()
    rig.set(enable=1.0)
    rig.run(0.1)
    rig.driver.stalled = True
    rig.run(0.2)
    _trip_and_check(rig, "no joint feedback for")


def test_drive_fault_trips_with_its_reason():
    rig = Rig()
    rig.set(enable=1.0)
    rig.run(0.1)
    rig.driver.fault = "node 4 (arm_joint4): drive fault: EMCY 0x4310"
    rig.run(0.05)
    _trip_and_check(rig, "drive fault: node 4 (arm_joint4)")
    assert rig.status.faults == ("node 4 (arm_joint4): drive fault: EMCY 0x4310",)


def test_skin_stale_trips():
    rig = Rig()
    rig.set(enable=1.0, skin_ok=1.0)
    rig.run(0.1)
    assert rig.status.mode == "enabled"
    rig.set(skin_ok=0.0)
    rig.run(0.05)
    _trip_and_check(rig, "skin stale")


def test_driver_read_failure_trips_without_crashing_the_diagram():
    rig = Rig()
    rig.set(enable=1.0)
    rig.run(0.1)
    rig.driver.fail_read = True
    rig.run(0.05)
    _trip_and_check(rig, "driver read failed: OSError: cable unplugged")


def test_drives_that_do_not_enable_trip_after_the_timeout():
    rig = Rig(config=HardwareInterfaceConfig(period=PERIOD, enable_timeout=0.1))
    rig.driver.fault = "node 2: drive fault"  # enable() will not enable it
    rig.set(enable=1.0)
    rig.run(0.05)
    assert rig.status.mode == "enabling"  # a drive fault may be reset by the enable
    rig.run(0.2)
    _trip_and_check(rig, "not in operation 0.1 s after enable")


def test_late_ticks_are_counted():
    rig = Rig()
    rig.set(enable=1.0)
    rig.run(0.1)
    assert rig.status.overruns == 0
    rig.extra += 0.03  # the next tick comes 4 periods after the last one
    rig.run(0.05)
    status = rig.status
    assert status.overruns == 1
    assert status.max_tick_interval == pytest.approx(0.04)


def test_enable_on_start_without_enable_port():
    rig = Rig(connect_enable=False,
              config=HardwareInterfaceConfig(period=PERIOD, enable_on_start=True))
    rig.run(0.05)
    assert rig.status.mode == "enabled"
    rig2 = Rig(connect_enable=False)
    rig2.run(0.05)
    assert rig2.status.mode == "idle"


def test_non_finite_command_becomes_zero_velocity():
    rig = Rig()
    rig.set(arm=np.full(16, math.nan), twist=[math.nan, 0.0], enable=1.0)
    rig.run(0.2)
    assert rig.status.mode == "enabled"
    sent = np.array(rig.driver.sent)
    assert np.all(np.isfinite(sent))
    np.testing.assert_array_equal(sent[:, ARM_SLICE], 0.0)


def test_driver_in_its_own_joint_order():
    names = list(reversed(ROBOT_JOINTS)) + ["extra_joint"]
    clock = [0.0]
    driver = MinimalIntegratorDriver(lambda: clock[0], joint_names=names,
                                     q0=np.arange(len(names), dtype=float),
                                     limits=_limits(len(names), q=100.0))
    hw = HardwareInterface(driver)
    context = hw.CreateDefaultContext()
    hw.ExecuteInitializationEvents(context)
    q = hw.state_output.Eval(context)[:NUM_ROBOT_DOFS]
    np.testing.assert_array_equal(q, np.arange(NUM_ROBOT_DOFS, dtype=float)[::-1] + 0.0)


def test_driver_missing_robot_joints_is_a_config_error():
    driver = MinimalIntegratorDriver(lambda: 0.0, joint_names=["a", "b"], limits=_limits(2))
    with pytest.raises(ConfigError, match=r"does not drive robot joints \['base_x'"):
        HardwareInterface(driver)


def test_bad_interface_config_is_a_config_error():
    with pytest.raises(ConfigError, match="period: must be a finite number > 0"):
        HardwareInterface(MinimalIntegratorDriver(lambda: 0.0),
                          HardwareInterfaceConfig(period=0.0))


def test_real_time_run_measures_tick_intervals():
    driver = MinimalIntegratorDriver(time.monotonic, limits=_limits(NUM_ROBOT_DOFS))
    builder = DiagramBuilder()
    hw = builder.AddSystem(HardwareInterface(
        driver, HardwareInterfaceConfig(period=PERIOD, feedback_timeout=1.0)))
    enable = builder.AddSystem(ConstantVectorSource([1.0]))
    builder.Connect(enable.get_output_port(), hw.enable_input)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(1.0)
    start = time.monotonic()
    simulator.AdvanceTo(0.3)
    elapsed = time.monotonic() - start
    status = hw.status_output.Eval(hw.GetMyContextFromRoot(simulator.get_context()))
    print(f"30 ticks in {elapsed:.3f} s; overruns {status.overruns}, "
          f"longest interval {status.max_tick_interval * 1e3:.1f} ms")
    assert status.mode == "enabled" and status.ticks == 30
    assert 0 < status.max_tick_interval < 5.0
    assert 0 <= status.overruns <= 30
