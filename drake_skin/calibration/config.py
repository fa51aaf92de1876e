"""Settings of the calibration procedure: :class:`CalibrationConfig` and the check points.

Light (the standard library, :mod:`drake_skin.checks` and :mod:`drake_skin.errors`
only): ``drake-skin calibrate --config`` loads it with pydrake's ``yaml_load_typed``, and
:func:`drake_skin.calibration.sim.sim_calibration_config` starts from it.
"""

# No `from __future__ import annotations`: CalibrationConfig is loaded with
# pydrake's yaml_load_typed, which needs the real field types.

from dataclasses import dataclass

from drake_skin.checks import (
    NON_NEGATIVE,
    NON_NEGATIVE_INT,
    POSITIVE,
    POSITIVE_INT,
    check_config,
    checked,
)
from drake_skin.errors import ConfigError

__all__ = ["CalibrationConfig"]

#: Check points (λ, α), in order; ``CalibrationConfig.check_points`` takes the first ones.
CHECK_POINTS = ((0.5, 0.5), (0.3, 0.7), (0.7, 0.3), (0.3, 0.3), (0.7, 0.7))


@dataclass
class CalibrationConfig:
    """Settings of the calibration procedure (defaults are for a person pressing)."""

    # Distance [m] of the corner points from the patch edges: a fingertip on the
    # very corner would also press the neighbouring segments.
    corner_inset: float = checked(NON_NEGATIVE, default=0.012)
    # ... but at most this fraction of a side (small patches, e.g. the pads; < 0.5).
    max_inset: float = checked(NON_NEGATIVE, default=0.2)
    # Points besides the four corners: "auto" (edge midpoints and centre on
    # curved, non-rectangular or small patches), "none", or "all" (on every patch).
    extra_points: str = "auto"
    # A patch with a side shorter than this [m] is small (a few millimetres of
    # pressing error are a large part of it: more points average them out).
    small_side: float = checked(POSITIVE, default=0.05)
    # A press counts once its pressure (previous k_press, new tare) reaches this [N].
    min_pressure: float = checked(POSITIVE, default=1.0)
    # No press within this long after the prompt is a TIMEOUT [s].
    press_timeout: float = checked(POSITIVE, default=10.0)
    # No stable reading within this long after the first touch is UNSTABLE [s].
    stable_timeout: float = checked(POSITIVE, default=5.0)
    # A reading is stable when over this window [s] ...
    stable_window: float = checked(POSITIVE, default=0.15)
    # ... at least this many frames of the pressed segment arrived ...
    min_window_frames: int = checked(POSITIVE_INT, default=5)
    # ... u_x and u_y each stayed within this band (max - min) [V] ...
    stable_tolerance: float = checked(POSITIVE, default=0.03)
    # ... and the pressure (and the force gauge) within this fraction of its mean.
    pressure_tolerance: float = checked(POSITIVE, default=0.1)
    # A segment's last frame counts as its current state for this long [s].
    fresh_age: float = checked(POSITIVE, default=0.05)
    # Two segments pressed together for this long are a MULTIPLE_SEGMENTS mistake [s].
    multiple_hold: float = checked(NON_NEGATIVE, default=0.05)
    # After each attempt, nothing may be touched for this long before the next prompt [s].
    release_hold: float = checked(NON_NEGATIVE, default=0.1)
    # Idle time for the tare [s], the idle frames it needs per segment, and the
    # time after which a segment without idle frames is an error [s].
    tare_duration: float = checked(POSITIVE, default=2.0)
    tare_min_frames: int = checked(POSITIVE_INT, default=3)
    tare_timeout: float = checked(POSITIVE, default=10.0)
    # With more than four points: a point that the fitted calibration locates
    # farther than this [m] from where it was asked for is asked again (the worst first).
    max_residual: float = checked(POSITIVE, default=0.008)
    # Pull the fit towards the previous calibration (fit_quad's MAP estimate):
    # the expected spread [V] of the true corners around it (0: plain least
    # squares; a segment whose plain fit contradicts it gets the plain fit) and
    # the pressing accuracy [m] of the user (one sigma per direction).  It
    # matters on small patches, where millimetres of pressing error exceed the
    # distortion.
    prior_spread: float = checked(NON_NEGATIVE, default=0.3)
    press_accuracy: float = checked(NON_NEGATIVE, default=0.002)
    # Attempts per point before the calibration stops with an error (progress kept).
    max_attempts: int = checked(POSITIVE_INT, default=8)
    # Check points per segment after the calibration (0..5; for the report).
    check_points: int = checked(NON_NEGATIVE_INT, default=3)

    def validate(self, where: str = "calibration config") -> None:
        """The declared rules (:func:`~drake_skin.checks.check_config`), then the
        choices, ranges and orderings they cannot say; ConfigError naming the field."""
        def need(ok: bool, name: str, message: str) -> None:
            if not ok:
                raise ConfigError(message, where=where, field=name)

        check_config(self, where=where)
        need(self.extra_points in ("auto", "none", "all"), "extra_points",
             f"must be auto, none or all, got {self.extra_points!r}")
        need(self.max_inset < 0.5, "max_inset", f"must be in [0, 0.5), got {self.max_inset}")
        need(self.check_points <= len(CHECK_POINTS), "check_points",
             f"must be 0..{len(CHECK_POINTS)}, got {self.check_points}")
        need(self.tare_timeout >= self.tare_duration, "tare_timeout",
             f"must be >= tare_duration ({self.tare_duration}), got {self.tare_timeout}")
