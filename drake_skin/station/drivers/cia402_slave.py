"""The drive emulator side of :mod:`drake_skin.station.drivers.cia402`: CiA 402 slaves.

Each :class:`Cia402SlaveAxis` is a ``canopen.LocalNode`` with the same built-in
object dictionary as the master (``make_object_dictionary``).  python-canopen
answers the SDOs, follows the NMT commands and produces the heartbeat; this
module adds what a drive does: the CiA 402 state machine driven by the
controlword (from the RPDO or an SDO write), an axis model behind it, the
statusword and actual values in the object dictionary, TPDOs on their event
timer while OPERATIONAL, EMCY on a fault, and boot-up after an NMT reset.

Test hooks: :meth:`Cia402SlaveAxis.inject_fault` and
:meth:`Cia402SlaveAxis.mute` (a node that goes silent: no heartbeat, no TPDO).

:class:`DriveEmulator` runs several axes on one bus and steps them at a fixed
period in a thread (:meth:`~DriveEmulator.start`) or in the calling thread
(:meth:`~DriveEmulator.run`, for an emulator process).  A Drake plant can be
put behind the axes by replacing their :class:`AxisModel` (the lead's plant
emulator does), or by setting ``axis.model.position``/``velocity`` each step.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections.abc import Callable, Iterable

import can
import canopen

from drake_skin.station.drivers.cia402 import (
    CONTROLWORD,
    CW_FAULT_RESET,
    CYCLIC_SYNC_POSITION,
    ERROR_CODE,
    ERROR_REGISTER,
    MODES_OF_OPERATION,
    MODES_OF_OPERATION_DISPLAY,
    POSITION_ACTUAL,
    STATUS_BITS,
    STATUS_REMOTE,
    STATUS_TARGET_REACHED,
    STATUS_VOLTAGE_ENABLED,
    STATUSWORD,
    SUPPORTED_MODES,
    TARGET_POSITION,
    TARGET_VELOCITY,
    VELOCITY_ACTUAL,
    State,
    make_object_dictionary,
)

log = logging.getLogger(__name__)

_NMT_OPERATIONAL = 5
_NMT_RESET_NODE = 0x81
_NMT_RESET_COMMUNICATION = 0x82


class AxisModel:
    """A motor: velocity follows its target with a first-order lag; position integrates.

    Units are counts and counts/s.  ``time_constant`` is the lag when running,
    ``quick_stop_time_constant`` when stopping on a quick stop.  In CSP the
    target velocity is ``(target − position) / position_time_constant``.
    """

    def __init__(self, time_constant: float = 0.02, quick_stop_time_constant: float = 0.01,
                 position_time_constant: float = 0.02, position: float = 0.0):
        self.time_constant = time_constant
        self.quick_stop_time_constant = quick_stop_time_constant
        self.position_time_constant = position_time_constant
        self.position = float(position)
        self.velocity = 0.0
        #: The target velocity of the last step [counts/s] (0 unless operation enabled).
        self.target_velocity = 0.0

    def step(self, target_velocity: float, dt: float, *, quick_stop: bool = False) -> None:
        """Advances ``dt`` seconds towards ``target_velocity`` [counts/s].

        A plant-driven axis overrides this to keep ``target_velocity`` only and
        sets ``position`` / ``velocity`` from the plant.
        """
        self.target_velocity = target_velocity
        tau = self.quick_stop_time_constant if quick_stop else self.time_constant
        alpha = 1.0 - math.exp(-dt / tau) if tau > 0 else 1.0
        v_old = self.velocity
        self.velocity += alpha * (target_velocity - self.velocity)
        self.position += 0.5 * (v_old + self.velocity) * dt


class Cia402SlaveAxis:
    """One emulated CiA 402 drive (a canopen LocalNode plus an :class:`AxisModel`)."""

    def __init__(self, node_id: int, model: AxisModel | None = None):
        self.node = canopen.LocalNode(node_id, make_object_dictionary(node_id))
        self.node_id = node_id
        self.model = model if model is not None else AxisModel()
        self.state = State.NOT_READY_TO_SWITCH_ON
        self._previous_cw = 0
        self._fault_code = 0
        self._fault_persistent = False
        self._fault_pending = False
        self._muted = False
        self._pdo_ready = False
        self._tpdo_sent: dict[int, float] = {}
        self._reset_request: int | None = None
        self._lock = threading.Lock()
        #: Number of boot-ups so far.
        self.boots = 0

    # -- network ---------------------------------------------------------------------
    def attach(self, network: canopen.Network) -> None:
        network.add_node(self.node)
        network.subscribe(0, self._on_nmt_command)

    def boot(self) -> None:
        """Power-on / reset: application defaults, boot-up message, PRE-OPERATIONAL."""
        with self._lock:
            if self._pdo_ready:
                self._stop_pdos()
            self.node.tpdo.stop()
            self.node.nmt.stop_heartbeat()
            if self._reset_request == _NMT_RESET_COMMUNICATION:
                for index in [i for i in self.node.data_store if i < 0x2000]:
                    del self.node.data_store[index]
            else:
                self.node.data_store.clear()
                self.state = State.SWITCH_ON_DISABLED
                self.model.velocity = 0.0
            self._reset_request = None
            self._publish()
            self.node.nmt.state = "INITIALISING"  # sends the boot-up message
            self.node.nmt.state = "PRE-OPERATIONAL"  # starts the heartbeat if 0x1017 > 0
            self.boots += 1

    def _on_nmt_command(self, can_id: int, data: bytearray, timestamp: float) -> None:
        command, node_id = struct.unpack_from("BB", data)
        if node_id in (0, self.node_id) and command in (_NMT_RESET_NODE,
                                                        _NMT_RESET_COMMUNICATION):
            self._reset_request = command

    # -- test hooks ------------------------------------------------------------------
    def inject_fault(self, code: int = 0x5530, *, persistent: bool = False) -> None:
        """Faults the drive (EMCY ``code``); a fault reset clears it unless persistent."""
        self._fault_code = code
        self._fault_persistent = persistent
        self._fault_pending = True

    def clear_fault(self) -> None:
        """Removes a persistent fault's cause (a fault reset is still needed)."""
        self._fault_persistent = False

    @property
    def muted(self) -> bool:
        """True while the node is silenced (:meth:`mute`): it hears no RPDO."""
        return self._muted

    def mute(self, muted: bool = True) -> None:
        """Silences (or revives) the node: no heartbeat, no TPDO, RPDOs ignored.

        (The SDO server still answers: python-canopen's LocalNode serves it.)
        """
        self._muted = muted
        if muted:
            self.node.nmt.stop_heartbeat()
        else:
            period = self.node.sdo[0x1017].raw
            if period:
                self.node.nmt.start_heartbeat(period)

    # -- the drive -------------------------------------------------------------------
    def _get(self, index: int) -> int:
        return self.node.sdo[index].raw

    def _set(self, index: int, value: int) -> None:
        obj = self.node.object_dictionary[index]
        self.node.data_store.setdefault(index, {})[0] = obj.encode_raw(int(value))

    def step(self, dt: float, now: float) -> None:
        """One emulator period: NMT, PDO set-up, state machine, axis, feedback, TPDOs."""
        if self._reset_request is not None:
            self.boot()
        if self._muted:
            return
        with self._lock:
            operational = self.node.nmt._state == _NMT_OPERATIONAL
            if operational and not self._pdo_ready:
                self._start_pdos()
            elif not operational and self._pdo_ready:
                self._stop_pdos()
            self._set(MODES_OF_OPERATION_DISPLAY, self._get(MODES_OF_OPERATION))
            self._run_state_machine(self._get(CONTROLWORD))
            self._run_axis(dt)
            self._publish()
            if self._pdo_ready:
                self._send_tpdos(now)

    def _start_pdos(self) -> None:
        self.node.rpdo.read()
        self.node.tpdo.read()
        for pdo in self.node.rpdo.map.values():
            pdo.callbacks = [self._on_rpdo] if pdo.enabled else []
        self._tpdo_sent.clear()
        self._pdo_ready = True

    def _stop_pdos(self) -> None:
        for pdo in self.node.rpdo.map.values():
            if pdo.enabled and pdo.cob_id in self.node.network.subscribers:
                pdo.callbacks.clear()
                self.node.network.unsubscribe(pdo.cob_id, pdo.on_message)
        self._pdo_ready = False

    def _on_rpdo(self, pdo) -> None:
        if self._muted:
            return
        for var in pdo.map:
            self.node.data_store.setdefault(var.index, {})[var.subindex] = bytes(var.get_data())

    def _run_state_machine(self, cw: int) -> None:
        rising_reset = bool(cw & CW_FAULT_RESET) and not self._previous_cw & CW_FAULT_RESET
        self._previous_cw = cw
        s = self.state
        if self._fault_pending:
            self._fault_pending = False
            self.state = State.FAULT_REACTION_ACTIVE
            self._set(ERROR_CODE, self._fault_code)
            self.node.data_store.setdefault(ERROR_REGISTER, {})[0] = bytes([0x01])
            self.node.emcy.send(self._fault_code, 0x01)
            return
        if s is State.NOT_READY_TO_SWITCH_ON:
            self.state = State.SWITCH_ON_DISABLED
            return
        if s is State.FAULT_REACTION_ACTIVE:
            self.state = State.FAULT
            return
        if s is State.FAULT:
            if rising_reset and not self._fault_persistent:
                self.state = State.SWITCH_ON_DISABLED
                self._set(ERROR_CODE, 0)
                self.node.data_store.setdefault(ERROR_REGISTER, {})[0] = bytes([0])
                self.node.emcy.reset()
            return
        self.state = _transition(s, cw, self._get(MODES_OF_OPERATION) in SUPPORTED_MODES)

    def _run_axis(self, dt: float) -> None:
        m = self.model
        if self.state is State.OPERATION_ENABLED:
            if self._get(MODES_OF_OPERATION) == CYCLIC_SYNC_POSITION:
                target = (self._get(TARGET_POSITION) - m.position) / m.position_time_constant
            else:
                target = float(self._get(TARGET_VELOCITY))
            m.step(target, dt)
        else:
            m.step(0.0, dt, quick_stop=self.state is State.QUICK_STOP_ACTIVE)

    def _publish(self) -> None:
        sw = STATUS_BITS[self.state] | STATUS_REMOTE
        if self.state in (State.SWITCHED_ON, State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE):
            sw |= STATUS_VOLTAGE_ENABLED
        if abs(self.model.velocity - self._target_velocity()) < 1.0:
            sw |= STATUS_TARGET_REACHED
        self._set(STATUSWORD, sw)
        self._set(POSITION_ACTUAL, _int32(round(self.model.position)))
        self._set(VELOCITY_ACTUAL, _int32(round(self.model.velocity)))

    def _target_velocity(self) -> float:
        if self.state is State.OPERATION_ENABLED and \
                self._get(MODES_OF_OPERATION) != CYCLIC_SYNC_POSITION:
            return float(self._get(TARGET_VELOCITY))
        return 0.0

    def _send_tpdos(self, now: float) -> None:
        for number, pdo in self.node.tpdo.map.items():
            if not pdo.enabled or not pdo.map or not pdo.event_timer:
                continue
            if now - self._tpdo_sent.get(number, -math.inf) < 0.001 * pdo.event_timer - 1e-4:
                continue
            for var in pdo.map:
                var.set_data(self.node.get_data(var.index, var.subindex))
            pdo.transmit()
            self._tpdo_sent[number] = now


def _int32(value: int) -> int:
    return max(-(2**31), min(2**31 - 1, value))


def _transition(state: State, cw: int, mode_ok: bool) -> State:
    """The drive side of the CiA 402 state machine for the states a controlword moves."""
    enable_voltage = bool(cw & 0x02)
    quick_stop_off = bool(cw & 0x04)  # bit 2 is active low
    switch_on = bool(cw & 0x01)
    enable_op = bool(cw & 0x08)
    if not enable_voltage:
        return State.SWITCH_ON_DISABLED  # disable voltage, from every state it applies to
    if state is State.QUICK_STOP_ACTIVE:
        if quick_stop_off and enable_op and switch_on and mode_ok:
            return State.OPERATION_ENABLED
        return state
    if not quick_stop_off:  # quick stop
        return State.QUICK_STOP_ACTIVE if state is State.OPERATION_ENABLED \
            else State.SWITCH_ON_DISABLED
    if not switch_on:  # shutdown
        return State.READY_TO_SWITCH_ON
    if state is State.SWITCH_ON_DISABLED:
        return state  # switch on needs READY_TO_SWITCH_ON first
    if not enable_op:  # switch on / disable operation
        return State.SWITCHED_ON
    if state in (State.SWITCHED_ON, State.OPERATION_ENABLED) and mode_ok:
        return State.OPERATION_ENABLED
    if state is State.READY_TO_SWITCH_ON:
        return State.SWITCHED_ON  # "switch on + enable operation" takes two steps
    return state


class DriveEmulator:
    """Several emulated axes on one bus, stepped every ``period`` seconds.

    Owns the canopen Network (and so the bus it was given).  ``start()`` runs
    the loop in a daemon thread; ``run(duration)`` in the calling thread.
    ``shutdown()`` is idempotent; use it as a context manager.
    """

    def __init__(self, bus: can.BusABC, node_ids: Iterable[int], *, period: float = 0.002,
                 models: dict[int, AxisModel] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = 0.05
        self.network.connect()
        models = models or {}
        self.axes = {i: Cia402SlaveAxis(i, models.get(i)) for i in node_ids}
        for axis in self.axes.values():
            axis.attach(self.network)
        self.period = period
        self._clock = clock
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        #: Steps run so far.
        self.steps = 0
        for axis in self.axes.values():
            axis.boot()

    def __getitem__(self, node_id: int) -> Cia402SlaveAxis:
        return self.axes[node_id]

    def step(self) -> None:
        now = self._clock()
        for axis in self.axes.values():
            axis.step(self.period, now)
        self.steps += 1

    def run(self, duration: float | None = None, stop: Callable[[], bool] | None = None) -> None:
        """Steps at ``period`` until ``duration`` s, ``stop()`` or :meth:`shutdown`."""
        start = time.monotonic()
        next_tick = start
        while not self._stop.is_set():
            now = time.monotonic()
            if duration is not None and now - start >= duration:
                break
            if stop is not None and stop():
                break
            if now < next_tick:
                time.sleep(min(next_tick - now, self.period))
                continue
            self.step()
            next_tick = max(next_tick + self.period, now - self.period)

    def start(self) -> DriveEmulator:
        if self._thread is None:
            self._thread = threading.Thread(target=self.run, name="cia402-emulator", daemon=True)
            self._thread.start()
        return self

    def shutdown(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        if self._closed:
            return
        self._closed = True
        for axis in self.axes.values():
            axis.node.nmt.stop_heartbeat()
        self.network.disconnect()

    def __enter__(self) -> DriveEmulator:
        return self

    def __exit__(self, *exc) -> None:
        self.shutdown()


def serve_emulator(bus: can.BusABC, node_ids: list[int], duration: float,
                   stop_event=None, period: float = 0.002) -> None:
    """Runs a :class:`DriveEmulator` of ``node_ids`` on ``bus`` for at most ``duration`` s.

    Stops early when ``stop_event`` (a multiprocessing Event) is set.  Made for an
    emulator process: ``can_transport.spawn_on_bus(config, serve_emulator, ids, 30.0, ev)``.
    """
    emulator = DriveEmulator(bus, node_ids, period=period)
    try:
        emulator.run(duration, stop=None if stop_event is None else stop_event.is_set)
    finally:
        emulator.shutdown()
