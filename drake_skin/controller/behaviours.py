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

from drake_skin.controller.modes import BehaviourCommands
from drake_skin.controller.stage import Input, Output, Stage, Var
from drake_skin.signals import PORT_BEHAVIOUR_COMMAND, PORT_GRIPPER_REQUEST, PORT_HANDOVER_COMMAND

#: The inputs whose commands act, in this order within a tick.
_SOURCES = (PORT_BEHAVIOUR_COMMAND, PORT_HANDOVER_COMMAND)


class GripperBehaviour(Stage):
    """Turns gripper behaviour commands into a held gap request."""

    name = "gripper_behaviour"

    def __init__(self, *, open_gap: float, closed_gap: float = 0.0, period: float = 1e-3):
        self._open, self._closed = float(open_gap), float(closed_gap)
        self.period = period
        self.inputs = (Input(PORT_BEHAVIOUR_COMMAND, model=BehaviourCommands(), optional=True),
                       Input(PORT_HANDOVER_COMMAND, model=BehaviourCommands(), optional=True))
        # [requested gap, last seq acted on (behaviour.command), ... (handover.command)]
        self.state = (Var("request", self.initial_value()),)
        self.outputs = (Output(PORT_GRIPPER_REQUEST, size=1,
                               calc=lambda state, inputs, out: state["request"][:1]),)

    def initial_value(self) -> np.ndarray:
        """The state before any command: the open gap, no command acted on."""
        return np.array([self._open, 0.0, 0.0])

    def update(self, t, state, inputs) -> None:
        # The state starts as a copy of the pre-tick one: a tick without a new
        # command (nearly every tick) writes nothing.
        new = self.apply(state["request"], [inputs[name] for name in _SOURCES])
        if new is not None:
            state["request"] = new
    def apply(self, state: np.ndarray, sources) -> list[float] | None:
        """The new ``[gap, seq, seq]`` after the commands of ``sources``
        (``BehaviourCommands`` or None per input, in input order); None: unchanged."""
        new = None
        for k, value in enumerate(sources):
            commands = value.commands if value is not None else ()
            if not commands:
                continue
            last = (new or state)[1 + k]
            if not any(command.seq > last for command in commands):
                continue
            if new is None:
                new = state.tolist()
            for command in commands:
                if command.seq <= last:
                    continue
                if command.name == "gripper_close":
                    new[0] = self._closed
                elif command.name == "gripper_open":
                    new[0] = self._open
                new[1 + k] = command.seq
        return new
