"""The task monitor: how well the held pose was held while the skin moved the arm.

:class:`TaskMonitor` has no state and no event: the task stage's
``task.status`` keeps its largest pose error and give-way offset already
(:class:`~drake_skin.controller.task_hold.TaskState`), so the monitor reads them
when its metrics are asked for.  It is wired only when the scenario holds a
task (``task.enabled``).
"""

from __future__ import annotations

from pydrake.systems.framework import Context

from drake_skin.controller.task_hold import NUM_TASK_STATE, TaskState
from drake_skin.run.monitors.monitor import Monitor
from drake_skin.signals import PORT_TASK_STATUS

__all__ = ["TaskMonitor"]


class TaskMonitor(Monitor):
    """The held body's largest position and angle error, and how far it gave way.

    .. code-block:: text

                      ┌─────────────┐
      task.status ───►│ TaskMonitor │   (no state: the status is cumulative already)
                      └─────────────┘
    """

    def __init__(self):
        super().__init__()
        self.status_input = self.DeclareVectorInputPort(PORT_TASK_STATUS, NUM_TASK_STATE)

    def metrics(self, context: Context) -> dict:
        """``max_drift_m`` / ``max_drift_angle_rad``: the largest distance and angle of
        the held body from its pose at the start, at a control tick;
        ``max_position_error_m`` / ``max_angle_error_rad``: the largest distance and
        angle between the held body's measured pose and its target at a control tick
        (the target moves only by giving way); ``max_offset_m`` /
        ``max_offset_angle_rad``: how far the target gave way from the start pose;
        ``scaled_ticks``: the ticks whose joint velocity was scaled down to the
        velocity limits."""
        status = self.status_input.Eval(self._own(context))
        return {
            "max_drift_m": float(status[TaskState.PEAK_DRIFT]),
            "max_drift_angle_rad": float(status[TaskState.PEAK_DRIFT_ANGLE]),
            "max_position_error_m": float(status[TaskState.PEAK_POSITION_ERROR]),
            "max_angle_error_rad": float(status[TaskState.PEAK_ANGLE_ERROR]),
            "max_offset_m": float(status[TaskState.PEAK_OFFSET]),
            "max_offset_angle_rad": float(status[TaskState.PEAK_OFFSET_ANGLE]),
            "scaled_ticks": int(status[TaskState.SCALED_TICKS]),
        }
