"""The autonomy's stage, :class:`AutonomousMotion`, around the
:class:`~drake_skin.controller.autonomy.supervisor.AutonomyMachine`; it outputs
the phase's motion (``autonomy.velocity``), the event log, the status and the
recorded world contacts.
"""

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from drake_skin.controller.autonomy.config import AutonomyConfig
from drake_skin.controller.autonomy.state import AutonomyState
from drake_skin.controller.autonomy.supervisor import AutonomyMachine
from drake_skin.controller.stage import UNCHANGED, Input, Output, Stage, Var
from drake_skin.signals import (
    NUM_ROBOT_DOFS,
    PORT_AUTONOMY_EVENTS,
    PORT_AUTONOMY_STATUS,
    PORT_AUTONOMY_VELOCITY,
    PORT_MODES_MOTION,
    PORT_MODES_PHASE,
    PORT_RECORDED_CONTACTS,
    PORT_ROBOT_STATE,
    PORT_SKIN_CONTACTS,
    PORT_SKIN_MODES,
    SkinContacts,
)
from drake_skin.skin.layout import SkinLayout


class AutonomousMotion(Stage):
    """The task phase's autonomous motion with Obstacle Detection and Exploration.

    .. code-block:: text

                              ┌──────────────────┐
            modes.motion ────►│                  ├─► autonomy.velocity  (10) [q̇_arm; v; ω]
             modes.phase ────►│                  ├─► autonomy.events    tuple[AutonomyEvent]
    robot.state_measured ────►│ AutonomousMotion ├─► autonomy.status    [state, phase, events,
           skin.contacts ────►│                  │                       records]
              skin.modes ────►│                  ├─► autonomy.recorded_contacts
                              └──────────────────┘     tuple[WorldContact] (world frame)

    - ``modes.motion`` (abstract str) / ``modes.phase`` (1): the mode manager's
      current phase; a change starts the new phase's motion.  Unconnected: none.
    - ``skin.contacts``: the mapper's contacts (not held back: a collision or a
      tap is seen on the first tick the mapper reports it).
    - ``skin.modes`` (N): the per-segment modes (OBSTACLE / EXPLORE matter here).

    State: ``autonomy``, the :class:`AutonomyState` (an object, replaced on
    change); ``velocity`` (10) and ``status`` (4), numeric copies of its
    velocity and status for the state outputs.  A periodic unrestricted update
    every ``config.period`` advances them (a tick with nothing moving and no
    new phase changes nothing and reads only the phase inputs).  All outputs
    come from the state only, so they lag the inputs by one tick and form no
    algebraic loop.
    """

    name = "autonomous_motion"

    def __init__(self, plant: MultibodyPlant, layout: SkinLayout,
                 config: AutonomyConfig | None = None, *, pulse_max: float = 0.25,
                 model_instance: ModelInstanceIndex | str | None = None,
                 where: str = "<autonomy>"):
        self.machine = AutonomyMachine(plant, layout, config, pulse_max=pulse_max,
                                       model_instance=model_instance, where=where)
        self.config = self.machine.config
        self.period = self.machine.period
        n = layout.num_segments
        self.inputs = (Input(PORT_MODES_MOTION, model="", optional=True),
                       Input(PORT_MODES_PHASE, size=1, optional=True),
                       Input(PORT_ROBOT_STATE, size=2 * NUM_ROBOT_DOFS),
                       Input(PORT_SKIN_CONTACTS, model=SkinContacts.zeros(n)),
                       Input(PORT_SKIN_MODES, size=n))
        initial = self.machine.initial_state()
        self.state = (Var("autonomy", initial),
                      Var("velocity", np.array(initial.velocity, float)),
                      Var("status", np.array(_status(initial))))
        self.outputs = (
            Output(PORT_AUTONOMY_VELOCITY, state="velocity"),
            Output(PORT_AUTONOMY_EVENTS, model=(),
                   calc=lambda state, inputs, out: state["autonomy"].events),
            Output(PORT_AUTONOMY_STATUS, state="status"),
            Output(PORT_RECORDED_CONTACTS, model=(),
                   calc=lambda state, inputs, out: state["autonomy"].records))

    def update(self, t, state, inputs):
        old = state["autonomy"]
        autonomy = self.step(old, t, inputs)
        if autonomy is None:
            return UNCHANGED  # nothing moves, no new phase
        state["autonomy"] = autonomy
        if autonomy.velocity is not old.velocity and not np.array_equal(autonomy.velocity,
                                                                        old.velocity):
            state["velocity"] = autonomy.velocity
        status = _status(autonomy)
        if status != _status(old):
            state["status"] = status
        return None

    def step(self, old: AutonomyState, t: float, inputs) -> AutonomyState | None:
        """The state after one tick at time t; None when nothing moves and no phase
        starts (``old`` is not changed).

        ``inputs[name]``: the value of the input ``name`` (a dict of values, or
        the stage's input reader); ``modes.motion`` / ``modes.phase`` may be
        None (no phase).  The robot state, the contacts and the modes are read
        only when the tick does something.
        """
        motion = inputs[PORT_MODES_MOTION]
        phase = inputs[PORT_MODES_PHASE]
        motion = "" if motion is None else motion
        phase = -1 if phase is None else int(round(phase[0]))
        if self.machine.idle(old, motion, phase):
            return None
        x = inputs[PORT_ROBOT_STATE]
        contacts = inputs[PORT_SKIN_CONTACTS]
        modes = inputs[PORT_SKIN_MODES]
        # The simulator's copy of the state shares the context's AutonomyState (its
        # deepcopy is itself): update a copy.
        autonomy = old.copy()
        self.machine.advance(autonomy, t, motion, phase, x, contacts, modes)
        return autonomy


def _status(s: AutonomyState) -> list[float]:
    """The ``autonomy.status`` value: ``[state, phase, events, records]``."""
    return [float(s.mode), float(s.phase), float(len(s.events)), float(len(s.records))]


__all__ = ["AutonomousMotion"]
