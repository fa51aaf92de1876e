"""The tactile alphabet: contact on/off over time -> taps -> symbols (paper section 4.2).

Every segment's ``active`` flag, sampled at the control rate, is cut into
*presses* (first active sample .. first inactive sample).  A press is

- a **tap** (a short pulse, a symbol element) when ``pulse[0] <= d <= pulse[1]``;
- **chatter** when shorter than ``pulse[0]``: ignored completely;
- **sustained** once it has been held longer than ``pulse[1]``: motion input,
  never a symbol.  It is known as soon as the press passes ``pulse[1]`` (no need
  to wait for the release), and it *cancels* a sequence in progress that
  involves its segment.

Taps on all segments form one *sequence*, in order of release (so a sequence
may span segments, like the grasp pattern's left-right-left-right).  The break
between two taps (previous release -> next press) is **short** if it lies in
``short_break``, **long** if it lies in ``long_break`` and **invalid** otherwise
(between the windows, or overlapping presses).

When is a sequence decided?  "Two taps with a short break" is a prefix of longer
sequences (a third tap turns it into a different word, or into garbage), so a
sequence is matched only when it can no longer grow: once the quiet time after
its last release exceeds the longest admissible break (:attr:`Alphabet.quiet`,
the largest upper bound of the break windows the patterns use; 0.9 s with the
bundled alphabet) and no press that could still become its next tap is held.
**Latency**: a symbol takes effect ``quiet`` seconds after its last release
(0.9 s by default, plus one tick); a sustained press reaches the motion stage
``pulse[1]`` seconds after it started (0.25 s; see :mod:`drake_skin.controller.modes`).

Matching: the whole sequence must equal one pattern -- tap count, every tap's
segment selector, every break class and the pattern's total window
(``max_duration``, first press to last release).  The first pattern in file
order that matches wins (identical patterns are rejected at load).  Anything
else is a near miss and is reported as a :class:`Rejection`: a press too long,
a break outside the windows, a wrong order, a tap on a third segment in
between, too slow, too many or too few taps.  Once a sequence contains a bad
element it still absorbs taps until it is quiet, so one fumbled word is one
rejection and the user simply waits ``quiet`` and starts again.

A segment that goes stale or reports a fault while pressed aborts its press
(neither tap nor motion) and cancels a sequence that involves it.

The alphabet is data (``models/skin/alphabet.yaml``,
:class:`~drake_skin.controller.config.AlphabetConfig`, which
:func:`load_alphabet` loads); :func:`compile_alphabet` validates it against a
layout's links and :class:`TapRecognizer` is the pure, incremental recognizer (no
Drake).
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_load_typed

from drake_skin.checks import check_config
from drake_skin.controller.config import (
    TAP_ANY,
    TAP_SAME,
    TARGET_ALL,
    TARGET_TAPPED,
    ActionConfig,
    AlphabetConfig,
    PatternConfig,
)
from drake_skin.errors import ConfigError, config_error_from
from drake_skin.jit import kernel
from drake_skin.resources import model_path
from drake_skin.signals import Mode

BUNDLED_ALPHABET = model_path("skin", "alphabet.yaml")

#: Behaviour commands an action (or the ``modes.command`` port) may issue.
BEHAVIOUR_COMMANDS = ("gripper_close", "gripper_open")

#: Break classes a pattern may ask for.
BREAK_KINDS = ("short", "long", "any")  # any = short or long

EPS = 1e-9  # [s] tolerance of all time comparisons (sample times are sums of floats)


# --------------------------------------------------------------------------- config


def load_alphabet(filename: str | Path | None = None, *,
                  data: str | None = None) -> AlphabetConfig:
    """Load an :class:`AlphabetConfig` from a YAML file (default: the bundled one) or string.

    Unknown fields are rejected.  Fields the file names replace the defaults
    (``groups`` included); fields it omits keep them.  The layout-independent
    checks of :func:`compile_alphabet` run here too.  Raises :class:`ConfigError`
    naming the file.
    """
    if filename is None and data is None:
        filename = BUNDLED_ALPHABET
    where = str(filename) if data is None else "<string>"
    if data is None and not Path(filename).exists():
        raise ConfigError("file not found", where=where)
    try:
        config = yaml_load_typed(schema=AlphabetConfig,
                                 filename=None if data is not None else str(filename),
                                 data=data, retain_map_defaults=False)
    except Exception as exc:  # YAML syntax, a value of the wrong type
        raise config_error_from(exc, where=where) from None
    compile_alphabet(config, None, where=where)
    return config


# --------------------------------------------------------------------------- compiled


@dataclass(frozen=True)
class Window:
    """An inclusive time window ``[lo, hi]`` [s], compared with tolerance :data:`EPS`."""

    lo: float
    hi: float

    def __contains__(self, x: float) -> bool:
        return self.lo - EPS <= x <= self.hi + EPS

    def __str__(self) -> str:
        return f"{self.lo:g}-{self.hi:g} s"


@dataclass(frozen=True, eq=False)
class Action:
    """A validated :class:`ActionConfig`."""

    set_mode: Mode | None
    target: str
    target_mask: np.ndarray | None  # (N,) bool for link / group / all; None: the tapped ones
    command: str


@dataclass(frozen=True, eq=False)
class CompiledPattern:
    """A validated :class:`PatternConfig`; selectors are "any", "same" or an (N,) mask."""

    name: str
    selectors: tuple
    breaks: tuple[str, ...]
    max_duration: float
    action: Action

    def mismatch(self, taps: Sequence["Tap"], classes: Sequence[str | None]) -> str | None:
        """Why this pattern does not match the finished sequence (None: it matches)."""
        if len(taps) != len(self.selectors):
            return f"needs {len(self.selectors)} taps, got {len(taps)}"
        for k, (tap, sel) in enumerate(zip(taps, self.selectors, strict=True)):
            if isinstance(sel, str):
                if sel == TAP_SAME and tap.segment != taps[k - 1].segment:
                    return f"tap {k + 1} is not on the segment of tap {k}"
                continue
            if not sel[tap.segment]:
                return f"tap {k + 1} is on the wrong segment"
        for k, (want, got) in enumerate(zip(self.breaks, classes, strict=True)):
            if want != "any" and want != got:
                return f"break {k + 1} is {got}, needs {want}"
        duration = taps[-1].release - taps[0].press
        if duration > self.max_duration + EPS:
            return f"took {duration:.3f} s, more than {self.max_duration:g} s"
        return None


@dataclass(frozen=True, eq=False)
class Alphabet:
    """A validated alphabet bound to one layout's segment links."""

    pulse: Window
    short_break: Window
    long_break: Window
    patterns: tuple[CompiledPattern, ...]
    num_segments: int
    #: Quiet time [s] after the last release that ends a sequence: the longest
    #: admissible break of any pattern.
    quiet: float

    def classify_break(self, gap: float) -> str | None:
        """"short", "long", or None (outside both windows)."""
        if gap in self.short_break:
            return "short"
        if gap in self.long_break:
            return "long"
        return None

    def match(self, taps: Sequence["Tap"]) -> tuple[CompiledPattern | None, str]:
        """The first pattern matching a finished sequence, or None and the reason why not."""
        gaps = [b.press - a.release for a, b in zip(taps[:-1], taps[1:], strict=True)]
        classes = [self.classify_break(g) for g in gaps]
        for k, (gap, cls) in enumerate(zip(gaps, classes, strict=True)):
            if cls is None:
                return None, (f"break {k + 1} of {gap:.3f} s is outside the short "
                              f"({self.short_break}) and long ({self.long_break}) windows")
        candidates = [p for p in self.patterns if len(p.selectors) == len(taps)]
        if not candidates:
            return None, f"no pattern has {len(taps)} tap{'s' if len(taps) != 1 else ''}"
        reasons = []
        for pattern in candidates:
            why = pattern.mismatch(taps, classes)
            if why is None:
                return pattern, ""
            reasons.append(f"{pattern.name}: {why}")
        return None, "; ".join(reasons)


def _window(values: Sequence[float], where: str, fld: str) -> Window:
    if len(values) != 2 or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"needs two finite numbers [min, max] (got {list(values)})",
                          where=where, item="alphabet", field=fld)
    lo, hi = (float(v) for v in values)
    if not 0.0 <= lo <= hi:
        raise ConfigError(f"needs 0 <= min <= max (got [{lo}, {hi}])", where=where,
                          item="alphabet", field=fld)
    return Window(lo, hi)


def parse_mode(name: str | bool | int | Mode) -> Mode:
    """A :class:`Mode` from a Mode, its int value or its (case-insensitive) name.

    ``False`` (what YAML makes of a bare ``OFF``) is OFF; ``True`` is an error.
    """
    if isinstance(name, Mode):
        return name
    if isinstance(name, bool):
        if name:
            raise ValueError("true/ON is not a mode (write a mode name, e.g. PUSH)")
        return Mode.OFF
    if isinstance(name, str):
        try:
            return Mode[name.strip().upper()]
        except KeyError:
            raise ValueError(f"unknown mode {name!r} (modes: "
                             f"{', '.join(m.name for m in Mode)})") from None
    return Mode(int(name))


class _Names:
    """Resolves link and group names to segment masks (links optional: then no masks)."""

    def __init__(self, groups: dict[str, list[str]], links: Sequence[str] | None):
        self.groups = groups
        self.links = None if links is None else np.asarray(tuple(links), dtype=object)
        self.link_set = None if links is None else set(links)

    def known(self, name: str) -> bool:
        return name in self.groups or self.link_set is None or name in self.link_set

    def mask(self, name: str) -> np.ndarray | None:
        if self.links is None:
            return None
        if name == TARGET_ALL:
            return np.ones(len(self.links), bool)
        wanted = self.groups.get(name, [name])
        return np.isin(self.links, np.asarray(wanted, dtype=object))


def compile_alphabet(config: AlphabetConfig, segment_links: Sequence[str] | None, *,
                     where: str = "<alphabet>") -> Alphabet | None:
    """Validate ``config`` and bind it to the links of a layout's segments.

    ``segment_links``: the body name of every segment, in layout order; with
    None only the layout-independent checks run and None is returned.  A group
    may name links the layout lacks (its patterns then never match); a tap
    selector or target naming neither a group nor a layout link is an error.
    Raises :class:`ConfigError` (``where`` names the file).
    """
    check_config(config, where=where, prefix="alphabet")  # each field's declared rule
    pulse = _window(config.pulse, where, "pulse")
    short = _window(config.short_break, where, "short_break")
    long_ = _window(config.long_break, where, "long_break")
    if not short.hi < long_.lo:
        raise ConfigError(f"must lie above short_break ({short}), got {long_}", where=where,
                          item="alphabet", field="long_break")
    names = _Names(config.groups, segment_links)
    for group, members in config.groups.items():
        item = f"group {group!r}"
        if group in (TAP_ANY, TAP_SAME, TARGET_TAPPED, TARGET_ALL):
            raise ConfigError("is a reserved word", where=where, item=item)
        if names.link_set is not None and group in names.link_set:
            raise ConfigError("has the name of a link", where=where, item=item)
        if not members:
            raise ConfigError("names no links", where=where, item=item)

    patterns, seen, used_breaks = [], {}, set()
    for index, cfg in enumerate(config.patterns):
        pattern = _compile_pattern(cfg, index, names, where)
        key = (tuple(cfg.taps), tuple(cfg.breaks), pattern.max_duration)
        if key in seen:
            raise ConfigError(f"repeats pattern {seen[key]!r} (it could never match)",
                              where=where, item=f"pattern {cfg.name!r}")
        if cfg.name in seen.values():
            raise ConfigError("duplicate pattern name", where=where, item=f"pattern {cfg.name!r}")
        seen[key] = cfg.name
        used_breaks.update(cfg.breaks)
        patterns.append(pattern)
    if segment_links is None:
        return None
    quiet = max([short.hi if k in ("short", "any") else long_.hi for k in used_breaks],
                default=long_.hi)
    return Alphabet(pulse, short, long_, tuple(patterns), len(segment_links), quiet)


def _compile_pattern(cfg: PatternConfig, index: int, names: _Names,
                     where: str) -> CompiledPattern:
    item = f"pattern {cfg.name!r}" if cfg.name else f"patterns[{index}]"

    def fail(message: str, fld: str) -> ConfigError:
        return ConfigError(message, where=where, item=item, field=fld)

    if not cfg.name:
        raise fail("every pattern needs a name", "name")
    if len(cfg.taps) < 2:
        raise fail("needs at least 2 taps (one tap is too easily made by accident)", "taps")
    if len(cfg.breaks) != len(cfg.taps) - 1:
        raise fail(f"needs {len(cfg.taps) - 1} entries, one per gap between taps "
                   f"(got {len(cfg.breaks)})", "breaks")
    for k, kind in enumerate(cfg.breaks):
        if kind not in BREAK_KINDS:
            raise fail(f"must be one of {', '.join(BREAK_KINDS)} (got {kind!r})", f"breaks[{k}]")
    selectors = []
    for k, sel in enumerate(cfg.taps):
        if sel == TAP_SAME and k == 0:
            raise fail("the first tap cannot be 'same'", "taps[0]")
        if sel not in (TAP_ANY, TAP_SAME) and not names.known(sel):
            raise fail(f"{sel!r} is neither 'any', 'same', a group nor a link of the layout",
                       f"taps[{k}]")
        selectors.append(sel if sel in (TAP_ANY, TAP_SAME) else names.mask(sel))
    max_duration = math.inf if cfg.max_duration is None else float(cfg.max_duration)
    return CompiledPattern(cfg.name, tuple(selectors), tuple(cfg.breaks), max_duration,
                           _compile_action(cfg.action, names, fail))


def _compile_action(cfg: ActionConfig, names: _Names, fail) -> Action:
    mode = None
    if cfg.set_mode != "":
        try:
            mode = parse_mode(cfg.set_mode)
        except ValueError as exc:
            raise fail(str(exc), "action.set_mode") from None
    if cfg.command and cfg.command not in BEHAVIOUR_COMMANDS:
        raise fail(f"unknown command {cfg.command!r} (known: {', '.join(BEHAVIOUR_COMMANDS)})",
                   "action.command")
    if mode is None and not cfg.command:
        raise fail("does nothing: give set_mode or command", "action")
    target = cfg.target
    if target not in (TARGET_TAPPED, TARGET_ALL) and not names.known(target):
        raise fail(f"{target!r} is neither 'tapped', 'all', a group nor a link of the layout",
                   "action.target")
    mask = None if target == TARGET_TAPPED else names.mask(target)
    return Action(mode, target, mask, cfg.command)


# --------------------------------------------------------------------------- recognizer


@kernel
def usable_equals(active: np.ndarray, stale: np.ndarray, fault: np.ndarray,
                  mask: np.ndarray) -> bool:
    """``np.array_equal(active & ~stale & ~fault, mask)`` for (N,) bool arrays."""
    n = active.shape[0]
    if stale.shape[0] != n or fault.shape[0] != n or mask.shape[0] != n:
        return False
    for i in range(n):  # noqa: SIM110 (a compiled loop)
        if (active[i] and not stale[i] and not fault[i]) != mask[i]:
            return False
    return True


@dataclass(frozen=True)
class Tap:
    """One short press: layout index of the segment, press and release times [s]."""

    segment: int
    press: float
    release: float


@dataclass(frozen=True, eq=False)
class Symbol:
    """A recognised pattern."""

    pattern: str
    time: float  # [s] when it was decided (``quiet`` after the last release)
    taps: tuple[Tap, ...]
    action: Action
    targets: tuple[int, ...]  # layout indices that get ``action.set_mode``

    @property
    def segments(self) -> tuple[int, ...]:
        """Layout indices that carried the taps, each once, in order of first tap."""
        return tuple(dict.fromkeys(tap.segment for tap in self.taps))


@dataclass(frozen=True)
class Rejection:
    """A finished or cancelled sequence that is no symbol."""

    time: float  # [s]
    taps: tuple[Tap, ...]
    reason: str
    segment: int | None = None  # layout index of the segment that cancelled it, if any

    @property
    def segments(self) -> tuple[int, ...]:
        found = [tap.segment for tap in self.taps]
        if self.segment is not None:
            found.append(self.segment)
        return tuple(dict.fromkeys(found))


class TapRecognizer:
    """Incremental recognizer of the tactile alphabet over all segments.

    Feed it the ``active`` mask at every control tick, in time order::

        recognizer = TapRecognizer(config, layout.links)
        for t, active in samples:
            for symbol in recognizer.update(t, active):
                ...
            recognizer.last_rejections  # near misses decided at this tick

    Pure Python and numpy, deterministic; :meth:`copy` gives an independent copy
    (the mode manager keeps one in its abstract state).
    """

    def __init__(self, config: AlphabetConfig, segment_links: Sequence[str], *,
                 where: str = "<alphabet>"):
        self.alphabet: Alphabet = compile_alphabet(config, segment_links, where=where)
        n = self.alphabet.num_segments
        self._press = np.full(n, np.nan)  # start of the current press (NaN: not pressed)
        self._sustained = np.zeros(n, bool)  # the current press is longer than a pulse
        self._gap = np.full(n, np.nan)  # start of a dropout in a sustained press
        # Per segment: its link's index, and when a sustained press there last ended.
        _, self._link_of = np.unique(np.asarray(segment_links, dtype=object).astype(str),
                                     return_inverse=True)
        self._motion_end = np.full(self._link_of.max() + 1 if n else 0, -np.inf)
        self._resume = float(config.motion_resume)
        self._debounce = float(config.release_debounce)
        if not 0.0 <= self._debounce < self.alphabet.short_break.lo:
            raise ConfigError(f"must be in [0, short_break min = {self.alphabet.short_break.lo}) "
                              f"s, got {self._debounce}", where=where, field="release_debounce")
        self._taps: tuple[Tap, ...] = ()  # the open sequence
        self._time = -math.inf
        self._symbols: list[Symbol] = []
        self._rejections: list[Rejection] = []
        # The last update's usable contact mask (replaced, never mutated) when it left the
        # recognizer steady: no open sequence, no dropout.  The same mask again then
        # changes nothing but the time (see _is_steady) until the oldest young press
        # (started at _steady_young; NaN: none) becomes sustained.
        self._steady_on: np.ndarray | None = None
        self._steady_young = math.nan

    def copy(self) -> "TapRecognizer":
        other = object.__new__(TapRecognizer)
        other.__dict__.update(self.__dict__)
        other._press = self._press.copy()
        other._sustained = self._sustained.copy()
        other._gap = self._gap.copy()
        other._motion_end = self._motion_end.copy()
        other._symbols, other._rejections = [], []
        return other

    def __deepcopy__(self, memo) -> "TapRecognizer":
        return self.copy()

    # ---- read-only views

    @property
    def num_segments(self) -> int:
        return self.alphabet.num_segments

    @property
    def pressed(self) -> np.ndarray:
        """(N,) bool: the segment is in a press (tap, not yet decided, or sustained)."""
        return ~np.isnan(self._press)

    @property
    def motion_mask(self) -> np.ndarray:
        """(N,) bool: the segment's current press has lasted longer than a pulse.

        False during a dropout of a sustained press (it is not pressed then);
        true again at once when the contact comes back within the debounce.
        """
        return self._sustained & np.isnan(self._gap)

    @property
    def sequence(self) -> tuple[Tap, ...]:
        """The taps of the sequence in progress."""
        return self._taps

    @property
    def last_rejections(self) -> tuple[Rejection, ...]:
        """Rejected or cancelled sequences decided by the last :meth:`update`."""
        return tuple(self._rejections)

    # ---- the step

    def update(self, t: float, active, unusable=None) -> list[Symbol]:
        """Advance to time ``t`` with the (N,) ``active`` mask; return the symbols decided.

        ``unusable`` (optional, (N,) bool): segments whose data is stale or
        faulted; they count as not pressed, and a press they were in is aborted.
        """
        t = float(t)
        if t < self._time:
            raise ValueError(f"time went backwards ({t} < {self._time})")
        self._time = t
        self._symbols, self._rejections = [], []
        n = self.num_segments
        active = np.asarray(active, bool).reshape(-1)
        if active.shape != (n,):
            raise ValueError(f"active mask needs {n} entries, got {active.shape[0]}")
        if unusable is not None:
            unusable = np.asarray(unusable, bool).reshape(n)
        steady_on = self._steady_on
        if steady_on is not None:
            self._steady_on = None
            usable = active if unusable is None else active & ~unusable
            if np.array_equal(usable, steady_on) and not self._young_sustains(t):
                self._steady_on = steady_on
                return []  # steady, and the same contacts: nothing can change
        pressed = ~np.isnan(self._press)
        if not (self._taps or np.count_nonzero(active) or np.count_nonzero(pressed)):
            # Idle: nothing pressed, nothing open; so steady with no usable contacts
            # (no press is young), until one comes.
            if self._is_steady(pressed):
                self._steady_on, self._steady_young = np.zeros(n, bool), math.nan
            return []
        if unusable is not None:
            for i in np.flatnonzero(pressed & unusable):
                self._end_press(int(i))
                self._cancel_if_involved(t, int(i), "its segment went stale or faulted")
            active = active & ~unusable
            pressed = ~np.isnan(self._press)
        falling = pressed & ~active
        # A sustained press survives a dropout shorter than the debounce.
        dropout = falling & self._sustained
        self._gap[dropout & np.isnan(self._gap)] = t
        self._gap[active] = np.nan
        falling &= ~(dropout & (t - self._gap <= self._debounce + EPS))
        starting = active & ~pressed
        self._press[starting] = t
        # Guiding: a new press on a link that is being moved by touch, or was less than
        # motion_resume ago, is motion at once (no hold-back).
        resumed = starting & (t - self._motion_end[self._link_of] <= self._resume + EPS)
        if np.count_nonzero(starting) and self._resume > 0:
            guided = np.zeros(len(self._motion_end), bool)
            guided[self._link_of[self._sustained & pressed]] = True
            resumed |= starting & guided[self._link_of]
        if resumed.any():
            self._sustained[resumed] = True
            for i in np.flatnonzero(resumed):
                self._cancel_if_involved(t, int(i), "a press resumed guiding on its link")
        for i in sorted(np.flatnonzero(falling), key=lambda j: (self._press[j], j)):
            self._on_release(t, int(i))
        held = ~np.isnan(self._press)
        for i in np.flatnonzero(held & ~self._sustained
                                & (t - self._press > self.alphabet.pulse.hi + EPS)):
            self._sustained[i] = True
            self._cancel_if_involved(t, int(i), "a press on its segment lasted longer than "
                                                 f"a pulse ({self.alphabet.pulse.hi:g} s)")
        young = held & ~self._sustained
        if self._taps and self._is_quiet(t, young):
            self._close(t)
        if self._is_steady(young):
            self._steady_on = active.copy()  # (the unusable ones removed above)
            self._steady_young = (float(self._press[young].min()) if np.count_nonzero(young)
                                  else math.nan)
        return self._symbols

    def steady_with(self, active: np.ndarray, stale: np.ndarray, fault: np.ndarray,
                    t: float = math.inf) -> bool:
        """Would :meth:`update` at time ``t`` with these (N,) bool masks only advance
        the time?

        True when the recognizer is steady (see :meth:`_is_steady`), the usable
        contacts ``active & ~stale & ~fault`` are those it became steady with, and
        no young press becomes sustained at ``t`` (without ``t``: none is young).
        """
        steady_on = self._steady_on
        return (steady_on is not None and not self._young_sustains(t)
                and usable_equals(active, stale, fault, steady_on))

    def _young_sustains(self, t: float) -> bool:
        """Does the oldest young press of the steady state become sustained at ``t``?
        (The same test as :meth:`update`'s; the oldest press has the largest age.)"""
        return t - self._steady_young > self.alphabet.pulse.hi + EPS

    def _is_steady(self, young: np.ndarray) -> bool:
        """Nothing in the recognizer can change while the usable contacts stay as they
        are, until a young press (shorter than a pulse) becomes sustained.

        With no open sequence and no dropout of a sustained press (so no debounce
        can expire), an update with the same usable mask ends no press, starts
        none and decides nothing: it only advances the time, until the oldest
        young press passes the pulse's length (see :meth:`_young_sustains`).
        """
        return not self._taps and not np.count_nonzero(~np.isnan(self._gap))

    def _end_press(self, i: int) -> tuple[float, bool]:
        start, sustained = float(self._press[i]), bool(self._sustained[i])
        if sustained:
            self._motion_end[self._link_of[i]] = self._time
        self._press[i] = np.nan
        self._sustained[i] = False
        self._gap[i] = np.nan
        return start, sustained

    def _on_release(self, t: float, i: int) -> None:
        start, sustained = self._end_press(i)
        duration = t - start
        if sustained:
            return  # motion input; it cancelled its sequence when it became sustained
        if duration > self.alphabet.pulse.hi + EPS:  # longer than a pulse between two ticks
            self._cancel_if_involved(t, i, f"a press on its segment lasted {duration:.3f} s, "
                                           f"longer than a pulse ({self.alphabet.pulse.hi:g} s)")
            return
        if duration < self.alphabet.pulse.lo - EPS:
            return  # chatter
        tap = Tap(i, start, t)
        if self._taps and tap.press - self._taps[-1].release > self.alphabet.quiet + EPS:
            self._close(t)
        self._taps = (*self._taps, tap)

    def _is_quiet(self, t: float, young: np.ndarray) -> bool:
        """The open sequence can no longer grow: quiet long enough, no candidate tap held."""
        end = self._taps[-1].release + self.alphabet.quiet
        return t > end + EPS and not np.any(young & (self._press <= end + EPS))

    def _cancel_if_involved(self, t: float, i: int, why: str) -> None:
        if any(tap.segment == i for tap in self._taps):
            self._rejections.append(Rejection(t, self._taps, f"cancelled: {why}", segment=i))
            self._taps = ()

    def _close(self, t: float) -> None:
        taps, self._taps = self._taps, ()
        pattern, reason = self.alphabet.match(taps)
        if pattern is None:
            self._rejections.append(Rejection(t, taps, reason))
            return
        action = pattern.action
        if action.target_mask is None:
            targets = tuple(dict.fromkeys(tap.segment for tap in taps))
        else:
            targets = tuple(int(i) for i in np.flatnonzero(action.target_mask))
        self._symbols.append(Symbol(pattern.name, t, taps, action, targets))


__all__ = [
    "BEHAVIOUR_COMMANDS", "BUNDLED_ALPHABET", "Action", "Alphabet", "CompiledPattern",
    "Rejection", "Symbol", "Tap", "TapRecognizer", "Window", "compile_alphabet", "load_alphabet",
    "parse_mode", "usable_equals",
]
