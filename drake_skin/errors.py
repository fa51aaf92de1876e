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
        self.where = where
        self.item = item
        self.field = field
        parts = [p for p in (where, item, field) if p]
        super().__init__(": ".join([*parts, message]))


class CalibrationError(ConfigError):
    """A calibration (voltage quads, tare, gains) is unusable."""


class BusError(DrakeSkinError):
    """A CAN bus could not be opened, or failed while in use."""
