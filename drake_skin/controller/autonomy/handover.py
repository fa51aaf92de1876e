"""Grasp and hand-over (paper 4.2): the robot wriggles the object, the user wriggles back.

The paper's dialogue, after the grasp pattern (left-right-left-right on the pads
within one second) has closed the gripper:

1. the robot tells the user that it is ready to hand the object over by
   *moving the object left-right-left-right in one second*;
2. the user takes the object and tells the robot that he or she holds it by
   *wriggling it left-right-left-right in one second between the fingers*;
3. the robot opens the gripper.

:class:`HandoverBehaviour` runs this dialogue from the skin alone:

- **grasped**: after a ``gripper_close`` behaviour command, both pads report a
  pressure of at least ``grip_pressure`` and the fingers are at rest (speed
  below ``finger_rest_speed``) for ``settle`` seconds (pressures and speed
  low-passed with ``filter_time``: a closed gripper chatters);
- **ready wriggle**: ``ready_delay`` later, a wrist joint oscillates
  ``q(τ) = A sin³(2π f τ)`` for ``cycles / f`` seconds (:func:`wriggle_profile`;
  the cube makes velocity *and* acceleration start and end at zero, so the
  controller's limits do not distort it; its extremes are exactly ±A at
  τ = (2k + 1) / (4f), i.e. left-right-left-right in one second for f = 2 Hz);
- **listening**: after ``quiet`` seconds (the baseline ``d0`` of the pad load
  difference ``d = p_left - p_right`` is the mean over the quiet time), a
  *load event* happens when ``d - d0`` passes ``+threshold`` (the object pushed
  toward the left pad) or ``-threshold`` (toward the right pad) with the
  opposite sign of the previous event.  ``alternations`` successive events
  within ``window`` seconds (first to last) are the user's wriggle;
- **release**: a ``gripper_open`` behaviour command on ``handover.command``
  (its own sequence numbers), then idle again.  A ``gripper_open`` from
  elsewhere (the ``modes.command`` port) aborts the dialogue at any step.

The pure logic is :class:`HandoverMachine`; :class:`HandoverBehaviour` is the
stage around it.  The settings are
:class:`~drake_skin.controller.autonomy.config.HandoverConfig`.
"""

import math
from typing import NamedTuple

import numpy as np

from drake_skin.checks import check_config
from drake_skin.controller.autonomy.config import HandoverConfig
from drake_skin.controller.modes import BehaviourCommand, BehaviourCommands
from drake_skin.controller.stage import Input, Output, Stage, Var
from drake_skin.errors import ConfigError
from drake_skin.signals import (
    ARM_JOINTS,
    FINGER_SLICE,
    NUM_ARM_JOINTS,
    NUM_ROBOT_DOFS,
    PORT_BEHAVIOUR_COMMAND,
    PORT_HANDOVER_COMMAND,
    PORT_HANDOVER_EVENTS,
    PORT_HANDOVER_STATUS,
    PORT_HANDOVER_VELOCITY,
    PORT_ROBOT_STATE,
    PORT_SKIN_CONTACTS,
    SkinContacts,
)
from drake_skin.skin.layout import SkinLayout

NUM_AUTONOMY_VELOCITY = NUM_ARM_JOINTS + 2

# Stages of the dialogue (the first entry of handover.status).
IDLE, CLOSING, GRASPED, WRIGGLING, LISTENING, RELEASING = range(6)
STAGE_NAMES = ("idle", "closing", "grasped", "wriggling", "listening", "releasing")


def wriggle_profile(tau: float, amplitude: float, frequency: float,
                    duration: float) -> tuple[float, float]:
    """Offset and velocity ``(q, q̇)`` of the wriggle ``A sin³(2π f τ)`` at time ``tau``.

    Zero outside ``[0, duration]``.  Velocity and acceleration are zero at both
    ends (for a whole number of half cycles), so a rate- and
    acceleration-limited controller follows it without a jump.
    """
    if not 0.0 <= tau <= duration:
        return 0.0, 0.0
    w = 2.0 * math.pi * frequency
    s, c = math.sin(w * tau), math.cos(w * tau)
    return amplitude * s ** 3, 3.0 * amplitude * w * s * s * c


class HandoverEvent(NamedTuple):
    """One step of the dialogue."""

    time: float  # [s]
    kind: str  # "grasped", "ready_wriggle", "listening", "load", "user_wriggle",
    # "gripper_open", "released", "aborted"
    detail: str


_ZERO_VELOCITY = np.zeros(NUM_AUTONOMY_VELOCITY)
_ZERO_VELOCITY.setflags(write=False)


class HandoverState:
    """The dialogue's state.

    Copy-on-write: :class:`HandoverBehaviour` copies it (:meth:`copy`) once per
    tick and never modifies one stored in a context, so Drake's copies of the
    abstract state (``deepcopy``) share it.  Its members are only ever replaced
    (the arrays and tuples are never modified in place), so a copy shares them.
    """

    def __init__(self):
        self.stage = IDLE
        self.since = 0.0  # [s] when the stage (or its current condition) began
        self.last_seq = 0  # last behaviour.command seq looked at
        self.next_seq = 1  # seq of the next command we issue
        self.commands: tuple[BehaviourCommand, ...] = ()
        self.command_value = BehaviourCommands()  # BehaviourCommands(commands)
        self.events: tuple[HandoverEvent, ...] = ()
        self.velocity = _ZERO_VELOCITY  # read-only (10,); the wriggle's is a new array
        self.held_since: float | None = None
        self.baseline_sum = 0.0
        self.baseline_n = 0
        self.baseline = 0.0
        self.load_times: tuple[float, ...] = ()
        self.last_sign = 0
        self.low_passed = (0.0, 0.0, 0.0)  # low-passed (p_left, p_right, gap rate)

    @property
    def filtered(self) -> np.ndarray:
        """(3,) the low-passed ``[p_left, p_right, gap rate]``."""
        return np.array(self.low_passed)

    def copy(self) -> "HandoverState":
        other = object.__new__(HandoverState)
        other.__dict__.update(self.__dict__)
        return other

    def __deepcopy__(self, memo) -> "HandoverState":
        return self  # shared: never modified once stored in a context (see above)


class HandoverMachine:
    """The pure dialogue logic (no Drake): :meth:`advance` once per control tick."""

    def __init__(self, config: HandoverConfig, layout: SkinLayout, period: float = 1e-3):
        self.config = config
        self.period = float(period)
        item = "autonomy.handover"
        check_config(config, where=item)
        try:
            self.left = layout.index_of_id(int(config.left_pad))
            self.right = layout.index_of_id(int(config.right_pad))
        except ValueError as exc:
            raise ConfigError(str(exc), item=item, field="left_pad/right_pad") from None
        if config.wriggle.joint not in ARM_JOINTS:
            raise ConfigError(f"must be one of {', '.join(ARM_JOINTS)}, got "
                              f"{config.wriggle.joint!r}", item=item, field="wriggle.joint")
        self.joint = ARM_JOINTS.index(config.wriggle.joint)
        if config.alternations < 2:
            raise ConfigError(f"must be >= 2, got {config.alternations}", item=item,
                              field="alternations")
        # The fingers' joint rates in the measured state [q; v].
        self._finger_rates = slice(NUM_ROBOT_DOFS + FINGER_SLICE.start,
                                   NUM_ROBOT_DOFS + FINGER_SLICE.stop)
        # The low-pass filter's gain per tick.
        self._gain = (min(1.0, self.period / config.filter_time) if config.filter_time > 0
                      else 1.0)

    def initial_state(self) -> HandoverState:
        return HandoverState()

    def pad_pressures(self, contacts: SkinContacts) -> tuple[float, float]:
        """``(p_left, p_right)`` [N]; 0 for a pad that is inactive, stale or faulted."""
        active, stale, fault = contacts.active, contacts.stale, contacts.fault
        left, right = self.left, self.right
        return (float(contacts.pressure[left])
                if active[left] and not stale[left] and not fault[left] else 0.0,
                float(contacts.pressure[right])
                if active[right] and not stale[right] and not fault[right] else 0.0)

    def advance(self, state: HandoverState, t: float, contacts: SkinContacts,
                behaviours: BehaviourCommands, x: np.ndarray) -> None:
        """Update ``state`` in place for the tick at time ``t``."""
        c = self.config
        state.velocity = _ZERO_VELOCITY
        commands = behaviours.commands  # oldest first: only the last can be new if none is
        if commands and commands[-1].seq > state.last_seq:
            for command in behaviours.since(state.last_seq):
                state.last_seq = command.seq
                if command.name == "gripper_close":
                    if state.stage == IDLE:
                        self._enter(state, t, CLOSING)
                elif command.name == "gripper_open" and state.stage not in (IDLE, RELEASING):
                    self._log(state, t, "aborted",
                              f"gripper_open #{command.seq} ({command.source})")
                    self._enter(state, t, IDLE)
        # The fingers' opening rate (signed: the chatter averages out).
        raw_left, raw_right = self.pad_pressures(contacts)
        raw_rate = sum(x[self._finger_rates].tolist())  # as np.sum: in order
        gain = self._gain
        f_left, f_right, f_rate = state.low_passed
        p_left = f_left + gain * (raw_left - f_left)
        p_right = f_right + gain * (raw_right - f_right)
        rate = f_rate + gain * (raw_rate - f_rate)
        state.low_passed = (p_left, p_right, rate)
        finger_speed = abs(rate)
        held = min(p_left, p_right) >= c.grip_pressure
        if state.stage == CLOSING:
            if held and finger_speed < c.finger_rest_speed:
                state.held_since = t if state.held_since is None else state.held_since
                if t - state.held_since >= c.settle - 1e-9:
                    self._log(state, t, "grasped",
                              f"pads {p_left:.1f} N / {p_right:.1f} N")
                    self._enter(state, t, GRASPED)
            else:
                state.held_since = None
        elif state.stage == GRASPED:
            if not held:
                self._log(state, t, "aborted", "the object slipped out before the wriggle")
                self._enter(state, t, IDLE)
            elif t - state.since >= c.ready_delay - 1e-9:
                w = c.wriggle
                self._log(state, t, "ready_wriggle",
                          f"{w.joint} ±{w.amplitude:g} rad at {w.frequency:g} Hz, "
                          f"{w.cycles:g} cycles")
                self._enter(state, t, WRIGGLING)
        if state.stage == WRIGGLING:
            w = c.wriggle
            tau = t - state.since
            if tau > w.duration + 1e-9:
                self._enter(state, t, LISTENING)
                state.baseline_sum, state.baseline_n = 0.0, 0
                state.load_times, state.last_sign = (), 0
            else:
                state.velocity = np.zeros(NUM_AUTONOMY_VELOCITY)
                state.velocity[self.joint] = wriggle_profile(tau, w.amplitude, w.frequency,
                                                             w.duration)[1]
        elif state.stage == LISTENING:
            self._listen(state, t, p_left - p_right, held)
        elif state.stage == RELEASING and (max(p_left, p_right) < c.grip_pressure
                                           or t - state.since >= c.release_timeout):
            self._log(state, t, "released", f"pads {p_left:.1f} N / {p_right:.1f} N")
            self._enter(state, t, IDLE)

    def _listen(self, state: HandoverState, t: float, d: float, held: bool) -> None:
        c = self.config
        if t - state.since < c.quiet - 1e-9:
            state.baseline_sum += d
            state.baseline_n += 1
            return
        if state.baseline_n:
            state.baseline = state.baseline_sum / state.baseline_n
            state.baseline_n = 0
            self._log(state, t, "listening", f"baseline p_left - p_right = "
                                             f"{state.baseline:.2f} N")
        if not held and not (state.load_times and t - state.load_times[-1] < c.window):
            return  # a pad may unload while wriggled; otherwise wait for a firm hold
        dev = d - state.baseline
        sign = 1 if dev >= c.threshold else (-1 if dev <= -c.threshold else 0)
        if sign == 0 or sign == state.last_sign:
            return
        state.last_sign = sign
        times = (*state.load_times, t)
        times = tuple(x for x in times if t - x <= c.window + 1e-9)
        state.load_times = times
        self._log(state, t, "load", f"{'left' if sign > 0 else 'right'} pad "
                                    f"({dev:+.1f} N), {len(times)} in the window")
        if len(times) >= c.alternations:
            self._log(state, t, "user_wriggle",
                      f"{len(times)} alternating loads in {times[-1] - times[0]:.2f} s")
            command = BehaviourCommand(state.next_seq, "gripper_open", t, "handover")
            state.next_seq += 1
            state.commands = (*state.commands, command)[-8:]
            state.command_value = BehaviourCommands(state.commands)
            self._log(state, t, "gripper_open", f"#{command.seq}")
            self._enter(state, t, RELEASING)

    def _enter(self, state: HandoverState, t: float, stage: int) -> None:
        state.stage, state.since, state.held_since = stage, t, None

    def _log(self, state: HandoverState, t: float, kind: str, detail: str) -> None:
        state.events = (*state.events, HandoverEvent(t, kind, detail))


class HandoverBehaviour(Stage):
    """The hand-over dialogue as a stage; outputs from state only.

    .. code-block:: text

                              ┌───────────────────┐
           skin.contacts ────►│                   ├─► handover.velocity (10) the wriggle
       behaviour.command ────►│ HandoverBehaviour ├─► handover.command  BehaviourCommands
    robot.state_measured ────►│                   ├─► handover.events   tuple[HandoverEvent]
                              └───────────────────┘─► handover.status   [stage, loads]

    - ``skin.contacts``: the mapper's :class:`SkinContacts` (pad pressures).
    - ``behaviour.command``: the mode manager's behaviour commands (to see the
      grasp's ``gripper_close``, or an outside ``gripper_open``).
    - ``handover.velocity``: ``[q̇_arm (8); v; ω]`` added to the autonomous motion.
    - ``handover.command``: ``gripper_open`` with this stage's own sequence
      numbers, for :class:`~drake_skin.controller.behaviours.GripperBehaviour`.

    State: ``handover``, the :class:`HandoverState` (an object, replaced every
    tick); ``velocity`` (10) and ``status`` (2), numeric copies of its velocity
    and status for the state outputs.  A periodic unrestricted update every
    ``period`` advances them.
    """

    name = "handover"

    def __init__(self, config: HandoverConfig, layout: SkinLayout, *, period: float = 1e-3):
        self.machine = HandoverMachine(config, layout, period)
        self.period = period
        n = layout.num_segments
        self.inputs = (Input(PORT_SKIN_CONTACTS, model=SkinContacts.zeros(n)),
                       Input(PORT_BEHAVIOUR_COMMAND, model=BehaviourCommands()),
                       Input(PORT_ROBOT_STATE, size=2 * NUM_ROBOT_DOFS))
        initial = self.machine.initial_state()
        self.state = (Var("handover", initial),
                      Var("velocity", np.array(initial.velocity, float)),
                      Var("status", np.array(_status(initial))))
        self.outputs = (
            Output(PORT_HANDOVER_VELOCITY, state="velocity"),
            Output(PORT_HANDOVER_COMMAND, model=BehaviourCommands,
                   calc=lambda state, inputs, out: state["handover"].command_value),
            Output(PORT_HANDOVER_EVENTS, model=(),
                   calc=lambda state, inputs, out: state["handover"].events),
            Output(PORT_HANDOVER_STATUS, state="status"))

    def update(self, t, state, inputs) -> None:
        old = state["handover"]
        handover = self.step(old, t, inputs[PORT_SKIN_CONTACTS],
                             inputs[PORT_BEHAVIOUR_COMMAND], inputs[PORT_ROBOT_STATE])
        state["handover"] = handover
        if handover.velocity is not old.velocity:
            state["velocity"] = handover.velocity
        if handover.stage != old.stage or len(handover.load_times) != len(old.load_times):
            state["status"] = _status(handover)

    def step(self, old: HandoverState, t: float, contacts, behaviour, x) -> HandoverState:
        """The state after one tick at time t (``old`` is not changed)."""
        # The simulator's copy of the state shares the context's HandoverState (its
        # deepcopy is itself): update a copy.
        handover = old.copy()
        self.machine.advance(handover, t, contacts, behaviour, x)
        return handover


def _status(state: HandoverState) -> list[float]:
    """The ``handover.status`` value: ``[stage, load events in the window]``."""
    return [float(state.stage), float(len(state.load_times))]


def handover_events_to_dicts(events) -> list[dict]:
    """The dialogue's events as JSON-ready dicts ``{time, kind, detail}``."""
    return [{"time": float(e.time), "kind": e.kind, "detail": e.detail} for e in events]


__all__ = [
    "STAGE_NAMES", "HandoverBehaviour", "HandoverEvent",
    "HandoverMachine", "HandoverState",
    "handover_events_to_dicts", "wriggle_profile",
]
