"""What the segment mapper counts: the value of its ``skin.diagnostics`` output."""

from dataclasses import dataclass, field

import numpy as np

from drake_skin.skin.frames import FaultKind

__all__ = ["FaultRecord", "SkinDiagnostics"]

NUM_KINDS = len(FaultKind)


@dataclass(frozen=True)
class FaultRecord:
    """The first occurrence of one fault kind."""

    kind: FaultKind
    time: float  # tick time [s]
    segment: int  # layout index, -1 if the frame belongs to no segment
    can_id: int  # the frame's arbitration id (-1 if unreadable)
    frame: str  # repr of the frame
    detail: str = ""


@dataclass
class SkinDiagnostics:
    """Fault counts of the mapper: the value on ``skin.diagnostics``.

    ``counts[kind, i]`` counts kind ``kind`` (:class:`FaultKind`) for layout
    index ``i``; the last column (``i = N``) counts frames that belong to no
    segment (unknown ids, error frames, extended ids).  ``COUNTER_GAP`` counts
    frames missed, ``SATURATED`` good frames with that bit, ``STALE`` the times a
    segment went silent; every other kind counts frames, one kind per frame.
    """

    counts: np.ndarray  # (len(FaultKind), N + 1) int64
    first: dict[FaultKind, FaultRecord] = field(default_factory=dict)
    frames: int = 0  # frames ingested
    readings: int = 0  # good frames used (pressed readings and idle keep-alives)

    @classmethod
    def zeros(cls, n: int) -> "SkinDiagnostics":
        return cls(np.zeros((NUM_KINDS, n + 1), np.int64))

    def copy(self) -> "SkinDiagnostics":
        return SkinDiagnostics(self.counts.copy(), dict(self.first), self.frames, self.readings)

    def count(self, kind: FaultKind, segment: int | None = None) -> int:
        """Count of ``kind`` in total, or for layout index ``segment`` (-1: no segment)."""
        row = self.counts[int(kind)]
        return int(row.sum() if segment is None else row[segment])

    def by_kind(self) -> dict[str, int]:
        """Non-zero totals by kind name."""
        totals = self.counts.sum(axis=1)
        return {FaultKind(k).name: int(v) for k, v in enumerate(totals) if v}

    def by_segment(self, kind: FaultKind) -> np.ndarray:
        """Counts of ``kind`` per layout index (N,), without the no-segment column."""
        return self.counts[int(kind), :-1].copy()
