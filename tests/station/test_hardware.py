"""The hardware station: its ports, a user's driver under the real controller, the watchdogs.

A second, minimal driver (:class:`MyDriver`, pure Python: each joint integrates
its command) is named in the scenario by ``"<this module>:MyDriver"`` and runs
behind the hardware station, driven by the real controller
(``build_controller``).  Skin frames come over a real python-can bus: another
``Bus`` on the same channel of a socketcand hub on loopback (or of a
``virtual`` bus, for the error-passive frame that socketcand cannot carry).

Runs are in real time and bounded by sim time.  Stop times are measured with
``time.monotonic()`` and asserted against generous bounds (the numbers seen
are in the docstrings); nothing asserts a tight timing.
"""

import dataclasses
import itertools
import math
import time

import can
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_skin.bus.config import CanBusConfig, socketcand_config
from drake_skin.bus.sources import BusStatus
from drake_skin.errors import ConfigError
from drake_skin.run.hardware import build_hardware_diagram
from drake_skin.scenario import load_layout, load_scenario
from drake_skin.signals import ARM_SLICE, PORT_HARDWARE_SKIN_STATUS, ROBOT_JOINTS, SIM_PREFIX
from drake_skin.skin.frames import VOLTS_PER_LSB, SkinFrameCodec, Status
from drake_skin.skin.protocol import SkinTransmitter
from drake_skin.skin.segments import bilinear
from drake_skin.station.build import build_station, initial_robot_positions
from drake_skin.station.drivers import DriverLimits, JointDriver, JointFeedback, load_driver_class
from drake_skin.station.emulator import CAN_ERR_BUSOFF, FaultInjectingHub
from drake_skin.station.hardware import (
    PORT_HARDWARE_SKIN_OK,
    HardwareStation,
    SkinWatchdog,
    SkinWatchdogConfig,
    make_driver,
)

_channels = itertools.count()
PUSHED_SEGMENT = 24  # on the upper arm, as in the Push scenario


class MyDriver(JointDriver):
    """A user's driver in a few lines: a kinematic robot, joints in its own order.

    Every joint integrates the last command it was sent (wall time); a quick stop
    or a fault stops it.  Test hooks: :meth:`fault` (a drive fault), :meth:`freeze`
    (feedback stops: its timestamp no longer advances).  Every call is logged with
    its ``time.monotonic()``.
    """

    joint_names = tuple(reversed(ROBOT_JOINTS))  # the interface maps by name

    def __init__(self, *, scenario=None, label: str = "my robot"):
        order = [ROBOT_JOINTS.index(n) for n in self.joint_names]
        d = DriverLimits()
        super().__init__(DriverLimits(*(list(np.asarray(getattr(d, f.name))[order])
                                        for f in dataclasses.fields(DriverLimits))))
        self.label = label
        q0 = initial_robot_positions(scenario) if scenario is not None else np.zeros(13)
        self._q = np.asarray(q0, float)[order]
        self._v = np.zeros(len(order))
        self._stamp = time.monotonic()
        self._enabled = False
        self._faults: list[str] = []
        self._frozen = False
        self.sent: list[tuple[float, np.ndarray]] = []
        self.calls: list[tuple[float, str]] = []

    def fault(self, text: str) -> None:
        self._faults = [f"{self.label}: {text}"]
        self._enabled = False
        self._v[:] = 0.0

    def freeze(self) -> None:
        self._frozen = True

    def enable(self) -> None:
        self.calls.append((time.monotonic(), "enable"))
        self._faults = []
        self._enabled = True

    def disable(self) -> None:
        self.calls.append((time.monotonic(), "disable"))
        self._enabled = False
        self._v[:] = 0.0

    def quick_stop(self) -> None:
        self.calls.append((time.monotonic(), "quick_stop"))
        self._enabled = False
        self._v[:] = 0.0

    def _read(self) -> JointFeedback:
        now = time.monotonic()
        if not self._frozen:
            self._q = self._q + self._v * (now - self._stamp)
            self._stamp = now
        return JointFeedback(self._q.copy(), self._v.copy(), timestamp=self._stamp,
                             enabled=self._enabled, faults=list(self._faults))

    def _send_velocity(self, v: np.ndarray) -> None:
        self.sent.append((time.monotonic(), v.copy()))
        if self._enabled:
            self._v = v.copy()

    def _close(self) -> None:
        self.calls.append((time.monotonic(), "close"))


class SkinFeeder:
    """The skin's side of a bus: keep-alives of every segment, presses at 100 Hz.

    Its clock is the wall clock, as a real skin's (the diagram may run slower than
    real time on a loaded machine; the watchdogs judge wall time).  A press's
    pressure code moves by one LSB from frame to frame, as a real ADC's noise
    does (identical codes for longer than the mapper's stuck_timeout are STUCK).
    """

    def __init__(self, bus: can.BusABC, layout):
        self.bus = bus
        self.layout = layout
        self.codec = SkinFrameCodec(can_ids=layout.can_ids)
        self.transmitter = SkinTransmitter(layout.num_segments)
        self.center = bilinear(layout.voltages, 0.5, 0.5)
        self.sent = 0
        self._t0 = time.monotonic()

    def send(self, pressures: dict[int, float] | None = None) -> None:
        """The frames due now with ``pressures`` {segment id: N} pressed."""
        t = time.monotonic() - self._t0
        n = self.layout.num_segments
        p = np.zeros(n)
        for segment_id, value in (pressures or {}).items():
            p[self.layout.index_of_id(segment_id)] = value
        idx = self.transmitter.step(t, p > 0)
        if not len(idx):
            return
        up = (self.layout.tare[idx] + p[idx] / self.layout.k_press[idx]
              + VOLTS_PER_LSB * (self.transmitter.counter[idx] % 2))
        status = np.where(self.transmitter.idle[idx], int(Status.IDLE), 0)
        for msg in self.codec.encode_batch(
                self.layout.can_ids[idx], self.center[idx, 0], self.center[idx, 1],
                np.clip(up, 0.0, 5.0), self.transmitter.counter[idx], status, t):
            self.bus.send(msg)
            self.sent += 1


@pytest.fixture(scope="module")
def hub():
    with FaultInjectingHub() as hub:
        hub.start()
        yield hub


def _scenario(skin_bus: CanBusConfig, **interface):
    # hardware_push: the control loop at 5 ms, so that it keeps up in real time.
    scenario = load_scenario("hardware_push", overrides=f"""{{
        hardware: {{driver: "{__name__}:MyDriver", driver_kwargs: {{label: "my robot"}},
                   skin_watchdog: {{segment_timeout: 0.3}},
                   interface: {{period: 0.01, feedback_timeout: 0.3}}}}}}""")
    scenario.hardware.skin_bus = skin_bus
    for name, value in interface.items():
        setattr(scenario.hardware.interface, name, value)
    return scenario


def _ports(system) -> set[str]:
    return ({system.get_input_port(i).get_name() for i in range(system.num_input_ports())}
            | {system.get_output_port(i).get_name() for i in range(system.num_output_ports())})


def test_hardware_ports_are_the_sim_ports_without_sim_ones_plus_the_extras(hub):
    scenario = _scenario(socketcand_config(f"skin{next(_channels)}", port=hub.port))
    sim = _ports(build_station(scenario))
    with build_station(scenario, hardware=True) as station:
        assert isinstance(station, HardwareStation)
        assert isinstance(station.driver, MyDriver) and station.driver.label == "my robot"
        hardware = _ports(station)
    extras = {name for name in hardware if name.startswith("hardware.")}
    assert extras == {"hardware.enable", "hardware.estop", "hardware.status",
                      PORT_HARDWARE_SKIN_OK, PORT_HARDWARE_SKIN_STATUS}
    assert hardware == {n for n in sim if not n.startswith(SIM_PREFIX)} | extras | {
        "skin.bus_status"}
    assert station.driver.calls[-1][1] == "close"  # shutdown released the driver


def test_driver_spec_and_arguments_are_checked(hub):
    scenario = _scenario(socketcand_config("unused", port=hub.port))
    assert load_driver_class(f"{__name__}:MyDriver") is MyDriver
    scenario.hardware.driver_kwargs = {"colour": "red"}
    with pytest.raises(ConfigError, match=r"driver_kwargs: .*MyDriver does not take "
                                          r"\['colour', 'scenario'\]"):
        make_driver(scenario.hardware, scenario)
    scenario.hardware.driver = "no_such_module:Driver"
    with pytest.raises(ConfigError, match="cannot import module 'no_such_module'"):
        make_driver(scenario.hardware, scenario)


# -- the skin watchdog on its own (deterministic: its clock is sim time) --------------------

def test_skin_watchdog_stale_segments_and_bus_states():
    layout = load_layout(load_scenario())
    ids = layout.can_ids
    holder = {}
    dog = SkinWatchdog(ids, SkinWatchdogConfig(segment_timeout=0.25, max_stale_segments=1),
                       period=0.01, clock=lambda: holder["context"].get_time())
    simulator = Simulator(dog)
    context = simulator.get_mutable_context()
    holder["context"] = context
    frames_port = dog.frames_input.FixValue(context, [])
    dog.bus_status_input.FixValue(context, BusStatus())
    codec = SkinFrameCodec(can_ids=ids)
    sent = dict.fromkeys(ids.tolist(), 0)

    def run_until(t_end, can_ids, extra=()):
        """Each tick until ``t_end``, a keep-alive from each of ``can_ids`` (its counter
        advanced) and ``extra``."""
        while context.get_time() < t_end - 1e-9:
            frames = []
            for i in can_ids:
                frames.append(codec.encode(i, 2.5, 2.5, 0.0, sent[int(i)] % 16, Status.IDLE))
                sent[int(i)] += 1
            frames_port.GetMutableData().set_value(frames + list(extra))
            simulator.AdvanceTo(round(context.get_time() + 0.01, 9))

    def status():
        return dog.status_output.Eval(context)

    run_until(0.05, [])
    assert not status().ok and "no skin frame yet" in status().reasons[0]
    run_until(0.1, ids)
    assert status().ok and status().stale_segments == ()
    run_until(0.5, ids[1:])  # segment 1 goes silent
    assert status().ok and status().stale_segments == (int(ids[0]),)  # one may be stale
    run_until(0.9, ids[2:])  # and segment 2
    s = status()
    assert not s.ok and s.trips == 1 and s.stale_segments == tuple(int(i) for i in ids[:2])
    assert "2 of 45 segments (CAN ids 0x101, 0x102)" in s.reasons[0]
    # Frames that are not skin frames do not count: error frames, unknown ids, wrong
    # length, a float id.
    junk = [can.Message(arbitration_id=0x7FF, data=bytes(8)),
            can.Message(arbitration_id=int(ids[0]), data=bytes(7)),
            can.Message(arbitration_id=int(ids[1]), is_error_frame=True, data=bytes(8)),
            can.Message(arbitration_id=float(ids[1]), is_extended_id=False, data=bytes(8))]
    run_until(1.0, ids[2:], junk)
    assert not status().ok and status().unusable_segments == ()
    run_until(1.1, ids)
    assert status().ok
    dog.bus_status_input.FixValue(context, BusStatus(state=can.BusState.PASSIVE,
                                                     last_error="error frame 0x4"))
    run_until(1.2, ids)
    assert status().reasons == ("skin bus error passive (error frame 0x4)",)
    dog.bus_status_input.FixValue(context, BusStatus(state=can.BusState.ERROR))
    run_until(1.3, ids)
    assert status().reasons == ("skin bus off",) and status().bus_state == "ERROR"
    assert dog.skin_ok_output.Eval(context)[0] == 0.0


class _KeepAlives:
    """Every segment's keep-alives by the transmit rule, on sim time, over a bus.

    ``send(t, modes)``: the frames due at ``t``; a segment's mode is "ok", "fault"
    (the fault bit), "range" (u_x code 5000) or "stuck" (its last frame again)."""

    def __init__(self, bus: can.BusABC, layout):
        self.bus, self.layout = bus, layout
        self.codec = SkinFrameCodec(can_ids=layout.can_ids)
        self.transmitter = SkinTransmitter(layout.num_segments)
        self.center = bilinear(layout.voltages, 0.5, 0.5)
        self.last: dict[int, can.Message] = {}

    def send(self, t: float, modes: dict[int, str] | None = None) -> None:
        for i in self.transmitter.step(t, np.zeros(self.layout.num_segments, bool)):
            mode = (modes or {}).get(int(i), "ok")
            if mode == "stuck" and i in self.last:
                msg = self.last[i]
            else:
                status = Status.IDLE | (Status.FAULT if mode == "fault" else 0)
                msg = self.codec.encode(self.layout.can_ids[i], *self.center[i], 0.0,
                                        self.transmitter.counter[i], status, t)
                if mode == "range":
                    msg.data[0:2] = (5000).to_bytes(2, "little")
            self.last[i] = msg
            self.bus.send(msg)


def _watchdog_on_a_virtual_bus(config: SkinWatchdogConfig):
    """A BusFrameSource on a python-can ``virtual`` channel feeding a SkinWatchdog whose
    clock is sim time, and a second bus on the channel: (simulator, watchdog, bus)."""
    from pydrake.systems.framework import DiagramBuilder

    from drake_skin.bus.sources import BusFrameSource

    channel = f"hw_virtual_{next(_channels)}"
    holder = {}
    builder = DiagramBuilder()
    source = builder.AddSystem(BusFrameSource(CanBusConfig(interface="virtual", channel=channel),
                                              period=0.01))
    dog = builder.AddSystem(SkinWatchdog(load_layout(load_scenario()).can_ids, config,
                                         period=0.01, clock=lambda: holder["context"].get_time()))
    builder.Connect(source.frames_output, dog.frames_input)
    builder.Connect(source.bus_status_output, dog.bus_status_input)
    simulator = Simulator(builder.Build())
    holder["context"] = simulator.get_mutable_context()
    return simulator, dog, source, can.Bus(interface="virtual", channel=channel)


def _run_skin(simulator, skin: _KeepAlives, t_end: float, modes=None) -> list:
    """Ticks of 10 ms until ``t_end``: the frames due, then the tick; the watchdog's
    status after each tick."""
    context = simulator.get_mutable_context()
    dog = skin.dog
    out = []
    while context.get_time() < t_end - 1e-9:
        t = round(context.get_time(), 9)
        skin.send(t, modes)
        simulator.AdvanceTo(round(t + 0.01, 9))
        out.append(dog.status_output.Eval(dog.GetMyContextFromRoot(context)))
    return out


def test_skin_watchdog_on_a_virtual_bus_keeps_an_idle_skin_healthy():
    """Nobody touches the robot: every segment sends keep-alives with zero pressure (the
    same data each time, the counter running): the skin stays ok."""
    simulator, dog, source, bus = _watchdog_on_a_virtual_bus(SkinWatchdogConfig())
    try:
        skin = _KeepAlives(bus, load_layout(load_scenario()))
        skin.dog = dog
        statuses = _run_skin(simulator, skin, 1.5)
        assert all(s.ok for s in statuses) and statuses[-1].trips == 0
        assert statuses[-1].frames == 45 * 15  # power-up, then every 100 ms
        assert statuses[-1].unusable_segments == statuses[-1].stale_segments == ()
    finally:
        bus.shutdown()
        source.shutdown()


def test_skin_watchdog_on_a_virtual_bus_trips_when_no_segment_is_usable():
    """The skin keeps talking, but no segment delivers a usable reading: at 0.5 s 30
    segments start sending the fault bit, 10 out-of-range codes, and 5 repeat their last
    frame (stuck).  The watchdog trips once the last usable keep-alives (0.4 s) are
    older than segment_timeout (0.25 s), and says why."""
    simulator, dog, source, bus = _watchdog_on_a_virtual_bus(SkinWatchdogConfig())
    try:
        layout = load_layout(load_scenario())
        skin = _KeepAlives(bus, layout)
        skin.dog = dog
        assert all(s.ok for s in _run_skin(simulator, skin, 0.5))
        modes = {i: "fault" if i < 30 else "range" if i < 40 else "stuck" for i in range(45)}
        statuses = _run_skin(simulator, skin, 1.0, modes)
        assert all(s.ok for s in statuses[:15]) and not any(s.ok for s in statuses[17:])
        s = statuses[-1]
        assert s.trips == 1 and s.stale_segments == ()
        assert s.unusable_segments == tuple(int(i) for i in layout.can_ids)
        assert s.reasons == (
            "usable skin readings from 0 of 45 segments: 45 heard but unusable for > 0.25 s "
            "(SENSOR_FAULT on 30, OUT_OF_RANGE on 10, STUCK on 5; CAN ids 0x101, 0x102, "
            "0x103, 0x104, 0x105, 0x106, …); at most 0 may be unusable",)
        assert dog.skin_ok_output.Eval(dog.GetMyContextFromRoot(
            simulator.get_context()))[0] == 0.0
    finally:
        bus.shutdown()
        source.shutdown()


def test_skin_watchdog_tolerates_max_unusable_segments():
    simulator, dog, source, bus = _watchdog_on_a_virtual_bus(
        SkinWatchdogConfig(max_unusable_segments=2))
    try:
        skin = _KeepAlives(bus, load_layout(load_scenario()))
        skin.dog = dog
        statuses = _run_skin(simulator, skin, 1.0, {3: "fault", 7: "stuck"})
        assert all(s.ok for s in statuses[1:]) and statuses[-1].unusable_segments == (
            0x104, 0x108)
        statuses = _run_skin(simulator, skin, 2.0, {3: "fault", 7: "stuck", 9: "range"})
        assert not statuses[-1].ok
        assert "usable skin readings from 42 of 45 segments: 3 heard but unusable" in \
            statuses[-1].reasons[0]
        assert "(SENSOR_FAULT on 1, STUCK on 1, OUT_OF_RANGE on 1; CAN ids 0x104, 0x108, " \
            "0x10A)" in statuses[-1].reasons[0]
    finally:
        bus.shutdown()
        source.shutdown()


def test_skin_watchdog_config_is_checked():
    for name, value in (("max_unusable_segments", -1), ("max_unusable_segments", 1.5),
                        ("segment_timeout", math.nan)):
        config = dataclasses.replace(SkinWatchdogConfig(), **{name: value})
        with pytest.raises(ConfigError, match=f"hardware.skin_watchdog: {name}: must be"):
            config.check()


# -- the user's driver under the real controller, frames on a real bus -----------------------

class Rig:
    """The hardware diagram with MyDriver, a skin feeder on the bus, run in real time."""

    def __init__(self, scenario, feeder_bus: can.BusABC):
        self.built = build_hardware_diagram(scenario)
        self.driver: MyDriver = self.built.station.driver
        self.feeder = SkinFeeder(feeder_bus, load_layout(scenario))
        self.simulator = Simulator(self.built.diagram)
        self.simulator.set_target_realtime_rate(scenario.hardware.realtime_rate)
        self.context = self.simulator.get_mutable_context()
        self.inputs = {name: self.built.diagram.GetInputPort(name).FixValue(self.context, [0.0])
                       for name in ("hardware.enable", "hardware.estop")}
        self.skin_on = True
        self.pressures: dict[int, float] = {}
        self.simulator.Initialize()

    def set(self, name: str, value: float) -> None:
        self.built.diagram.GetInputPort(name).FixValue(self.context, [value])

    def run_until(self, t_end: float, until=None, dt: float = 0.01) -> bool:
        t = self.context.get_time()
        while t < t_end - 1e-9:
            if self.skin_on:
                self.feeder.send(self.pressures)
            t = min(t_end, t + dt)
            self.simulator.AdvanceTo(t)
            if until is not None and until():
                return True
        return False

    def status(self):
        return self.built.diagram.GetOutputPort("hardware.status").Eval(self.context)

    def close(self) -> None:
        self.built.shutdown()


@pytest.fixture
def rig(hub):
    channel = f"skin{next(_channels)}"
    scenario = _scenario(socketcand_config(channel, port=hub.port))
    with can.Bus(interface="socketcand", channel=channel, host="127.0.0.1",
                 port=hub.port) as feeder_bus:
        rig = Rig(scenario, feeder_bus)
        rig.channel = channel
        try:
            yield rig
        finally:
            rig.close()


def _pushed_and_moving(rig) -> float:
    """Runs 0.3 s idle (not enabled), enables, presses; returns the wall time of the check."""
    rig.run_until(0.3)
    assert rig.driver.sent == [] and rig.driver.calls == []  # nothing before enable
    assert rig.status().mode == "idle"
    rig.set("hardware.enable", 1.0)
    rig.pressures = {PUSHED_SEGMENT: 8.0}
    assert rig.run_until(2.0, until=lambda: rig.status().mode == "enabled")
    assert [name for _, name in rig.driver.calls] == ["enable"]
    # The press reaches the controller (after the mode manager's hold-back) and the arm
    # evades: nonzero arm velocities go out.
    assert rig.run_until(2.5, until=lambda: rig.driver.sent and np.abs(
        _arm(rig.driver.sent[-1][1])).max() > 0.02), "no motion commanded"
    rig.run_until(rig.context.get_time() + 0.1)
    return time.monotonic()


def _arm(v_driver: np.ndarray) -> np.ndarray:
    """The arm joints of a command in MyDriver's (reversed) order, ROBOT_JOINTS order."""
    return v_driver[::-1][ARM_SLICE]


def _stop_times(driver: MyDriver, t_inject: float) -> tuple[float, float]:
    """(to the quick stop, to the first all-zero command after which all are zero) [s]."""
    quick = [t for t, name in driver.calls if name == "quick_stop" and t >= t_inject]
    after = [(t, v) for t, v in driver.sent if t >= t_inject]
    assert quick and after, "not stopped"
    nonzero = [t for t, v in after if np.any(v != 0.0)]
    zero_from = min(t for t, v in after if not nonzero or t > nonzero[-1])
    return quick[0] - t_inject, zero_from - t_inject


def _inject_and_trip(rig, inject) -> tuple[float, float]:
    """Injects a cause, runs until the trip and the deceleration ramp; the stop times."""
    t_inject = time.monotonic()
    inject(rig)
    assert rig.run_until(rig.context.get_time() + 3.0,
                         until=lambda: rig.status().mode == "tripped"), rig.status()
    rig.run_until(rig.context.get_time() + 1.0)  # the deceleration ramp
    return _stop_times(rig.driver, t_inject)


INJECTIONS = {
    # cause: (inject(rig), expected reason, bound on the time to the quick stop [s])
    "skin frames stop": (lambda rig: setattr(rig, "skin_on", False), "skin stale", 0.3 + 0.5),
    "drive fault": (lambda rig: rig.driver.fault("node 3: overcurrent"),
                    "drive fault: my robot: node 3: overcurrent", 0.5),
    "bus off": (lambda rig: rig.hub.inject_error_frame(rig.channel, CAN_ERR_BUSOFF),
                "skin stale", 0.5),
    "e-stop": (lambda rig: rig.set("hardware.estop", 1.0), "e-stop (hardware.estop)", 0.5),
    "no feedback": (lambda rig: rig.driver.freeze(), "no joint feedback for", 0.3 + 0.5),
}


@pytest.mark.parametrize("cause", list(INJECTIONS))
def test_each_watchdog_stops_the_robot(rig, hub, cause):
    """Measured (2 cores, load 3-6 from other jobs): quick stop 0.002-0.04 s after a drive
    fault or the e-stop, 0.01-0.07 s after the bus-off error frame (the hub serves it
    within its 50 ms poll), 0.20-0.27 s after the skin falls silent (timeout 0.3 s less
    the time since the last keep-alive), 0.30 s after the feedback freezes (timeout
    0.3 s); all commands zero 0.1-0.4 s later (the limits' deceleration ramp)."""
    inject, reason, bound = INJECTIONS[cause]
    rig.hub = hub
    _pushed_and_moving(rig)
    to_quick_stop, to_zero = _inject_and_trip(rig, inject)
    status = rig.status()
    assert status.mode == "tripped" and any(r.startswith(reason) for r in status.reasons), \
        status.reasons
    print(f"{cause}: quick stop after {to_quick_stop:.3f} s, zero commands after "
          f"{to_zero:.3f} s; overruns {status.overruns}/{status.ticks}, real-time rate "
          f"{rig.simulator.get_actual_realtime_rate():.2f}")
    assert to_quick_stop < bound
    assert to_zero < bound + 1.0
    if cause == "bus off":
        skin = rig.built.diagram.GetOutputPort(PORT_HARDWARE_SKIN_STATUS).Eval(rig.context)
        assert skin.bus_state == "ERROR" and skin.reasons[0].startswith("skin bus off")
    # The trip latches: enable stays on, the cause may be gone, still nothing moves.
    assert np.all(rig.driver.sent[-1][1] == 0.0)


def test_error_passive_on_any_python_can_bus():
    """The skin on python-can's ``virtual`` interface: an error-passive error frame."""
    channel = f"hw_virtual_{next(_channels)}"
    scenario = _scenario(CanBusConfig(interface="virtual", channel=channel))
    with can.Bus(interface="virtual", channel=channel) as feeder_bus:
        rig = Rig(scenario, feeder_bus)
        try:
            _pushed_and_moving(rig)
            # SocketCAN's controller-problem error frame: data[1] = TX error passive.
            to_quick_stop, to_zero = _inject_and_trip(rig, lambda rig: feeder_bus.send(
                can.Message(arbitration_id=0x004, is_error_frame=True,
                            data=[0, 0x20, 0, 0, 0, 0, 0, 0])))
            skin = rig.built.diagram.GetOutputPort(PORT_HARDWARE_SKIN_STATUS).Eval(rig.context)
            assert skin.bus_state == "PASSIVE"
            assert skin.reasons[0].startswith("skin bus error passive")
            print(f"error passive: quick stop after {to_quick_stop:.3f} s, zero commands "
                  f"after {to_zero:.3f} s")
            assert to_quick_stop < 0.5 and to_zero < 1.5
        finally:
            rig.close()


def test_enable_on_start_waits_for_the_skin(hub):
    """Without the enable input, enable_on_start enables once every watchdog is clear."""
    channel = f"skin{next(_channels)}"
    scenario = _scenario(socketcand_config(channel, port=hub.port), enable_on_start=True)
    with can.Bus(interface="socketcand", channel=channel, host="127.0.0.1",
                 port=hub.port) as feeder_bus:
        built = build_hardware_diagram(scenario)
        try:
            simulator = Simulator(built.diagram)
            simulator.set_target_realtime_rate(1.0)
            context = simulator.get_mutable_context()
            status = built.diagram.GetOutputPort("hardware.status")
            simulator.AdvanceTo(0.3)  # no skin yet: not enabled, and not tripped either
            assert status.Eval(context).mode == "idle"
            assert built.station.driver.calls == []
            feeder = SkinFeeder(feeder_bus, load_layout(scenario))
            t = 0.3
            while status.Eval(context).mode != "enabled" and t < 2.0:
                feeder.send()
                t += 0.01
                simulator.AdvanceTo(t)
            assert status.Eval(context).mode == "enabled"
            summary = built.summary(context)
            assert summary["skin"]["ok"] and summary["ticks"] > 0
            assert summary["overruns"] <= summary["ticks"]
            assert math.isfinite(summary["max_tick_interval_s"])
        finally:
            built.shutdown()
