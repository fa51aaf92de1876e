"""Declared checks of configuration fields, and the one walk that applies them.

A config dataclass declares a field's rule where it declares the field::

    arm_gain: list[float] = checked(POSITIVE, default_factory=lambda: [0.2])
    friction: float = checked(NON_NEGATIVE, default=0.8)
    lam: float = checked(FRACTION, default=0.5)
    pulse_max: float | None = checked(POSITIVE, default=None)  # None: off

:func:`check_config` walks a configuration (nested dataclasses, lists and
dicts of them) and raises a :class:`~drake_skin.errors.ConfigError` naming the
file and the dotted field path (``controller.arm_gain[0]``) of the first value
that breaks a rule.  Every number is checked, declared or not: NaN is never a
valid setting.  A rule applies to a number, or to every number of a list (or
of a list of lists, or of a dict's values); ``None`` is never checked (an
optional setting left unset), a bool never passes a rule.  Structural and
cross-field checks (lengths, names, ``lower <= upper``) stay with the config
that needs them, in its ``check`` / ``validate`` method, which runs this walk
first.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

from drake_skin.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class Rule:
    """What every number of a field must be: ``text`` (as error messages and the
    scenario reference say it) and ``test``, true for a valid number."""

    text: str
    test: Callable[[float], bool] = dataclasses.field(compare=False, repr=False)

    def __str__(self) -> str:
        return self.text


def _whole(v) -> bool:
    return isinstance(v, int) or float(v).is_integer()


#: A finite number > 0 (gains, periods, limits, lengths).
POSITIVE = Rule("a finite number > 0", lambda v: math.isfinite(v) and v > 0)
#: A finite number >= 0 (margins, friction, a gain or time where 0 switches a term off).
NON_NEGATIVE = Rule("a finite number >= 0", lambda v: math.isfinite(v) and v >= 0)
#: A finite number of any sign (positions, velocities, offsets).
FINITE = Rule("a finite number", math.isfinite)
#: A whole number >= 0 (seeds, counts where 0 is meaningful).
NON_NEGATIVE_INT = Rule("a whole number >= 0", lambda v: _whole(v) and v >= 0)
#: A whole number >= 1 (segment ids, counts of at least one).
POSITIVE_INT = Rule("a whole number >= 1", lambda v: _whole(v) and v >= 1)


def in_range(low: float, high: float) -> Rule:
    """A finite number in ``[low, high]`` (both included)."""
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise ValueError(f"in_range needs finite low < high, got [{low}, {high}]")
    return Rule(f"a finite number in [{low:g}, {high:g}]", lambda v: low <= v <= high)


#: A fraction: a finite number in [0, 1] (spots on a patch, probabilities).
FRACTION = in_range(0.0, 1.0)


def checked(rule: Rule, *, default: Any = dataclasses.MISSING,
            default_factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field with a rule (:data:`POSITIVE`, :data:`NON_NEGATIVE`, ...)."""
    if not isinstance(rule, Rule):
        raise ValueError(f"unknown rule {rule!r}")
    return dataclasses.field(default=default, default_factory=default_factory,
                             metadata={"check": rule})


def rule_of(f: dataclasses.Field) -> Rule | None:
    """The rule declared on a dataclass field (None: only NaN is refused)."""
    return f.metadata.get("check")


def dotted(prefix: str, name: str) -> str:
    """The dotted path of field ``name`` of the config at ``prefix`` ("": the root)."""
    return f"{prefix}.{name}" if prefix else name


def _fail(where: str, path: str, message: str) -> None:
    raise ConfigError(message, where=where, field=path)


def _check_value(value, path: str, rule: Rule | None, where: str) -> None:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        check_config(value, where=where, prefix=path)
    elif isinstance(value, list | tuple):
        for i, item in enumerate(value):
            _check_value(item, f"{path}[{i}]", rule, where)
    elif isinstance(value, dict):
        for key, item in value.items():
            _check_value(item, f"{path}.{key}", rule, where)
    elif isinstance(value, bool):
        if rule is not None:
            _fail(where, path, f"must be {rule}, got {value!r}")
    elif isinstance(value, int | float):
        if isinstance(value, float) and math.isnan(value):
            _fail(where, path, "must be a number, got nan")
        if rule is not None and not rule.test(value):
            _fail(where, path, f"must be {rule}, got {value!r}")


def check_config(config, *, where: str, prefix: str = "") -> None:
    """Check every field of the dataclass ``config`` (and what it holds) against its
    declared rule, and every number against NaN; ConfigError on the first failure.

    ``where`` names the file (or the config) in the message, ``prefix`` the dotted
    path of ``config`` itself (``"hardware.interface"``; "" for the root)."""
    for f in dataclasses.fields(config):
        _check_value(getattr(config, f.name), dotted(prefix, f.name), rule_of(f), where)


__all__ = [
    "FINITE", "FRACTION", "NON_NEGATIVE", "NON_NEGATIVE_INT", "POSITIVE", "POSITIVE_INT",
    "Rule", "check_config", "checked", "dotted", "in_range", "rule_of",
]
