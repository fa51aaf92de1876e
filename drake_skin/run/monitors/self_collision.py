"""The self-collision monitor: how close the guard let the robot's links come.

:class:`SelfCollisionMonitor` has no state and no event: the guard's
``self_collision.status`` keeps its smallest predicted distance and its
counters already, so the monitor reads them when its metrics are asked for.
"""

from __future__ import annotations

from pydrake.systems.framework import Context

from drake_skin.controller.self_collision.guard_tick import NUM_GUARD_STATUS, GuardStatus
from drake_skin.run.monitors.monitor import Monitor, _float
from drake_skin.signals import PORT_SELF_COLLISION_STATUS

__all__ = ["SelfCollisionMonitor"]


class SelfCollisionMonitor(Monitor):
    """The guard's smallest link-pair distance and how often it stepped in.

    .. code-block:: text

                                ┌──────────────────────┐
      self_collision.status ───►│ SelfCollisionMonitor │   (no state: the status
                                └──────────────────────┘    is cumulative already)
    """

    def __init__(self):
        super().__init__()
        self.status_input = self.DeclareVectorInputPort(PORT_SELF_COLLISION_STATUS,
                                                        NUM_GUARD_STATUS)

    def metrics(self, context: Context) -> dict:
        """``min_distance_m``: the smallest link-pair distance the guard predicted for
        the commands it issued (None: no pair ever came within its query range,
        d_min plus the tracking error's slack); the ticks it scaled the command
        down, held it, or held it on a non-finite input."""
        status = self.status_input.Eval(self._own(context))
        return {
            "min_distance_m": _float(status[GuardStatus.LOWEST_DISTANCE]),
            "scaled_ticks": int(status[GuardStatus.SCALED_TICKS]),
            "held_ticks": int(status[GuardStatus.HELD_TICKS]),
            "fault_ticks": int(status[GuardStatus.FAULT_TICKS]),
        }
