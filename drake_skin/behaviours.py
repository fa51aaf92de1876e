"""Behaviours triggered by the mode machine (and the hand-over): for now, the gripper.

.. code-block:: text

                        ┌────────────────────┐
    behaviour.command ─►│ GripperBehaviour   ├─► gripper.request (finger gap [m])
     handover.command ─►│                    │
       (optional)       └────────────────────┘

Acts once on each behaviour command's ``seq`` (per source: each input has its
own sequence numbers): ``gripper_close`` requests the closed gap (the fingers
stop on whatever is between them), ``gripper_open`` the open gap.  Within one
tick the mode manager's commands are applied first, then the hand-over's.  The
request is state, so it holds between commands.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from drake_skin.modes import BehaviourCommands


class GripperBehaviour(LeafSystem):
    """Turns gripper behaviour commands into a held gap request."""

    def __init__(self, *, open_gap: float, closed_gap: float = 0.0, period: float = 1e-3):
        super().__init__()
        self._open, self._closed = float(open_gap), float(closed_gap)
        # State: [requested gap, last seq acted on (behaviour.command),
        #         last seq acted on (handover.command)].
        self._state = self.DeclareDiscreteState(np.array([self._open, 0.0, 0.0]))
        self.command_input = self.DeclareAbstractInputPort(
            "behaviour.command", AbstractValue.Make(BehaviourCommands()))
        self.handover_input = self.DeclareAbstractInputPort(
            "handover.command", AbstractValue.Make(BehaviourCommands()))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._on_tick)
        self.request_output = self.DeclareVectorOutputPort(
            "gripper.request", 1, self._calc_request,
            prerequisites_of_calc={self.xd_ticket()})

    def _on_tick(self, context, discrete_state):
        gap, *last = context.get_discrete_state(self._state).get_value()
        for k, port in enumerate((self.command_input, self.handover_input)):
            if not port.HasValue(context):
                continue
            for command in port.Eval(context).since(int(last[k])):
                if command.name == "gripper_close":
                    gap = self._closed
                elif command.name == "gripper_open":
                    gap = self._open
                last[k] = command.seq
        discrete_state.set_value(self._state, [gap, *last])

    def _calc_request(self, context, output):
        output.SetAtIndex(0, context.get_discrete_state(self._state).get_value()[0])
