"""Declared checks of a run's outcome, and their evaluation on the run's summary.

A scenario says what its run must show in a list of checks (``Scenario.checks``)::

    checks:
      - {name: "the touched point moved away",
         metric: segment_motion.24.normal_displacement_m, at_most: -0.05}
      - {metric: contact.peak_contact_force.value, iso15066_region: hands_and_fingers}
      - {metric: joint_limits.position_violations, equals: 0}
      - {events: mode_events, in_order: ["symbol [24] double_tap_short", "mode [24] OFF -> PUSH"]}

**A metric check** reads one number of the summary (``summary.json``): ``metric``
is a dotted path into its ``metrics`` (a list item by its index); a path that
starts with ``summary.`` goes into the summary's top level instead
(``summary.environment_model.triangles``).  Its bound is ``at_most``,
``at_least`` (both: a closed range), ``equals`` (exactly), or
``iso15066_region``: at most that body region's quasi-static force limit of
ISO/TS 15066 (:mod:`drake_skin.iso15066`; the metric is a force in N).

**An event check** reads an event log of the summary (``events``: one of
:data:`EVENT_LOGS`).  ``in_order``: events matching these patterns happen in
this order (others may come between); ``none_of``: no event matches any of
these.  A pattern reads as the command line prints an event, ``KIND [IDS]
TEXT``: the event's kind, then optionally its segment ids in brackets (the same
set) and a text its detail contains: ``"mode [24] OFF -> PUSH"``,
``"obstacle_stop [36]"``, ``"grasped"``.

:func:`evaluate` never raises on a summary: a metric or an event log the
summary lacks is a failed check whose reason says so.  :func:`validate_checks`
refuses a malformed check (at load time, and in :func:`evaluate`), naming
``checks[i].field``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from drake_skin.errors import ConfigError
from drake_skin.iso15066 import DEFAULT_REGION, REGIONS

#: The event logs of a summary an event check may read (lists of
#: ``{time, kind, segments, detail}``; hand-over events have no segments).
EVENT_LOGS = ("mode_events", "autonomy_events", "handover_events")

#: The prefix of a metric path into the summary's top level instead of its metrics.
SUMMARY_PREFIX = "summary."

#: An event pattern: KIND, then optionally [IDS], then optionally a TEXT of the detail.
_PATTERN = re.compile(
    r"^\s*(?P<kind>[A-Za-z_][\w-]*)\s*(?:\[(?P<ids>[^\[\]]*)\])?\s*(?P<text>.*?)\s*$")


@dataclass
class Expectation:
    """One check of a run's outcome: a metric within a bound, or events in order."""

    # What the check shows, in a few words (the report's row); empty: the check
    # described by its metric and bound.
    name: str = ""
    # Dotted path of a number in the summary's `metrics` (`contact.peak_pressure.value`);
    # with the prefix `summary.`, in the summary's top level.
    metric: str = ""
    # The metric must be <= this.
    at_most: float | None = None
    # The metric must be >= this (with `at_most`: a closed range).
    at_least: float | None = None
    # The metric must equal this exactly (counts, flags).
    equals: float | None = None
    # The metric (a force [N]) must be <= the ISO/TS 15066 quasi-static limit of
    # this body region (a key of drake_skin.iso15066.REGIONS, e.g. hands_and_fingers).
    iso15066_region: str = ""
    # The event log an event check reads: mode_events, autonomy_events or handover_events.
    events: str = ""
    # Events matching these patterns ("KIND [IDS] TEXT") happen in this order.
    in_order: list[str] = field(default_factory=list)
    # No event matches any of these patterns.
    none_of: list[str] = field(default_factory=list)

    @property
    def is_event_check(self) -> bool:
        """True for a check of an event log, False for a metric check."""
        return bool(self.events)

    def bound_text(self) -> str:
        """The bound as the report shows it (``≤ -0.05``, ``in order: a, b``)."""
        if self.is_event_check:
            parts = []
            if self.in_order:
                parts.append("in order: " + ", ".join(self.in_order))
            if self.none_of:
                parts.append("none of: " + ", ".join(self.none_of))
            return "; ".join(parts)
        if self.iso15066_region:
            region = REGIONS[self.iso15066_region]
            return (f"≤ {format_number(region.quasi_static_n)} N (ISO/TS 15066 quasi-static, "
                    f"{region.title.lower()})")
        if self.equals is not None:
            return f"= {format_number(self.equals)}"
        if self.at_least is not None and self.at_most is not None:
            return f"in [{format_number(self.at_least)}, {format_number(self.at_most)}]"
        if self.at_most is not None:
            return f"≤ {format_number(self.at_most)}"
        return f"≥ {format_number(self.at_least)}"

    def title(self) -> str:
        """The check's name, or its metric (event log) and bound when it has none."""
        if self.name:
            return self.name
        return f"{self.events or self.metric} {self.bound_text()}"


@dataclass(frozen=True)
class Verdict:
    """The outcome of one check on one run."""

    name: str  # Expectation.title()
    passed: bool
    measured: str  # what the run showed, as text ("-0.0926"; the matched events)
    bound: str  # Expectation.bound_text()
    reason: str = ""  # why it failed; empty when it passed
    value: float | None = None  # the measured number of a metric check


def format_number(x: float) -> str:
    """A number as reports show it: 4 significant digits, integers as integers."""
    if isinstance(x, int) or (math.isfinite(x) and float(x).is_integer() and abs(x) < 1e15):
        return str(int(x))
    return f"{x:.4g}"


# --------------------------------------------------------------------------- validation


def validate_checks(checks: Sequence[Expectation], *, where: str) -> None:
    """Refuse a malformed check: a ConfigError naming ``checks[i].field`` and ``where``."""
    for i, check in enumerate(checks):
        _validate(check, f"checks[{i}]", where)


def _validate(check: Expectation, at: str, where: str) -> None:
    def need(ok: bool, name: str, message: str) -> None:
        if not ok:
            raise ConfigError(message, where=where, field=f"{at}.{name}")

    bounds = {"at_most": check.at_most, "at_least": check.at_least, "equals": check.equals}
    given = [k for k, v in bounds.items() if v is not None]
    need(not (check.metric and check.events), "events",
         "a check reads a metric or an event log, not both")
    need(bool(check.metric or check.events), "metric",
         "a check needs a metric (or an event log: events)")
    if check.events:
        need(check.events in EVENT_LOGS, "events",
             f"unknown event log {check.events!r} (one of: {', '.join(EVENT_LOGS)})")
        for name in (*given, *(["iso15066_region"] if check.iso15066_region else [])):
            need(False, name, "an event check has no bound: use in_order or none_of")
        need(bool(check.in_order or check.none_of), "in_order",
             "an event check needs in_order or none_of (a list of event patterns)")
        for name in ("in_order", "none_of"):
            for k, pattern in enumerate(getattr(check, name)):
                problem = _pattern_problem(pattern)
                need(problem is None, f"{name}[{k}]", f"{problem}: {pattern!r}")
        return
    parts = check.metric.removeprefix(SUMMARY_PREFIX).split(".")
    need(all(parts), "metric", f"not a dotted path: {check.metric!r}")
    for name in ("in_order", "none_of"):
        need(not getattr(check, name), name, "only an event check (events: ...) has events")
    for name in given:
        need(math.isfinite(bounds[name]), name, f"must be a finite number, got {bounds[name]!r}")
    if check.iso15066_region:
        need(check.iso15066_region in REGIONS, "iso15066_region",
             f"unknown body region {check.iso15066_region!r} (one of: {', '.join(REGIONS)})")
        need(not given, given[0] if given else "iso15066_region",
             "iso15066_region is the bound: no at_most, at_least or equals beside it")
        return
    need(bool(given), "metric", "needs a bound: at_most, at_least, equals or iso15066_region")
    need(check.equals is None or len(given) == 1, "equals",
         "equals is the bound: no at_most or at_least beside it")
    if check.at_least is not None and check.at_most is not None:
        need(check.at_least <= check.at_most, "at_least",
             f"{format_number(check.at_least)} > at_most {format_number(check.at_most)}: "
             "no value passes")


def _pattern_problem(pattern: str) -> str | None:
    """Why ``pattern`` is no event pattern; None when it is one."""
    match = _PATTERN.match(pattern)
    if match is None:
        return "not an event pattern 'KIND [IDS] TEXT'"
    if match.group("ids") is not None and _ids(match.group("ids")) is None:
        return "segment ids in brackets must be whole numbers"
    return None


def _ids(text: str) -> frozenset[int] | None:
    items = [t for t in re.split(r"[\s,]+", text.strip()) if t]
    if not all(re.fullmatch(r"-?\d+", t) for t in items):
        return None
    return frozenset(int(t) for t in items)


# --------------------------------------------------------------------------- evaluation


def evaluate(checks: Sequence[Expectation], summary: Mapping) -> list[Verdict]:
    """The verdict of each check on ``summary`` (a run's summary dict, as written
    to ``summary.json`` or loaded from it), in the order of ``checks``.

    A malformed check raises ConfigError (:func:`validate_checks`); nothing in
    ``summary`` does.
    """
    validate_checks(checks, where="<checks>")
    return [_events_verdict(c, summary) if c.is_event_check else _metric_verdict(c, summary)
            for c in checks]


def metric_value(summary: Mapping, path: str) -> float:
    """The number at the metric ``path`` of ``summary``.

    Raises KeyError (its message says what the summary holds there) when the
    path does not exist, ValueError when it holds no number (NaN, or null:
    how ``summary.json`` writes NaN).  Its ``"inf"`` / ``"-inf"`` strings read
    as infinities.
    """
    if path.startswith(SUMMARY_PREFIX):
        node, parts, walked = summary, path.removeprefix(SUMMARY_PREFIX).split("."), "summary"
    else:
        node, parts, walked = summary.get("metrics", {}), path.split("."), "metrics"
    for part in parts:
        if isinstance(node, Mapping) and part in node:
            node = node[part]
        elif isinstance(node, list) and re.fullmatch(r"\d+", part) and int(part) < len(node):
            node = node[int(part)]
        else:
            raise KeyError(f"no {part!r} in {walked} ({_holds(node)})")
        walked = f"{walked}.{part}"
    if isinstance(node, str) and node in ("inf", "-inf"):
        return float(node)
    if node is None or (isinstance(node, float) and math.isnan(node)):
        raise ValueError(f"{walked} is not a number (NaN)")  # summary.json writes NaN as null
    if isinstance(node, bool) or not isinstance(node, int | float):
        raise ValueError(f"{walked} is not a number ({_holds(node)})")
    return node


def _holds(node) -> str:
    if isinstance(node, Mapping):
        keys = ", ".join(map(str, list(node)[:12])) + (", ..." if len(node) > 12 else "")
        return f"it has: {keys}" if node else "it is empty"
    if isinstance(node, list):
        return f"a list of {len(node)}"
    return f"it is {node!r}"


def _metric_verdict(check: Expectation, summary: Mapping) -> Verdict:
    name, bound = check.title(), check.bound_text()
    try:
        value = metric_value(summary, check.metric)
    except (KeyError, ValueError) as exc:
        reason = exc.args[0]
        return Verdict(name, False, "missing" if isinstance(exc, KeyError) else "not a number",
                       bound, f"{check.metric}: {reason}")
    if check.iso15066_region:
        passed = value <= REGIONS[check.iso15066_region].quasi_static_n
    elif check.equals is not None:
        passed = value == check.equals
    else:
        passed = ((check.at_most is None or value <= check.at_most)
                  and (check.at_least is None or value >= check.at_least))
    measured = format_number(value)
    return Verdict(name, passed, measured, bound,
                   "" if passed else f"{check.metric} = {measured}, not {bound}", float(value))


@dataclass(frozen=True)
class _Pattern:
    text: str  # as written
    kind: str
    ids: frozenset[int] | None
    detail: str

    @classmethod
    def parse(cls, text: str) -> _Pattern:
        match = _PATTERN.match(text)
        ids = match.group("ids")
        return cls(text, match.group("kind"), None if ids is None else _ids(ids),
                   match.group("text"))

    def matches(self, event: Mapping) -> bool:
        return (event.get("kind") == self.kind
                and (self.ids is None or frozenset(event.get("segments", ())) == self.ids)
                and self.detail in str(event.get("detail", "")))


def _event_text(event: Mapping) -> str:
    ids = event.get("segments")
    where = f" [{', '.join(map(str, ids))}]" if ids else ""
    detail = f" {event['detail']}" if event.get("detail") else ""
    return f"{event.get('kind')}{where}{detail} at {format_number(float(event['time']))} s"


def _events_verdict(check: Expectation, summary: Mapping) -> Verdict:
    name, bound = check.title(), check.bound_text()
    log = summary.get(check.events)
    if not isinstance(log, list):
        present = [k for k in EVENT_LOGS if isinstance(summary.get(k), list)]
        return Verdict(name, False, "missing", bound,
                       f"the summary has no {check.events} (its event logs: "
                       f"{', '.join(present) or 'none'})")
    measured, reasons = [], []
    if check.in_order:
        start, previous = 0, None
        for pattern in map(_Pattern.parse, check.in_order):
            k = next((k for k in range(start, len(log)) if pattern.matches(log[k])), None)
            if k is None:
                after = f" after {_event_text(log[previous])}" if previous is not None else ""
                reasons.append(f"no {pattern.text!r}{after}")
                break
            measured.append(_event_text(log[k]))
            start, previous = k + 1, k
    for pattern in map(_Pattern.parse, check.none_of):
        hits = [e for e in log if pattern.matches(e)]
        if hits:
            reasons.append(f"{pattern.text!r} happened: {_event_text(hits[0])}")
    if check.none_of and not reasons:
        measured.append(f"no match in {len(log)} events")
    passed = not reasons
    return Verdict(name, passed, "; ".join(measured) or "no match", bound, "; ".join(reasons))


def contact_regions(checks: Sequence[Expectation]) -> list[str]:
    """The ISO/TS 15066 body regions the scenario's contact represents: those its
    checks name (in order, once each), else :data:`~drake_skin.iso15066.DEFAULT_REGION`."""
    named = list(dict.fromkeys(c.iso15066_region for c in checks if c.iso15066_region))
    return named or [DEFAULT_REGION]


__all__ = ["EVENT_LOGS", "SUMMARY_PREFIX", "Expectation", "Verdict", "contact_regions",
           "evaluate", "format_number", "metric_value", "validate_checks"]
