"""The drake_skin error family.

Every error the library raises on purpose derives from :class:`DrakeSkinError`:

- :class:`ConfigError`: a scenario, skin-layout or alphabet file (or an override
  string) is malformed; the message names the file, the item and the field.
- :class:`CalibrationError`: a calibration is unusable (non-convex or degenerate
  voltage quad, inconsistent points).
- :class:`BusError`: a CAN bus could not be opened or failed while running.

Bad *arguments* to a function raise ``ValueError`` as usual.  Bad *data* on the
control path (a malformed frame, a reading outside its quad) never raises: it is
counted on a diagnostics output instead.
"""

from __future__ import annotations

import re


class DrakeSkinError(Exception):
    """Base of all drake_skin errors."""


class ConfigError(DrakeSkinError, ValueError):
    """A configuration file or value is invalid.

    ``where`` names the file (or ``<string>``), ``item`` the entry (e.g.
    ``segment 12``) and ``field`` the offending field, so the message reads
    ``layout.yaml: segment 12: normals: not unit length (|n2| = 0.7)``.
    """

    def __init__(self, message: str, *, where: str | None = None, item: str | None = None,
                 field: str | None = None):
        self.message = message
        self.where = where
        self.item = item
        self.field = field
        parts = [p for p in (where, item, field) if p]
        super().__init__(": ".join([*parts, message]))


class CalibrationError(ConfigError):
    """A calibration (voltage quads, tare, gains) is unusable."""


class BusError(DrakeSkinError):
    """A CAN bus could not be opened, or failed while in use."""


def first_line(exc: BaseException) -> str:
    """The first non-empty line of an exception's message (else its type's name)."""
    for line in str(exc).splitlines():
        if line.strip():
            return line.strip()
    return type(exc).__name__


#: A label a library puts before its message: Drake's ``error:``, an exception's class name.
_LABEL = re.compile(r"(?:[Ee]rror|ERROR|[A-Z]\w*(?:Error|Exception)):\s*")


def library_message(exc: BaseException) -> str:
    """An exception's first meaningful line, without the labels a library puts in
    front (Drake's ``error: ``, a class name like ``RuntimeError: ``), for a one-line
    ``error: ...`` that says "error" once (else the type's name)."""
    for line in str(exc).splitlines():
        line = line.strip()
        while (label := _LABEL.match(line)) is not None:
            line = line[label.end():]
        if line:
            return line
    return type(exc).__name__


def config_error_from(exc: BaseException, *, where: str, field: str | None = None
                      ) -> ConfigError:
    """A one-line :class:`ConfigError` for a loader's exception: a YAML syntax error
    with the line and column of the problem, anything else by its first line."""
    mark = getattr(exc, "problem_mark", None)  # PyYAML's MarkedYAMLError
    if mark is not None:
        problem = getattr(exc, "problem", None) or first_line(exc)
        return ConfigError(f"YAML syntax: line {mark.line + 1}, column {mark.column + 1}: "
                           f"{problem}", where=where, field=field)
    return ConfigError(first_line(exc), where=where, field=field)

