"""Per-segment interaction modes: set by the tactile alphabet, commands and task phases.

Every skin segment has its own :class:`~drake_skin.signals.Mode` (paper section
4).  Modes change from three sources (paper 4.2 and 4.5), applied in this order
within one control tick:

1. **task phases** (:class:`~drake_skin.controller.config.PhaseConfig`): at a
   phase's start time its mode assignment is applied (``{links: {platform:
   OBSTACLE}, default: PUSH}``); its ``motion`` names the autonomous motion later
   stages run;
2. **commands** on the ``modes.command`` port (Python API, keyboard):
   :class:`SetMode` and behaviour commands such as ``("gripper_close",)``;
3. **the tactile alphabet** (:mod:`drake_skin.controller.alphabet`): recognised symbols.

A later source overrides an earlier one; a phase only acts at its start, so a
user can re-set modes during a phase.  Initial modes (default): every segment
PUSH, the gripper pads OFF -- they carry no motion and are watched by the
grasp pattern.

**Motion hold-back.**  A tap must move the robot as little as possible, so
``skin.motion_contacts`` passes a segment's contact to the motion stage only
after its press has lasted longer than the pulse length (``alphabet.pulse[1]``,
0.25 s by default); until then the segment reads as inactive.  Once passed it
stays passed until release.  A tap therefore never reaches the motion stage; a
sustained press arrives 0.25 s late.  Exception: segments in a mode listed in
``ModeManagerConfig.immediate_modes`` (default OBSTACLE and EXPLORE) pass at
once -- a collision must be reacted to without delay, and stopping on a tap is
harmless.

Pure logic (:class:`ModeMachine`, :func:`hold_back`) sits beside the stage
(:class:`ModeManager`) and is tested directly.  The settings
(``ModeManagerConfig``, its phases and mode assignments) live in
:mod:`drake_skin.controller.config`.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from drake_skin.controller.alphabet import (
    BEHAVIOUR_COMMANDS,
    EPS,
    Symbol,
    TapRecognizer,
    parse_mode,
)
from drake_skin.controller.config import ModeAssignment, ModeManagerConfig, ModeName, PhaseConfig
from drake_skin.controller.stage import UNCHANGED, Input, Output, Stage, Var
from drake_skin.errors import ConfigError
from drake_skin.signals import (
    PORT_BEHAVIOUR_COMMAND,
    PORT_MODES_COMMAND,
    PORT_MODES_EVENTS,
    PORT_MODES_MOTION,
    PORT_MODES_PHASE,
    PORT_MOTION_CONTACTS,
    PORT_SKIN_CONTACTS,
    PORT_SKIN_MODES,
    Mode,
    SkinContacts,
)
from drake_skin.skin.layout import SkinLayout

# Kinds of ModeEvent.
EVENT_SYMBOL = "symbol"  # a recognised pattern (detail: its name)
EVENT_REJECTED = "rejected"  # a near miss or cancelled sequence (detail: why)
EVENT_MODE = "mode"  # segments changed mode (detail: "OLD -> NEW (source)")
EVENT_COMMAND = "command"  # a command from the modes.command port was applied
EVENT_COMMAND_REJECTED = "command_rejected"  # ... or could not be applied (detail: why)
EVENT_BEHAVIOUR = "behaviour"  # a behaviour command was issued (detail: "name #seq (source)")
EVENT_PHASE = "phase"  # a task phase started or the last one ended
EVENT_OVERFLOW = "overflow"  # the log is full; later events are dropped

BEHAVIOUR_HISTORY = 16  # behaviour commands kept on the behaviour.command output


# --------------------------------------------------------------------------- values


@dataclass(frozen=True)
class SetMode:
    """Command: set ``mode`` on segments (ids, or "all") and/or a link or group (or "all")."""

    mode: Mode
    segments: tuple[int, ...] | str = ()
    link: str = ""

    def __post_init__(self):
        object.__setattr__(self, "mode", parse_mode(self.mode))
        if isinstance(self.segments, str):
            if self.segments != "all":
                raise ValueError(f"segments must be ids or 'all' (got {self.segments!r})")
        else:
            object.__setattr__(self, "segments",
                               tuple(int(i) for i in np.atleast_1d(self.segments)))
        if not self.segments and not self.link:
            raise ValueError("SetMode needs segments or link")


class ModeEvent(NamedTuple):
    """One entry of the event log."""

    time: float  # [s]
    kind: str  # one of the EVENT_* kinds
    segments: tuple[int, ...]  # segment ids involved
    detail: str


@dataclass(frozen=True)
class BehaviourCommand:
    """A robot behaviour to perform once (act on each ``seq`` once)."""

    seq: int  # 1, 2, 3, ... in the order issued
    name: str  # one of alphabet.BEHAVIOUR_COMMANDS, e.g. "gripper_close"
    time: float  # [s] when issued
    source: str  # "alphabet:<pattern>" or "command"
    segments: tuple[int, ...] = ()  # segment ids that triggered it


@dataclass(frozen=True)
class BehaviourCommands:
    """The ``behaviour.command`` value: the last few behaviour commands, oldest first.

    Downstream keeps the last ``seq`` it acted on and acts on :meth:`since` it.
    """

    commands: tuple[BehaviourCommand, ...] = ()

    @property
    def latest(self) -> BehaviourCommand | None:
        return self.commands[-1] if self.commands else None

    def since(self, seq: int) -> tuple[BehaviourCommand, ...]:
        """The commands with a sequence number above ``seq``."""
        return tuple(c for c in self.commands if c.seq > seq)


_NO_BEHAVIOURS = BehaviourCommands()


class ModeState:
    """The mode machine's abstract state.

    Copy-on-write: :class:`ModeManager` copies it (:meth:`copy`) once per tick
    and never mutates one stored in a context, so Drake's copies of the
    abstract state (``deepcopy``) share it.  :meth:`ModeMachine.advance` mutates
    the state it is given; :meth:`ModeMachine.step` copies first.  The machine
    never modifies ``modes`` or ``passed`` in place (it replaces them).
    """

    __slots__ = ("all_passed", "behaviour_value", "behaviours", "events", "last_commands",
                 "modes", "motion", "next_phase", "next_seq", "passed", "phase", "recognizer",
                 "source")

    def __init__(self, modes: np.ndarray, recognizer: TapRecognizer, motion: SkinContacts):
        self.modes = modes  # (N,) int Mode values
        self.recognizer = recognizer
        # Held-back contacts of the last tick (replaced, never mutated; read-only once
        # set by advance, and then possibly the input contacts themselves).
        self.motion = motion
        self.phase = -1  # current phase index (-1: none)
        self.next_phase = 0  # index of the next phase to start
        self.last_commands: tuple = ()  # the command port's value last tick
        self.behaviours: tuple[BehaviourCommand, ...] = ()
        self.behaviour_value = _NO_BEHAVIOURS  # BehaviourCommands(behaviours)
        self.next_seq = 1
        self.events: tuple[ModeEvent, ...] = ()
        # The last advance's pass mask of the hold-back (None before the first), whether
        # it passes every segment, and the contacts it was given.
        self.passed: np.ndarray | None = None
        self.all_passed = False
        self.source: SkinContacts | None = None

    def copy(self) -> "ModeState":
        other = self._shallow()
        other.modes = self.modes.copy()
        other.recognizer = self.recognizer.copy()
        return other

    def _shallow(self) -> "ModeState":
        """A copy sharing every member (the modes and the recognizer too)."""
        other = object.__new__(ModeState)
        other.all_passed, other.behaviour_value = self.all_passed, self.behaviour_value
        other.behaviours, other.events = self.behaviours, self.events
        other.last_commands, other.modes, other.motion = self.last_commands, self.modes, self.motion
        other.next_phase, other.next_seq = self.next_phase, self.next_seq
        other.passed, other.phase = self.passed, self.phase
        other.recognizer, other.source = self.recognizer, self.source
        return other

    def __copy__(self) -> "ModeState":
        return self

    def __deepcopy__(self, memo) -> "ModeState":
        return self  # shared: never mutated once stored in a context (see above)


# --------------------------------------------------------------------------- logic


def hold_back(contacts: SkinContacts, passed: np.ndarray) -> SkinContacts:
    """``contacts`` with every segment not in ``passed`` made inactive and zeroed.

    Stale, fault and stamp are kept as they are.
    """
    c = contacts
    out = SkinContacts(c.active.copy(), c.point.copy(), c.normal.copy(), c.force.copy(),
                       c.pressure.copy(), c.lam_alpha.copy(), c.stale.copy(), c.fault.copy(),
                       c.stamp.copy())
    blocked = ~np.asarray(passed, bool)
    if np.count_nonzero(blocked & out.active):
        out.active &= ~blocked
        for name in ("point", "normal", "force", "pressure", "lam_alpha"):
            getattr(out, name)[blocked] = 0.0
    elif np.count_nonzero(blocked):  # inactive rows are zero by contract; make sure of it
        out.pressure[blocked] = 0.0
        out.force[blocked] = 0.0
    return out


def _frozen(contacts: SkinContacts) -> SkinContacts:
    """``contacts`` with its arrays made read-only (a state value, shared on outputs)."""
    for array in contacts.__dict__.values():
        array.setflags(write=False)
    return contacts


def resolve_phase_starts(phases: Sequence[PhaseConfig], *,
                         where: str = "<modes>") -> tuple[np.ndarray, float]:
    """Start time of every phase, and the end of the last one (inf if open).

    Raises :class:`ConfigError` when a phase has no start (and the previous no
    duration), a time is negative or not finite, or starts do not increase.
    """
    starts = []
    for k, phase in enumerate(phases):
        item = f"phases[{k}] ({phase.name})" if phase.name else f"phases[{k}]"
        if phase.start is not None:
            start = float(phase.start)
        elif k == 0:
            start = 0.0
        elif phases[k - 1].duration is not None:
            start = starts[-1] + float(phases[k - 1].duration)
        else:
            raise ConfigError("needs a start, or the previous phase a duration", where=where,
                              item=item, field="start")
        if not (math.isfinite(start) and start >= 0.0):
            raise ConfigError(f"must be a finite time >= 0 (got {start})", where=where,
                              item=item, field="start")
        if starts and not start > starts[-1]:
            raise ConfigError(f"starts at {start} s, not after the previous phase "
                              f"({starts[-1]} s)", where=where, item=item, field="start")
        if phase.duration is not None and not (math.isfinite(phase.duration)
                                               and phase.duration > 0.0):
            raise ConfigError(f"must be > 0 (got {phase.duration})", where=where, item=item,
                              field="duration")
        starts.append(start)
    end = math.inf
    if phases and phases[-1].duration is not None:
        end = starts[-1] + float(phases[-1].duration)
    return np.asarray(starts, float), end


class ModeMachine:
    """The pure mode state machine over one layout (no Drake systems involved).

    ``initial_state()`` gives the state at t = 0; ``step(state, t, contacts,
    commands)`` returns the state after the tick at time ``t`` (a new object; the
    argument is not modified).
    """

    def __init__(self, layout: SkinLayout, config: ModeManagerConfig | None = None, *,
                 where: str = "<modes>"):
        self.layout = layout
        self.config = config = config if config is not None else ModeManagerConfig()
        self.where = where
        n = layout.num_segments
        if not (math.isfinite(config.period) and config.period > 0.0):
            raise ConfigError(f"must be > 0 (got {config.period})", where=where,
                              item="modes", field="period")
        if config.max_events < 1:
            raise ConfigError(f"must be >= 1 (got {config.max_events})", where=where,
                              item="modes", field="max_events")
        self._recognizer = TapRecognizer(config.alphabet, layout.links, where=where)
        self.alphabet = self._recognizer.alphabet
        self._links = np.asarray(layout.links, dtype=object)
        self._groups = config.alphabet.groups
        self._initial = self._compile_assignment(config.initial, "initial")
        self._phase_assignments = [
            self._compile_assignment(p.modes, f"phases[{k}] ({p.name})")
            for k, p in enumerate(config.phases)]
        self.phase_starts, self.phase_end = resolve_phase_starts(config.phases, where=where)
        self._phase_starts = self.phase_starts.tolist()
        self._num_phases = len(config.phases)
        immediate = np.zeros(len(Mode), bool)
        for name in config.immediate_modes:
            try:
                immediate[parse_mode(name)] = True
            except ValueError as exc:
                raise ConfigError(str(exc), where=where, item="modes",
                                  field="immediate_modes") from None
        self._immediate = immediate
        self._zeros = SkinContacts.zeros(n)

    @property
    def num_segments(self) -> int:
        return self.layout.num_segments

    # ---- name resolution

    def link_mask(self, name: str) -> np.ndarray | None:
        """Segments on a link or an alphabet group ("all": every segment); None if unknown."""
        if name == "all":
            return np.ones(self.num_segments, bool)
        if name in self._groups:
            return np.isin(self._links, np.asarray(self._groups[name], dtype=object))
        if name in self.layout.links:
            return self._links == name
        return None

    def _compile_assignment(self, assignment: ModeAssignment,
                            item: str) -> list[tuple[np.ndarray, Mode]]:
        def mode_of(name: ModeName, fld: str) -> Mode:
            try:
                return parse_mode(name)
            except ValueError as exc:
                raise ConfigError(str(exc), where=self.where, item=item, field=fld) from None

        steps = []
        if assignment.default != "":
            steps.append((np.ones(self.num_segments, bool), mode_of(assignment.default,
                                                                    "default")))
        for link, name in assignment.links.items():
            mask = self.link_mask(link)
            if mask is None:
                raise ConfigError(f"{link!r} is neither a link of the layout nor a group",
                                  where=self.where, item=item, field=f"links.{link}")
            steps.append((mask, mode_of(name, f"links.{link}")))
        for key, name in assignment.segments.items():
            try:
                index = self.layout.index_of_id(int(key))
            except ValueError:
                raise ConfigError(f"no segment with id {key!r}", where=self.where, item=item,
                                  field=f"segments.{key}") from None
            mask = np.zeros(self.num_segments, bool)
            mask[index] = True
            steps.append((mask, mode_of(name, f"segments.{key}")))
        return steps

    # ---- state

    def initial_state(self) -> ModeState:
        """Initial modes, with the phases that start at t <= 0 already entered."""
        modes = np.full(self.num_segments, int(Mode.OFF))
        for mask, mode in self._initial:
            modes[mask] = int(mode)
        # Read-only motion contacts, as every later state's (and as the kernels see them).
        state = ModeState(modes, self._recognizer.copy(), _frozen(self._zeros.copy()))
        self._advance_phases(state, 0.0)
        return state

    def step(self, state: ModeState, t: float, contacts: SkinContacts,
             commands=None) -> ModeState:
        """The state after the control tick at time ``t`` (``state`` is not modified)."""
        state = state.copy()
        self.advance(state, t, contacts, commands)
        return state

    def advance(self, state: ModeState, t: float, contacts: SkinContacts,
                commands=None) -> None:
        """Like :meth:`step`, but updates ``state`` in place."""
        if self.quiet(state, t, contacts, commands):
            self.pass_on(state, contacts)
            return
        self._advance_phases(state, t)
        self._apply_commands(state, t, commands)
        recognizer = state.recognizer
        usable = contacts.active & ~contacts.stale & ~contacts.fault
        for symbol in recognizer.update(t, contacts.active, contacts.stale | contacts.fault):
            self._apply_symbol(state, t, symbol)
        for rejection in recognizer.last_rejections:
            self._log(state, ModeEvent(t, EVENT_REJECTED, self._ids(rejection.segments),
                                       rejection.reason))
        passed = usable & (recognizer.motion_mask | self._immediate[state.modes])
        state.passed = passed
        state.all_passed = bool(np.count_nonzero(passed) == len(passed))
        self.pass_on(state, contacts)

    def quiet(self, state: ModeState, t: float, contacts: SkinContacts, commands=None) -> bool:
        """Can nothing but the motion contacts change in the tick at time ``t``?

        True when no phase starts or ends, the commands equal the last tick's,
        and the recognizer is steady with these contacts at ``t`` (no open
        sequence, no dropout, the same usable contacts, no young press becoming
        sustained): then modes, events, behaviours and the hold-back's pass mask
        stay as they are, and :meth:`pass_on` gives the new motion contacts.  (The
        recognizer is then not advanced at all: it would only have taken the time.)
        """
        if state.passed is None:
            return False
        k = state.next_phase
        if k < self._num_phases and t >= self._phase_starts[k] - EPS:
            return False
        if (state.phase >= 0 and state.phase == self._num_phases - 1
                and t >= self.phase_end - EPS):
            return False
        if commands is not None or state.last_commands:
            try:
                if _as_command_tuple(commands) != state.last_commands:
                    return False
            except Exception:  # no usable ==: _apply_commands treats it as new
                return False
        return state.recognizer.steady_with(contacts.active, contacts.stale, contacts.fault,
                                            t)

    def pass_on(self, state: ModeState, contacts: SkinContacts) -> None:
        """Set ``state.motion``: ``contacts`` held back by ``state.passed``."""
        if state.all_passed and not contacts.active.flags.writeable:
            state.motion = contacts  # nothing held back, read-only (the mapper's): share it
        else:
            state.motion = _frozen(hold_back(contacts, state.passed))
        state.source = contacts

    # ---- sources of mode changes

    def _advance_phases(self, state: ModeState, t: float) -> None:
        phases = self.config.phases
        while state.next_phase < len(phases) and t >= self.phase_starts[state.next_phase] - EPS:
            k = state.phase = state.next_phase
            state.next_phase += 1
            phase = phases[k]
            motion = f", motion {phase.motion}" if phase.motion else ""
            self._log(state, ModeEvent(t, EVENT_PHASE, (), f"{k} {phase.name}{motion}"))
            modes = state.modes.copy()
            for mask, mode in self._phase_assignments[k]:
                modes[mask] = int(mode)
            self._change_modes(state, t, modes, f"phase:{phase.name}")
        last = len(phases) - 1
        if last >= 0 and state.phase == last and t >= self.phase_end - EPS:
            self._log(state, ModeEvent(t, EVENT_PHASE, (),
                                       f"end of {state.phase} {phases[state.phase].name}"))
            state.phase = -1

    def _apply_commands(self, state: ModeState, t: float, value) -> None:
        commands = _as_command_tuple(value)
        try:
            same = commands == state.last_commands
        except Exception:  # a value without a usable ==: treat it as new once
            same = False
        if same:
            return
        state.last_commands = commands
        for command in commands:
            self._apply_command(state, t, command)

    def _apply_command(self, state: ModeState, t: float, command) -> None:
        if isinstance(command, SetMode):
            indices, why = self._command_targets(command)
            if why:
                self._log(state, ModeEvent(t, EVENT_COMMAND_REJECTED, (), f"{command}: {why}"))
                return
            parts = [f"set_mode {command.mode.name}"]
            if command.segments:
                parts.append("segments all" if command.segments == "all"
                             else f"segments {list(command.segments)}")
            if command.link:
                parts.append(f"link {command.link}")
            self._log(state, ModeEvent(t, EVENT_COMMAND, self._ids(indices), " ".join(parts)))
            self._set_modes(state, t, indices, command.mode, "command")
            return
        name = command[0] if isinstance(command, tuple) and len(command) == 1 else command
        if isinstance(name, str) and name in BEHAVIOUR_COMMANDS:
            self._log(state, ModeEvent(t, EVENT_COMMAND, (), name))
            self._issue(state, t, name, "command", ())
        else:
            self._log(state, ModeEvent(t, EVENT_COMMAND_REJECTED, (),
                                       f"{command!r}: not a SetMode nor one of "
                                       f"{', '.join(BEHAVIOUR_COMMANDS)}"))

    def _command_targets(self, command: SetMode) -> tuple[np.ndarray, str]:
        n = self.num_segments
        mask = np.zeros(n, bool)
        if command.segments == "all":
            mask[:] = True
        else:
            for segment_id in command.segments:
                hits = np.flatnonzero(self.layout.ids == segment_id)
                if len(hits) != 1:
                    return mask, f"no segment with id {segment_id}"
                mask[hits[0]] = True
        if command.link:
            link = self.link_mask(command.link)
            if link is None:
                return mask, f"{command.link!r} is neither a link of the layout nor a group"
            mask |= link
        return np.flatnonzero(mask), ""

    def _apply_symbol(self, state: ModeState, t: float, symbol: Symbol) -> None:
        self._log(state, ModeEvent(t, EVENT_SYMBOL, self._ids(symbol.segments),
                                   symbol.pattern))
        source = f"alphabet:{symbol.pattern}"
        if symbol.action.set_mode is not None:
            self._set_modes(state, t, np.asarray(symbol.targets, int), symbol.action.set_mode,
                            source)
        if symbol.action.command:
            self._issue(state, t, symbol.action.command, source, self._ids(symbol.segments))

    # ---- effects

    def _set_modes(self, state: ModeState, t: float, indices: np.ndarray, mode: Mode,
                   source: str) -> None:
        modes = state.modes.copy()
        modes[np.asarray(indices, int)] = int(mode)
        self._change_modes(state, t, modes, source)

    def _change_modes(self, state: ModeState, t: float, modes: np.ndarray, source: str) -> None:
        """Set all modes to ``modes``; log one event per (old, new) pair that changed."""
        old = state.modes
        changed = np.flatnonzero(old != modes)
        pairs = dict.fromkeys(zip(old[changed].tolist(), modes[changed].tolist(), strict=True))
        for before, after in pairs:
            which = changed[(old[changed] == before) & (modes[changed] == after)]
            self._log(state, ModeEvent(t, EVENT_MODE, self._ids(which),
                                       f"{Mode(before).name} -> {Mode(after).name} ({source})"))
        state.modes = modes

    def _issue(self, state: ModeState, t: float, name: str, source: str,
               segment_ids: tuple[int, ...]) -> None:
        command = BehaviourCommand(state.next_seq, name, t, source, segment_ids)
        state.next_seq += 1
        state.behaviours = (*state.behaviours, command)[-BEHAVIOUR_HISTORY:]
        state.behaviour_value = BehaviourCommands(state.behaviours)
        self._log(state, ModeEvent(t, EVENT_BEHAVIOUR, segment_ids,
                                   f"{name} #{command.seq} ({source})"))

    def _log(self, state: ModeState, event: ModeEvent) -> None:
        limit = self.config.max_events
        if len(state.events) < limit - 1:
            state.events = (*state.events, event)
        elif len(state.events) == limit - 1:
            state.events = (*state.events, ModeEvent(event.time, EVENT_OVERFLOW, (),
                                                     "event log full; later events dropped"))

    def _ids(self, indices) -> tuple[int, ...]:
        return tuple(int(self.layout.ids[i]) for i in indices)


def _as_command_tuple(value) -> tuple:
    """The command port's value as a tuple of commands (None: no commands)."""
    if value is None:
        return ()
    if isinstance(value, (SetMode, str)):
        return (value,)
    try:
        return tuple(value)
    except TypeError:
        return (value,)


def events_to_dicts(events: Sequence[ModeEvent]) -> list[dict]:
    """The event log as JSON-ready dicts ``{time, kind, segments, detail}``."""
    return [{"time": float(e.time), "kind": e.kind, "segments": [int(i) for i in e.segments],
             "detail": e.detail} for e in events]


# --------------------------------------------------------------------------- stage


class ModeManager(Stage):
    """Per-segment modes, the tactile alphabet, task phases and the motion hold-back.

    .. code-block:: text

                      ┌─────────────┐
      skin.contacts ─►│             ├─► skin.modes            (N,) Mode values
      modes.command ─►│ ModeManager ├─► skin.motion_contacts  SkinContacts, held back
       (optional)     │             ├─► behaviour.command     BehaviourCommands
                      │             ├─► modes.events          tuple[ModeEvent]
                      │             ├─► modes.phase           [phase index] (-1: none)
                      └─────────────┘─► modes.motion          str: the phase's motion

    - ``skin.contacts``: abstract :class:`SkinContacts` over the N layout segments.
    - ``modes.command``: abstract; a list of commands issued since the last
      tick: :class:`SetMode` objects and behaviour commands (``"gripper_close"``
      or ``("gripper_close",)``).  A value equal to the previous tick's is not
      applied again (so a fixed value acts once; send ``[]`` in between to
      repeat a command).  May be left unconnected.  Bad commands never raise:
      they are logged as ``command_rejected``.
    - ``skin.motion_contacts``: the contacts with young presses held back: a
      segment's contact is passed only after its press has lasted longer than
      the pulse length, then until release (modes in ``immediate_modes`` pass
      at once).  Taps never pass.
    - ``behaviour.command``: the last few :class:`BehaviourCommand` s, each with
      a sequence number, so downstream acts on each once.
    - ``modes.events``: the event log (time, kind, segment ids, detail);
      :func:`events_to_dicts` makes it JSON-ready.

    State, advanced by a periodic unrestricted update every ``config.period``
    (from t = 0):

    - ``mode_state``: the :class:`ModeState` (the machine's whole state);
    - ``modes``: (N,) float, its modes (served as ``skin.modes``);
    - ``phase``: ``[phase index]`` (-1: none) (served as ``modes.phase``);
    - ``motion``: str, the phase's motion name (served as ``modes.motion``).

    The last three mirror the ``mode_state``, so that their outputs are plain
    state outputs.  All outputs are computed from the state only (no direct
    feedthrough), so they lag the inputs by one tick.
    """

    name = "mode_manager"

    def __init__(self, layout: SkinLayout, config: ModeManagerConfig | None = None, *,
                 where: str = "<modes>"):
        self.machine = ModeMachine(layout, config, where=where)
        self.config = self.machine.config
        n = layout.num_segments
        initial = self.machine.initial_state()
        self.period = self.config.period
        self.inputs = (Input(PORT_SKIN_CONTACTS, model=SkinContacts.zeros(n)),
                       Input(PORT_MODES_COMMAND, model=(), optional=True))
        self.state = (Var("mode_state", initial),
                      Var("modes", initial.modes.astype(float)),
                      Var("phase", np.array([float(initial.phase)])),
                      Var("motion", self._motion_of(initial.phase)))
        self.outputs = (
            Output(PORT_SKIN_MODES, state="modes"),
            Output(PORT_MOTION_CONTACTS, model=lambda: SkinContacts.zeros(n),
                   calc=lambda state, inputs, out: self.motion_contacts_of(
                       state["mode_state"])),
            Output(PORT_BEHAVIOUR_COMMAND, model=BehaviourCommands(),
                   calc=lambda state, inputs, out: state["mode_state"].behaviour_value),
            Output(PORT_MODES_EVENTS, model=(),
                   calc=lambda state, inputs, out: state["mode_state"].events),
            Output(PORT_MODES_PHASE, state="phase"),
            Output(PORT_MODES_MOTION, state="motion"),
        )

    def update(self, t, state, inputs):
        # The simulator's copy of the context's state shares the ModeState (its
        # deepcopy is itself): replace it, never modify it.
        old = state["mode_state"]
        new = self.step(old, t, inputs[PORT_SKIN_CONTACTS], inputs[PORT_MODES_COMMAND])
        if new is old:
            return UNCHANGED  # the same contacts: the same state
        state["mode_state"] = new
        if new.modes is not old.modes and not np.array_equal(new.modes, old.modes):
            state["modes"] = new.modes.astype(float)
        if new.phase != old.phase:
            state["phase"] = [float(new.phase)]
            state["motion"] = self._motion_of(new.phase)
        return None

    def step(self, old: ModeState, t: float, contacts: SkinContacts, commands) -> ModeState:
        """The state after one tick at time t (``old`` is not changed; returned as it
        is when nothing changes)."""
        machine = self.machine
        if machine.quiet(old, t, contacts, commands):
            if contacts is old.source and not contacts.active.flags.writeable:
                return old
            new = old._shallow()
            machine.pass_on(new, contacts)
            return new
        new = old.copy()
        machine.advance(new, t, contacts, commands)
        return new

    @staticmethod
    def motion_contacts_of(state: ModeState) -> SkinContacts:
        """The held-back contacts of a state, as the output hands them out."""
        motion = state.motion
        # Read-only contacts (advance's) are handed out as they are; others copied.
        return motion if not motion.active.flags.writeable else motion.copy()

    def _motion_of(self, phase: int) -> str:
        return self.config.phases[phase].motion if phase >= 0 else ""


__all__ = [
    "EVENT_BEHAVIOUR", "EVENT_COMMAND", "EVENT_COMMAND_REJECTED", "EVENT_MODE",
    "EVENT_OVERFLOW", "EVENT_PHASE", "EVENT_REJECTED", "EVENT_SYMBOL",
    "PORT_MODES_MOTION", "PORT_MODES_PHASE",
    "PORT_SKIN_CONTACTS", "PORT_SKIN_MODES", "BehaviourCommand",
    "BehaviourCommands", "ModeEvent", "ModeManager", "ModeMachine", "ModeState", "SetMode",
    "events_to_dicts", "hold_back", "resolve_phase_starts",
]
