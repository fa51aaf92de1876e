"""Systems that put skin CAN frames on a ``skin.frames`` port, and one that records them.

All frame sources derive from :class:`FrameSource` (the way python-can's
backends derive from ``BusABC``): one output port ``skin.frames`` carrying a
:class:`~drake_skin.skin.frames.FrameList` (the ``can.Message`` objects of this
tick, with their timestamps), computed from abstract state that a periodic
unrestricted update fills; an idempotent :meth:`~FrameSource.shutdown`; use as
a context manager.  The simulated skin (elsewhere) is a third subclass.

- :class:`BusFrameSource` polls a live python-can ``Bus`` (socketcan, pcan,
  kvaser, slcan, virtual, ...; :class:`CanBusConfig`) without blocking, like
  Drake's LCM interface system, and reports the bus's health on
  ``skin.bus_status`` (:class:`BusStatus`).  Errors while running are counted,
  never raised; failing to open raises :class:`~drake_skin.errors.BusError`.
- :class:`LogFrameSource` replays a python-can log (candump ``.log``, ``.asc``,
  ``.blf``, ...) with its recorded timing.
- :class:`FrameRecorder` writes the frames of any ``skin.frames`` port to such a
  log in a periodic publish event.

Timing: a source's update at tick ``t_k`` stores the frames that arrived since
the previous tick; consumers updating on the same period see them at
``t_{k+1}``.  Sources and consumers of one ``skin.frames`` port must run at the
same period, or frames are missed or seen twice.

Errors: :class:`~drake_skin.errors.BusError` (opening a bus),
:class:`~drake_skin.errors.ConfigError` (a log file that cannot be read or
written, naming the file); bad arguments raise ``ValueError``.
"""

# No `from __future__ import annotations`: the config dataclasses here are loaded
# with pydrake's yaml_load_typed, which needs the real field types.

import copy
import logging
from dataclasses import dataclass, replace
from pathlib import Path

import can
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from drake_skin.bus.config import CanBusConfig
from drake_skin.bus.connection import open_bus
from drake_skin.errors import ConfigError
from drake_skin.signals import PORT_BUS_STATUS, PORT_SKIN_FRAMES
from drake_skin.skin.frames import VOLTS_PER_LSB, FrameList, SkinFrameCodec

__all__ = [
    "BusFrameSource",
    "BusStatus",
    "FrameRecorder",
    "FrameSource",
    "LogFrameSource",
    "PressedSkin",
    "read_log",
]

_logger = logging.getLogger(__name__)


#: Default tick of sources and recorder [s] (the control period).
DEFAULT_PERIOD = 0.001

#: Log replay: a frame at relative time r is emitted on the first tick t with
#: r <= t + this [s] (log formats store timestamps to 1 µs).
LOG_TIME_EPS = 1e-6

# SocketCAN error-frame classes (linux/can/error.h): bits of the error frame's id,
# and controller status bits in data[1].
_CAN_ERR_CRTL = 0x004
_CAN_ERR_BUSOFF = 0x040
_CAN_ERR_RESTARTED = 0x100
_CAN_ERR_CRTL_PASSIVE = 0x10 | 0x20  # RX / TX error passive
_CAN_ERR_CRTL_ACTIVE = 0x40  # back to error active


class _Shutdown:
    """Idempotent ``shutdown()`` and context-manager use (like ``can.BusABC``)."""

    _is_shutdown = False

    def shutdown(self) -> None:
        """Release what the object holds (bus, file); safe to call more than once."""
        if self._is_shutdown:
            return
        self._is_shutdown = True
        self._shutdown()

    def _shutdown(self) -> None:
        """Subclasses release their resources here (called once)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc_info) -> None:
        self.shutdown()


class FrameSource(_Shutdown, LeafSystem):
    """Base of the systems that output the skin frames of each tick.

    .. code-block:: text

        ┌─────────────┐
        │ FrameSource ├─► skin.frames (FrameList of can.Message)
        └─────────────┘

    Declares the frames state, the ``skin.frames`` state output port and a
    periodic unrestricted update (``period``, offset 0) that calls
    :meth:`_poll`; subclasses implement :meth:`_poll` (and :meth:`_shutdown`
    if they hold resources) and may declare more ports and state::

        class SimSkin(FrameSource):
            def __init__(self, ...):
                super().__init__(period)
                self.contact_input = self.DeclareAbstractInputPort(...)

            def _poll(self, context, state):
                return frames  # e.g. SkinFrameCodec.encode_batch(...)
    """

    def __init__(self, period: float = DEFAULT_PERIOD):
        LeafSystem.__init__(self)
        if not period > 0.0:
            raise ValueError(f"period must be > 0, got {period}")
        self.period = float(period)
        self._frames_index = self.DeclareAbstractState(AbstractValue.Make(FrameList()))
        self.frames_output = self.DeclareStateOutputPort(PORT_SKIN_FRAMES, self._frames_index)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._on_tick)

    def _on_tick(self, context, state) -> None:
        frames = self._poll(context, state)
        state.get_mutable_abstract_state(self._frames_index).set_value(FrameList(frames))

    def _poll(self, context, state) -> list[can.Message]:
        """The frames of the tick at ``context.get_time()``; may update ``state``."""
        raise NotImplementedError


# --------------------------------------------------------------------------- live bus


@dataclass
class BusStatus:
    """Health of the live bus: the value on ``skin.bus_status``."""

    state: can.BusState = can.BusState.ACTIVE  # ACTIVE, PASSIVE (error passive), ERROR (bus off)
    frames: int = 0  # frames received (error frames included)
    error_frames: int = 0  # error frames received
    bus_errors: int = 0  # exceptions from the interface while receiving
    overruns: int = 0  # ticks that hit max_frames_per_tick (the rest wait for the next tick)
    last_error: str = ""  # text of the last bus error or error frame
    # The state told by the last state-changing (SocketCAN) error frame.
    error_frame_state: can.BusState = can.BusState.ACTIVE

    def copy(self) -> "BusStatus":
        return replace(self)


_SEVERITY = {can.BusState.ACTIVE: 0, can.BusState.PASSIVE: 1, can.BusState.ERROR: 2}


def error_frame_state(msg: can.Message, previous: can.BusState) -> can.BusState:
    """Controller state after an error frame (SocketCAN error classes; others keep it)."""
    err = msg.arbitration_id
    data = bytes(msg.data)
    if err & _CAN_ERR_BUSOFF:
        return can.BusState.ERROR
    if err & _CAN_ERR_CRTL and len(data) > 1:
        if data[1] & _CAN_ERR_CRTL_PASSIVE:
            return can.BusState.PASSIVE
        if data[1] & _CAN_ERR_CRTL_ACTIVE:
            return can.BusState.ACTIVE
    if err & _CAN_ERR_RESTARTED:
        return can.BusState.ACTIVE
    return previous


class BusFrameSource(FrameSource):
    """Frames from a live CAN bus, polled without blocking once per tick.

    .. code-block:: text

        ┌────────────────┐
        │ BusFrameSource ├─► skin.frames (FrameList)
        │ (can.Bus)      ├─► skin.bus_status (BusStatus)
        └────────────────┘

    The bus is opened from ``config`` (or an open ``bus`` is taken over, and
    closed by :meth:`shutdown`).  Each tick drains up to
    ``max_frames_per_tick`` frames with ``bus.recv(timeout=0)``.  Error frames
    are passed on (the mapper counts them too) and counted here; exceptions
    from the interface are counted on ``skin.bus_status`` and end that tick's
    drain.  The status's ``state`` is the worse of the interface's
    ``bus.state`` and the state told by SocketCAN error frames (bus off, error
    passive, restarted).  Against a real bus, run the simulator at real-time
    rate (``Simulator.set_target_realtime_rate(1)``).
    """

    def __init__(self, config: CanBusConfig | None = None, *, period: float = DEFAULT_PERIOD,
                 max_frames_per_tick: int = 1024, bus: can.BusABC | None = None):
        super().__init__(period)
        if max_frames_per_tick < 1:
            raise ValueError(f"max_frames_per_tick must be >= 1, got {max_frames_per_tick}")
        self.config = config or CanBusConfig()
        self.max_frames_per_tick = int(max_frames_per_tick)
        self._status_index = self.DeclareAbstractState(AbstractValue.Make(BusStatus()))
        self.bus_status_output = self.DeclareStateOutputPort(PORT_BUS_STATUS,
                                                             self._status_index)
        # An already open bus (e.g. from another opener) is taken over: shutdown() closes it.
        self.bus = bus if bus is not None else open_bus(self.config)

    def _shutdown(self) -> None:
        self.bus.shutdown()

    def _poll(self, context, state) -> list[can.Message]:
        status = context.get_abstract_state(self._status_index).get_value().copy()
        frames: list[can.Message] = []
        frame_state = status.error_frame_state
        try:
            for _ in range(self.max_frames_per_tick):
                msg = self.bus.recv(timeout=0.0)
                if msg is None:
                    break
                frames.append(msg)
                if msg.is_error_frame:
                    status.error_frames += 1
                    status.last_error = f"error frame 0x{msg.arbitration_id:X} {msg.data.hex()}"
                    frame_state = error_frame_state(msg, frame_state)
            else:
                status.overruns += 1
        except Exception as exc:  # never out of the loop: count and go on
            status.bus_errors += 1
            status.last_error = f"{type(exc).__name__}: {exc}"
            if status.bus_errors == 1:
                _logger.warning("CAN bus %s/%s: %s", self.config.interface,
                                self.config.channel, status.last_error)
        try:
            bus_state = self.bus.state
        except Exception:  # some interfaces cannot tell
            bus_state = can.BusState.ACTIVE
        status.frames += len(frames)
        status.error_frame_state = frame_state
        status.state = max(frame_state, bus_state, key=_SEVERITY.__getitem__)
        state.get_mutable_abstract_state(self._status_index).set_value(status)
        return frames


# --------------------------------------------------------------------------- logs


def read_log(path: str | Path) -> list[can.Message]:
    """All frames of a python-can log (by suffix: .log, .asc, .blf, .csv, .trc, ...).

    Raises :class:`ConfigError` naming the file if it is missing, of an unknown
    format, or unreadable.
    """
    path = str(path)
    if not Path(path).is_file():
        raise ConfigError("no such log file", where=path)
    try:
        reader = can.LogReader(path)
    except ValueError as exc:
        if "unknown log format" not in str(exc):
            raise ConfigError(f"cannot read CAN log: {exc}", where=path) from exc
        raise ConfigError(f"unknown CAN log format (python-can reads .asc, .blf, .csv, "
                          f".db, .log, .mf4, .trc): {exc}", where=path) from exc
    except Exception as exc:  # readers parse the header at once (e.g. BLFParseError)
        raise ConfigError(f"cannot read CAN log: {type(exc).__name__}: {exc}",
                          where=path) from exc
    try:
        with reader:
            return list(reader)
    except Exception as exc:
        raise ConfigError(f"cannot read CAN log: {type(exc).__name__}: {exc}",
                          where=path) from exc


class PressedSkin(FrameSource):
    """A synthetic skin: every segment pressed, one frame each per tick (for warm-ups
    and benchmarks).

    ``readings``: the (λ, α) every segment reports, one pair per tick, cycled
    (default the patch centre), their codes moving by one ADC step from tick
    to tick as a real press does (a frozen reading is a stuck sensor:
    ``mapper.stuck_timeout``); ``pressure`` [N] above the tare.  ``faults``:
    now and then a faulty batch -- a repeated counter, a reading outside its
    patch, and from tick 200 on a silent segment -- so that the mapper's general
    path runs too.
    """

    def __init__(self, layout, period: float = DEFAULT_PERIOD, *,
                 readings=((0.45, 0.55),), pressure: float = 5.0, faults: bool = False):
        super().__init__(period)
        from drake_skin.skin.segments import bilinear

        n = layout.num_segments
        self._codec = SkinFrameCodec(can_ids=layout.can_ids)
        self._ids = np.asarray(layout.can_ids)
        self._u = [bilinear(layout.voltages, np.full(n, lam), np.full(n, alpha))
                   for lam, alpha in readings]
        self._outside = np.clip(bilinear(layout.voltages, np.full(n, 1.6), np.full(n, -0.7)),
                                0.0, 5.0)
        self._up = layout.tare + pressure / layout.k_press
        self._faults = faults
        self._k = 0

    def _poll(self, context, state):
        self._k += 1
        return self.frames_at(self._k, context.get_time())

    def frames_at(self, k: int, t: float) -> FrameList:
        """The batch of tick ``k`` (counters ``k % 16``, readings cycled), stamped ``t``."""
        ids, up = self._ids, self._up
        # ADC noise: the position codes move by one step from frame to frame.
        u = self._u[k % len(self._u)] + np.array([VOLTS_PER_LSB * (k % 2), 0.0])
        counter = np.full(len(ids), k % 16)
        if self._faults:
            if k % 50 == 7:
                counter[0] = (k - 1) % 16  # a repeated counter (DUPLICATE)
            if k % 50 == 17:
                u[1] = self._outside[1]  # a reading outside its patch
            if k >= 200:  # the first segment goes silent
                ids, u, up, counter = ids[1:], u[1:], up[1:], counter[1:]
        return FrameList(self._codec.encode_batch(ids, u[:, 0], u[:, 1], up, counter,
                                                  np.zeros(len(ids), int), t))


class LogFrameSource(FrameSource):
    """Frames replayed from a python-can log with their recorded timing.

    .. code-block:: text

        ┌────────────────┐
        │ LogFrameSource ├─► skin.frames (FrameList)
        └────────────────┘

    A frame whose timestamp, relative to the log's first frame, is ``r`` is
    emitted on the first tick ``t`` with ``r <= t - start_time`` (frames that go
    back in time leave with their predecessor).  The frames are the logged
    ``can.Message`` objects, timestamps as recorded.  The whole log is read at
    construction (and the file closed); the position is in the context, so a
    new context replays from the start.
    """

    def __init__(self, path: str | Path, *, period: float = DEFAULT_PERIOD,
                 start_time: float = 0.0):
        super().__init__(period)
        self.path = str(path)
        self.start_time = float(start_time)
        self.messages = read_log(self.path)
        ts = np.array([m.timestamp for m in self.messages], float)
        rel = ts - ts[0] if len(ts) else ts
        self._release = np.maximum.accumulate(rel) + self.start_time if len(ts) else rel
        self._cursor_index = self.DeclareAbstractState(AbstractValue.Make(0))

    @property
    def end_time(self) -> float:
        """Sim time of the tick that emits the last frame (``start_time`` if empty)."""
        if not len(self._release):
            return self.start_time
        return float(self._release[-1])

    def _poll(self, context, state) -> list[can.Message]:
        begin = context.get_abstract_state(self._cursor_index).get_value()
        end = int(np.searchsorted(self._release, context.get_time() + LOG_TIME_EPS,
                                  side="right"))
        end = max(end, begin)
        state.get_mutable_abstract_state(self._cursor_index).set_value(end)
        return self.messages[begin:end]


class FrameRecorder(_Shutdown, LeafSystem):
    """Writes the frames of a ``skin.frames`` port to a python-can log.

    .. code-block:: text

                    ┌───────────────┐
        skin.frames │ FrameRecorder │  (writes path: .log, .asc, .blf, ...)
        ───────────►│               │
                    └───────────────┘

    A periodic publish event (``period``, the sources' tick) writes each tick's
    frames.  With ``restamp`` (default) each written frame carries the sim time
    at which it was on the port plus ``time_origin``, so replaying the log with
    :class:`LogFrameSource` reproduces the run tick for tick; otherwise frames
    keep their own timestamps.  :meth:`shutdown` flushes and closes the file.
    """

    def __init__(self, path: str | Path, *, period: float = DEFAULT_PERIOD,
                 restamp: bool = True, time_origin: float = 0.0):
        LeafSystem.__init__(self)
        if not period > 0.0:
            raise ValueError(f"period must be > 0, got {period}")
        self.path = str(path)
        self.period = float(period)
        self.restamp = bool(restamp)
        self.time_origin = float(time_origin)
        self.frames_written = 0
        self.frames_input = self.DeclareAbstractInputPort(PORT_SKIN_FRAMES,
                                                          AbstractValue.Make(FrameList()))
        self.DeclarePeriodicPublishEvent(self.period, 0.0, self._on_publish)
        try:
            self._writer = can.Logger(self.path)
        except ValueError as exc:
            raise ConfigError(f"unknown CAN log format (python-can writes .asc, .blf, .csv, "
                              f".db, .log, .mf4, .trc, .txt): {exc}", where=self.path) from exc
        except OSError as exc:
            raise ConfigError(f"cannot open for writing: {exc}", where=self.path) from exc

    def _on_publish(self, context) -> None:
        if self._is_shutdown:
            return
        frames = self.frames_input.Eval(context)
        t = context.get_time() + self.time_origin
        for msg in frames:
            if self.restamp:
                msg = copy.copy(msg)
                msg.timestamp = t
            self._writer.on_message_received(msg)
        self.frames_written += len(frames)

    def _shutdown(self) -> None:
        self._writer.stop()
