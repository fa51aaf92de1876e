"""The transmit rule of the skin's microcontrollers, and the bus load it causes.

Each segment's microcontroller is a CAN master of its own (multi-master, no
polling).  It sends a frame (``drake_skin.skin.frames``) when it has something to
say, at most every ``min_interval``:

- **pressed**: one frame every ``min_interval`` (the maximum rate);
- **released**: one idle frame (``Status.IDLE``) as soon as the rate limit
  allows, so the receiver learns of the release at once;
- **idle**: a keep-alive idle frame every ``keepalive_period``, so a silent
  segment can be told from a dead one (the mapper declares a segment stale after
  ``2.5 × keepalive_period`` without a frame);
- at power-up, a first frame at once.

The rolling counter goes up by one per frame sent, mod 16.

:class:`SkinTransmitter` is that rule for all segments at once, as a small pure
class (no Drake, no I/O); the simulated skin calls :meth:`SkinTransmitter.step`
each tick and encodes a frame for each returned index.

Bus load (``docs/can_protocol.md``): a classic 11-bit frame with 8 data bytes
is 111 bits on the wire (interframe space included), at most 135 with
worst-case bit stuffing.  All 45 segments pressed at once send
``45 / min_interval`` frames/s; at 1 Mbit/s the default ``min_interval`` of
10 ms gives ``45 × 100 × 135 = 607,500`` bit/s, a worst-case load of 60.75 %.
A 2 ms interval would need 3.04 Mbit/s (304 %) and does not fit; the shortest
interval that fits at all is 6.075 ms.  :func:`worst_case_bus_load` computes it.
"""

# No `from __future__ import annotations`: the config dataclasses here are loaded
# with pydrake's yaml_load_typed, which needs the real field types.

from dataclasses import dataclass

import numpy as np

from drake_skin.checks import POSITIVE, check_config, checked
from drake_skin.errors import ConfigError
from drake_skin.jit import kernel

__all__ = [
    "CLASSIC_FRAME_BITS",
    "WORST_CASE_FRAME_BITS",
    "SkinTransmitter",
    "TransmitConfig",
    "bus_load",
    "frame_bits",
    "transmit_due",
    "transmit_step",
    "worst_case_bus_load",
]

# Slack for comparing tick times (k * period) with intervals.
_TIME_EPS = 1e-9


def frame_bits(data_length: int = 8, *, stuffing: bool = True) -> int:
    """Bits on the wire of one classic CAN frame with an 11-bit id.

    SOF 1, id 11, RTR 1, IDE 1, r0 1, DLC 4, data 8·n, CRC 15, CRC delimiter 1,
    ACK 2, EOF 7, interframe space 3: ``47 + 8n`` (111 for 8 bytes).  With
    ``stuffing`` add the worst case of one stuff bit per 4 bits after the first
    over SOF .. CRC (``34 + 8n`` bits): ``⌊(33 + 8n)/4⌋`` (24 for 8 bytes).
    """
    if not 0 <= data_length <= 8:
        raise ValueError(f"classic CAN carries 0..8 data bytes, got {data_length}")
    bits = 47 + 8 * data_length
    if stuffing:
        bits += (34 + 8 * data_length - 1) // 4
    return bits


#: An 11-bit classic frame of 8 bytes without stuffing [bits].
CLASSIC_FRAME_BITS = frame_bits(8, stuffing=False)  # 111
#: The same with worst-case bit stuffing [bits].
WORST_CASE_FRAME_BITS = frame_bits(8, stuffing=True)  # 135


def bus_load(frames_per_second: float, bitrate: float = 1e6,
             bits_per_frame: int = WORST_CASE_FRAME_BITS) -> float:
    """Fraction of the bus time taken by ``frames_per_second`` frames."""
    return frames_per_second * bits_per_frame / bitrate


@dataclass
class TransmitConfig:
    """Timing of a segment's transmit rule."""

    # Shortest time between two frames of one segment [s]: the rate while pressed.
    min_interval: float = checked(POSITIVE, default=0.010)
    # Time between keep-alive (idle) frames of an unpressed segment [s] (>= min_interval).
    keepalive_period: float = checked(POSITIVE, default=0.100)

    def __post_init__(self):
        self.validate()

    def validate(self, where: str = "TransmitConfig") -> None:
        """The declared rules (:func:`~drake_skin.checks.check_config`), then
        ``min_interval <= keepalive_period``; a ``ConfigError`` (a ``ValueError``)
        otherwise.  YAML loading skips __post_init__: users call this."""
        check_config(self, where=where)
        if self.min_interval > self.keepalive_period:
            raise ConfigError(f"must be <= keepalive_period ({self.keepalive_period}), got "
                              f"{self.min_interval}", where=where, field="min_interval")


def worst_case_bus_load(num_segments: int, config: TransmitConfig | None = None,
                        bitrate: float = 1e6,
                        bits_per_frame: int = WORST_CASE_FRAME_BITS) -> float:
    """Bus load with every segment pressed at once (each at its maximum rate)."""
    config = config or TransmitConfig()
    return bus_load(num_segments / config.min_interval, bitrate, bits_per_frame)


@kernel
def transmit_step(t: float, pressed: np.ndarray, last_sent: np.ndarray, counter: np.ndarray,
                  idle: np.ndarray, sent_count: np.ndarray, min_interval: float,
                  keepalive_period: float, out: np.ndarray) -> int:
    """The transmit rule at ``t`` for all segments, in place: returns how many send.

    ``pressed`` (N,) bool; ``last_sent`` (N,) float64 (time of each segment's last
    frame), ``counter`` (N,) int64, ``idle`` (N,) bool (the last frame's flag) and
    ``sent_count`` (N,) int64 are updated for the segments that send; their
    indices (ascending) are written to ``out[:k]`` (``out`` (N,) int64).  A
    segment sends when at least ``min_interval`` has passed since its last frame
    and it is pressed, or its state differs from its last frame's, or a
    keep-alive is due (``keepalive_period``); both intervals with the slack
    ``_TIME_EPS``.
    """
    k = 0
    for i in range(pressed.shape[0]):
        since = t - last_sent[i]
        if since >= min_interval - _TIME_EPS and (
                pressed[i] or pressed[i] == idle[i] or since >= keepalive_period - _TIME_EPS):
            last_sent[i] = t
            counter[i] = (counter[i] + 1) % 16
            idle[i] = not pressed[i]
            sent_count[i] += 1
            out[k] = i
            k += 1
    return k


@kernel
def transmit_due(t: float, pressed: np.ndarray, last_sent: np.ndarray, idle: np.ndarray,
                 min_interval: float, keepalive_period: float) -> bool:
    """Whether :func:`transmit_step` at ``t`` would send anything (nothing is changed)."""
    for i in range(pressed.shape[0]):
        since = t - last_sent[i]
        if since >= min_interval - _TIME_EPS and (
                pressed[i] or pressed[i] == idle[i] or since >= keepalive_period - _TIME_EPS):
            return True
    return False


class SkinTransmitter:
    """The transmit rule of ``num_segments`` microcontrollers, vectorised.

    ``step(t, pressed)`` returns the indices of the segments that send a frame
    at time ``t``; afterwards :attr:`counter` and :attr:`idle` hold each
    segment's most recent frame's counter and idle flag (so the frames to send
    are ``counter[idx]``, ``idle[idx]``).  Times must not decrease between
    calls; :meth:`reset` starts over (power-up).  The rule itself is the
    compiled :func:`transmit_step`; :meth:`copy` is cheap (the simulated skin
    keeps a transmitter in its abstract state, which Drake copies every tick).
    """

    __slots__ = ("_out", "_t", "config", "counter", "idle", "last_sent", "num_segments",
                 "sent_count")

    def __init__(self, num_segments: int, config: TransmitConfig | None = None):
        self.num_segments = int(num_segments)
        self.config = config or TransmitConfig()
        self.config.validate()
        self.reset()

    def reset(self) -> None:
        """Power-up: nothing sent yet; every segment sends at its first step."""
        n = self.num_segments
        self.last_sent = np.full(n, -np.inf)  # time of each segment's last frame
        self.counter = np.full(n, 15, np.int64)  # so the first frame carries 0
        self.idle = np.ones(n, bool)  # idle flag of the last frame
        self.sent_count = np.zeros(n, np.int64)
        self._out = np.empty(n, np.int64)
        self._t = -np.inf

    def copy(self) -> "SkinTransmitter":
        """An independent copy (the arrays copied, the config shared)."""
        new = SkinTransmitter.__new__(SkinTransmitter)
        new.num_segments, new.config, new._t = self.num_segments, self.config, self._t
        new.last_sent, new.counter = self.last_sent.copy(), self.counter.copy()
        new.idle, new.sent_count = self.idle.copy(), self.sent_count.copy()
        new._out = np.empty(self.num_segments, np.int64)
        return new

    def __copy__(self) -> "SkinTransmitter":
        return self.copy()

    def __deepcopy__(self, memo) -> "SkinTransmitter":
        return self.copy()

    def _checked(self, pressed) -> np.ndarray:
        if not (isinstance(pressed, np.ndarray) and pressed.dtype == np.bool_):
            pressed = np.asarray(pressed, bool)
        if pressed.shape != (self.num_segments,):
            raise ValueError(f"pressed must have shape ({self.num_segments},), "
                             f"got {pressed.shape}")
        return pressed

    def due(self, t: float, pressed: np.ndarray) -> bool:
        """Whether :meth:`step` at ``t`` would send a frame; changes nothing.

        (The simulated skin copies its transmitter only on the ticks that send.)
        """
        pressed = self._checked(pressed)
        cfg = self.config
        return bool(transmit_due(float(t), pressed, self.last_sent, self.idle,
                                 float(cfg.min_interval), float(cfg.keepalive_period)))

    def step(self, t: float, pressed: np.ndarray) -> np.ndarray:
        """Indices (ascending) of the segments that send at ``t``."""
        pressed = self._checked(pressed)
        if t < self._t:
            raise ValueError(f"time went backwards ({t} < {self._t}); call reset()")
        self._t = t
        cfg = self.config
        k = transmit_step(float(t), pressed, self.last_sent, self.counter, self.idle,
                          self.sent_count, float(cfg.min_interval),
                          float(cfg.keepalive_period), self._out)
        return self._out[:k].copy()
