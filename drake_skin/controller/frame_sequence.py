"""Step 2 of the segment mapper: each segment's frames followed in arrival order.

A segment's frames carry a 4-bit counter.  :func:`sequence_step` follows one
frame: a frame repeating the last counter is a repeat (``DUPLICATE`` up to
``max_repeats`` in a row, ``STUCK`` beyond, see :func:`frame_kinds`); a jump
counts the frames missed (``COUNTER_GAP``; none for the first frame after the
segment went stale); the age of a frame's data (voltage codes and status bits)
is how long ago they last changed, and a pressed frame whose data are older than
``stuck_timeout`` is ``STUCK`` (a frozen ADC behind a running counter).  A stuck
segment is re-armed only by a frame that advances its counter (and, stuck by its
data, changes them).

The state is two arrays per layout (rows :data:`Q_COUNTER` ... of a (4, N) int64
array and the (N,) times at which the data arrived), stepped in place.  The
segment mapper (:mod:`drake_skin.controller.segment_mapper`) and the hardware
skin watchdog (:mod:`drake_skin.station.hardware`) use the same functions.
"""

import numpy as np

from drake_skin.jit import kernel
from drake_skin.skin.frames import FaultKind, Status

__all__ = ["Q_COUNTER", "Q_DATA", "Q_REPEATS", "Q_RESYNC", "frame_kinds",
           "latest_per_segment", "new_sequence", "sequence_batch", "sequence_frames",
           "sequence_step"]

# Plain ints for the kernels (IntEnum attribute access is slow).
_OK = int(FaultKind.OK)
_SENSOR_FAULT = int(FaultKind.SENSOR_FAULT)
_DUPLICATE = int(FaultKind.DUPLICATE)
_STUCK = int(FaultKind.STUCK)
_FAULT_BIT = int(Status.FAULT)
_IDLE_BIT = int(Status.IDLE)

# Codec kinds whose frames carry a valid counter (payload decoded).
_CARRIES_COUNTER = np.zeros(len(FaultKind), bool)
_CARRIES_COUNTER[[_OK, int(FaultKind.NON_FINITE), int(FaultKind.OUT_OF_RANGE)]] = True

#: Rows of a sequence array (4, N) int64, one column per segment: its last counter
#: (-1: none yet), the repeats of it in a row, 1 if its next frame counts no gap (it
#: went stale), the data bits of its last frame that advanced the counter (-1: none).
Q_COUNTER, Q_REPEATS, Q_RESYNC, Q_DATA = 0, 1, 2, 3



def new_sequence(num_segments: int) -> tuple[np.ndarray, np.ndarray]:
    """The sequence state of ``num_segments`` segments that have sent nothing yet."""
    seq = np.zeros((4, num_segments), np.int64)
    seq[Q_COUNTER] = seq[Q_DATA] = -1
    return seq, np.full(num_segments, -np.inf)


@kernel(_nrt=False)  # no refcounting: a scalar helper, inlined
def sequence_step(seq, since, i, c, data, t):
    """One frame of segment ``i`` (counter ``c``, data bits ``data``) at ``t``: steps
    ``seq`` and ``since`` in place; ``(repeats, missed, age)``: the repeats of the
    last counter in a row (0: the frame advances it), frames missed, and the age
    of the frame's data [s] (0 for a repeat)."""
    prev = seq[Q_COUNTER, i]
    if prev >= 0 and c == prev:
        seq[Q_REPEATS, i] += 1
        return seq[Q_REPEATS, i], 0, 0.0
    missed = (c - prev - 1) & 15 if prev >= 0 and seq[Q_RESYNC, i] == 0 else 0
    seq[Q_COUNTER, i], seq[Q_REPEATS, i], seq[Q_RESYNC, i] = c, 0, 0
    if data != seq[Q_DATA, i]:
        seq[Q_DATA, i], since[i] = data, t
    return 0, missed, t - since[i]


@kernel
def sequence_frames(seg, counter, data, t, seq, since, repeats, missed, age) -> None:
    """Step 2 over frames ``k`` in arrival order: ``seg`` (n,) the layout index of each
    frame that carries a counter (else -1: skipped, zeros), ``counter``, ``data`` (n,)
    int64; steps ``seq`` (4, N), ``since`` (N,) (:class:`MapperState`) in place and
    writes ``repeats``, ``missed`` (n,) int64, ``age`` (n,) (:func:`sequence_step`)."""
    for k in range(len(seg)):
        if seg[k] < 0:
            repeats[k], missed[k], age[k] = 0, 0, 0.0
        else:
            repeats[k], missed[k], age[k] = sequence_step(seq, since, seg[k], counter[k],
                                                           data[k], t)


def sequence_batch(d, data_mask: int, seq: np.ndarray, since: np.ndarray, t: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`sequence_frames` for decoded frames ``d`` (those that carry a counter:
    the codec decoded their payload and they belong to a segment); ``data_mask``
    the codec's :attr:`~drake_skin.skin.frames.SkinFrameCodec.data_mask`.  Steps
    ``seq``, ``since`` in place; returns ``(repeats, missed, age)`` per frame."""
    n = len(d)
    seg = np.where(_CARRIES_COUNTER[d.error] & (d.index >= 0), d.index, -1)
    data = d.word.view(np.int64) & np.int64(data_mask)
    out = np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n)
    sequence_frames(seg, d.counter.astype(np.int64), data, float(t), seq, since, *out)
    return out


def frame_kinds(d, repeats: np.ndarray, age: np.ndarray, max_repeats: int,
                stuck_timeout: float) -> np.ndarray:
    """Each frame's kind (n,) int64 before the quad check (step 3's second half).

    The codec's kind; for a frame it accepts: ``DUPLICATE`` (a repeated counter,
    at most ``max_repeats`` in a row) or ``STUCK`` (more), else ``SENSOR_FAULT``
    (fault bit), else ``STUCK`` for a pressed frame whose data are older than
    ``stuck_timeout``, else ``OK``.  ``repeats``, ``age``: :func:`sequence_batch`.
    """
    kind = np.empty(len(d), np.int64)
    _frame_kinds(d.error, d.flags, repeats, age, int(max_repeats), float(stuck_timeout), kind)
    return kind


@kernel
def _frame_kinds(error, flags, repeats, age, max_repeats, stuck_timeout, kind) -> None:
    for k in range(len(kind)):
        if error[k] != _OK:
            kind[k] = error[k]
        elif repeats[k] > 0:
            kind[k] = _STUCK if repeats[k] > max_repeats else _DUPLICATE
        elif flags[k] & _FAULT_BIT:
            kind[k] = _SENSOR_FAULT
        elif (flags[k] & _IDLE_BIT) == 0 and age[k] > stuck_timeout:
            kind[k] = _STUCK
        else:
            kind[k] = _OK


def latest_per_segment(seg: np.ndarray, mask: np.ndarray, num_segments: int
                       ) -> tuple[np.ndarray, np.ndarray]:
    """``(segments, positions)``: for each segment with a frame in ``mask``, the
    segment index and the position of its last such frame."""
    pos = np.flatnonzero(mask)
    segments = seg[pos]
    if len(pos) == 0 or np.bincount(segments, minlength=num_segments).max() == 1:
        return segments, pos  # the common case: at most one frame per segment
    latest = np.full(num_segments, -1, np.int64)
    np.maximum.at(latest, segments, pos)
    segments = np.flatnonzero(latest >= 0)
    return segments, latest[segments]
