"""The counters monitor: the mapper's fault totals and the controller's saturation counters.

:class:`CounterMonitor` has no state and no event: both inputs are cumulative
upstream already, so it reads them when its metrics are asked for.
"""

from __future__ import annotations

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context

from drake_skin.controller.p_controller import NUM_STATUS, Status
from drake_skin.controller.skin_diagnostics import SkinDiagnostics
from drake_skin.run.monitors.monitor import Monitor
from drake_skin.signals import PORT_CONTROLLER_STATUS, PORT_SKIN_DIAGNOSTICS
from drake_skin.skin.frames import FaultKind

__all__ = ["CounterMonitor"]


class CounterMonitor(Monitor):
    """The mapper's fault totals and the controller's saturation counters.

    .. code-block:: text

                           ┌────────────────┐
      skin.diagnostics ───►│ CounterMonitor │   (no state: both inputs are
      controller.status ──►│                │    cumulative counters already)
                           └────────────────┘
    """

    def __init__(self, num_segments: int):
        super().__init__()
        self.diagnostics_input = self.DeclareAbstractInputPort(
            PORT_SKIN_DIAGNOSTICS, AbstractValue.Make(SkinDiagnostics.zeros(num_segments)))
        self.status_input = self.DeclareVectorInputPort(PORT_CONTROLLER_STATUS, NUM_STATUS)

    def metrics(self, context: Context) -> dict:
        """``{skin_faults: {frames, readings, total, by_kind}, controller: {...}}``."""
        context = self._own(context)
        out = {}
        if self.diagnostics_input.HasValue(context):
            d: SkinDiagnostics = self.diagnostics_input.Eval(context)
            by_kind = d.by_kind()
            faults = sum(v for k, v in by_kind.items() if k != FaultKind.OK.name)
            out["skin_faults"] = {"frames": int(d.frames), "readings": int(d.readings),
                                  "total": int(faults), "by_kind": by_kind}
        if self.status_input.HasValue(context):
            status = self.status_input.Eval(context)
            out["controller"] = {s.name.lower(): int(status[s]) for s in Status}
        return out
