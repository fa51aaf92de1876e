"""Declared checks of configuration fields, and the one walk that applies them.

A config dataclass declares a field's rule where it declares the field::

    arm_gain: list[float] = checked(POSITIVE, default_factory=lambda: [0.2])
    friction: float = checked(NON_NEGATIVE, default=0.8)

:func:`check_config` walks a configuration (nested dataclasses, lists and
dicts of them) and raises a :class:`~drake_skin.errors.ConfigError` naming the
file and the dotted field path (``controller.arm_gain[0]``) of the first value
that breaks a rule.  Every number is checked, declared or not: NaN is never a
valid setting.  A rule applies to a number, or to every number of a list.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from drake_skin.errors import ConfigError

#: A finite number > 0 (gains, periods, limits, lengths).
POSITIVE = "a finite number > 0"
#: A finite number >= 0 (margins, friction, a gain where 0 switches a term off).
NON_NEGATIVE = "a finite number >= 0"
#: A whole number >= 0 (seeds, counts).
NON_NEGATIVE_INT = "a whole number >= 0"

_RULES = {
    POSITIVE: lambda v: math.isfinite(v) and v > 0,
    NON_NEGATIVE: lambda v: math.isfinite(v) and v >= 0,
    NON_NEGATIVE_INT: lambda v: float(v).is_integer() and v >= 0,
}


def checked(rule: str, *, default: Any = dataclasses.MISSING,
            default_factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field with a rule (:data:`POSITIVE`, :data:`NON_NEGATIVE`, ...)."""
    if rule not in _RULES:
        raise ValueError(f"unknown rule {rule!r}")
    return dataclasses.field(default=default, default_factory=default_factory,
                             metadata={"check": rule})


def _number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _fail(where: str, path: str, message: str) -> None:
    raise ConfigError(message, where=where, field=path)


def _check_value(value, path: str, rule: str | None, where: str) -> None:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        check_config(value, where=where, prefix=path)
    elif isinstance(value, list | tuple):
        for i, item in enumerate(value):
            _check_value(item, f"{path}[{i}]", rule, where)
    elif isinstance(value, dict):
        for key, item in value.items():
            _check_value(item, f"{path}.{key}", rule, where)
    elif _number(value):
        if isinstance(value, float) and math.isnan(value):
            _fail(where, path, "must be a number, got nan")
        if rule is not None and not _RULES[rule](value):
            _fail(where, path, f"must be {rule}, got {value!r}")


def check_config(config, *, where: str, prefix: str = "") -> None:
    """Check every field of the dataclass ``config`` (and what it holds) against its
    declared rule, and every number against NaN; ConfigError on the first failure."""
    for f in dataclasses.fields(config):
        path = f"{prefix}.{f.name}" if prefix else f.name
        _check_value(getattr(config, f.name), path, f.metadata.get("check"), where)


__all__ = ["NON_NEGATIVE", "NON_NEGATIVE_INT", "POSITIVE", "check_config", "checked"]
