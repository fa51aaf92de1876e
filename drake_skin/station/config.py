"""Settings of the simulated station: the simulated skin and the simulated hand.

The config dataclasses scenarios load for the simulation's own parts --
:class:`SimSkinConfig` (how the simulated skin differs from the nominal layout and
how it sends), :class:`HandConfig` and its script of :class:`HandStep` (the
simulated fingertip), with :func:`check_hand_script`, the script checks that need
no robot.  The systems that use them are :mod:`drake_skin.station.sim_skin` and
:mod:`drake_skin.station.sim_hand`; this module imports no Drake systems, so
:mod:`drake_skin.scenario` loads these without them.  (The real robot's settings
are in :mod:`drake_skin.station.hardware_config`.)
"""

from dataclasses import dataclass, field

from drake_skin.checks import (
    FINITE,
    FRACTION,
    NON_NEGATIVE,
    NON_NEGATIVE_INT,
    POSITIVE,
    POSITIVE_INT,
    check_config,
    checked,
)
from drake_skin.errors import ConfigError


@dataclass
class SimSkinConfig:
    """How the simulated skin differs from the nominal layout, and how it sends."""

    # Standard deviation [V] of the seeded per-corner distortion of the true
    # voltage quads against the nominal calibration (0: the nominal is true).
    quad_distortion: float = checked(NON_NEGATIVE, default=0.15)
    # Relative spread of the true pressure gains (0.05 = ±5 % one sigma).
    k_press_spread: float = checked(NON_NEGATIVE, default=0.0)
    # Standard deviation [V] of the true zero-pressure baselines (the tare).
    tare_spread: float = checked(NON_NEGATIVE, default=0.0)
    # Reading noise [V] (one sigma) on u_x, u_y and on the pressure channel.
    voltage_noise: float = checked(NON_NEGATIVE, default=0.002)
    pressure_noise: float = checked(NON_NEGATIVE, default=0.002)
    # A segment counts as pressed (sends at its fast rate) above this force [N].
    press_threshold: float = checked(NON_NEGATIVE, default=0.1)
    # Tick of the skin's electronics [s].
    period: float = checked(POSITIVE, default=0.001)
    # Shortest interval between frames of a pressed segment [s]; 10 ms keeps 45
    # pressed segments at 61 % of a 1 Mbit/s bus (docs/can_protocol.md).
    min_interval: float = checked(POSITIVE, default=0.010)
    # Keep-alive period of an idle segment [s] (>= min_interval).
    keepalive_period: float = checked(POSITIVE, default=0.1)
    # Segment ids that never send (dead electronics), for fault tests.
    dead_segments: list[int] = checked(POSITIVE_INT, default_factory=list)


ACTIONS = ("move", "approach", "press", "hold", "advance", "retract", "slide", "tap")
# A tap step's time from its standoff to its first contact, and from its last
# contact back to the standoff [s]; taps and breaks are contact times
# (drake_skin.station.sim_hand).
TAP_RAMP = 0.015


@dataclass
class HandStep:
    """One step of the hand's script (see :mod:`drake_skin.station.sim_hand`)."""

    # One of move, approach, press, hold, advance, retract, slide, tap.
    action: str = "hold"
    # Duration of the step [s]; press: until pressed at depth; tap: of the jump
    # to `segment`, if any (the taps then take sum(taps) + sum(breaks) + 2 TAP_RAMP).
    duration: float = checked(NON_NEGATIVE, default=0.5)
    # Segment id for approach / slide / tap (0: the current one).
    segment: int = checked(NON_NEGATIVE_INT, default=0)
    # Spot on the segment's patch (lambda, alpha in [0, 1]).
    lam: float = checked(FRACTION, default=0.5)
    alpha: float = checked(FRACTION, default=0.5)
    # World position for move [m].
    position: list[float] = checked(FINITE, default_factory=list)
    # Distance outside the skin for approach and between taps [m].
    standoff: float = checked(NON_NEGATIVE, default=0.02)
    # Depth below the skin surface for press, slide and tap [m].
    depth: float = checked(NON_NEGATIVE, default=0.004)
    # Press force [N] for press / tap; > 0 overrides depth.
    force: float = checked(NON_NEGATIVE, default=0.0)
    # Distance [m] for advance (inward) and retract (outward).
    distance: float = checked(NON_NEGATIVE, default=0.0)
    # Tap contact durations [s] and the breaks without contact between them [s]
    # (len = len(taps) - 1), as the skin feels them.
    taps: list[float] = checked(POSITIVE, default_factory=list)
    breaks: list[float] = checked(POSITIVE, default_factory=list)


@dataclass
class HandConfig:
    """The simulated hand (a fingertip sphere) and its script."""

    # Add the hand to the simulation at all.
    enabled: bool = False
    # Fingertip radius [m].
    radius: float = checked(POSITIVE, default=0.008)
    # Fingertip mass [kg] (gravity is off for the hand).
    mass: float = checked(POSITIVE, default=0.1)
    # PD stiffness of the hand per axis [N/m] and damping [N s/m].
    stiffness: float = checked(POSITIVE, default=3000.0)
    damping: float = checked(POSITIVE, default=60.0)
    # The skin's contact stiffness [N/m] used to turn a force into a depth.
    skin_stiffness: float = checked(POSITIVE, default=20000.0)
    # Where the hand waits before and after its script (world) [m].
    park: list[float] = checked(FINITE, default_factory=lambda: [1.5, 1.0, 0.3])
    # The script.
    script: list[HandStep] = field(default_factory=list)


def check_hand_script(config: HandConfig, *, where: str = "hand.script") -> None:
    """The checks that need no robot: the declared rules of every field
    (:func:`~drake_skin.checks.check_config`, paths under ``hand``), then actions,
    sizes and tap lengths.  Raises ConfigError."""
    check_config(config, where=where, prefix="hand")
    if len(config.park) != 3:
        raise ConfigError("needs [x, y, z]", where=where, item="hand", field="park")
    for i, step in enumerate(config.script):
        item = f"hand.script step {i} ({step.action})"
        if step.action not in ACTIONS:
            raise ConfigError(f"unknown action {step.action!r}; one of {', '.join(ACTIONS)}",
                              where=where, item=f"hand.script step {i}", field="action")
        if step.action == "move" and len(step.position) != 3:
            raise ConfigError("needs [x, y, z]", where=where, item=item, field="position")
        if step.action == "tap":
            if len(step.breaks) != max(len(step.taps) - 1, 0):
                raise ConfigError(f"needs {max(len(step.taps) - 1, 0)} breaks for "
                                  f"{len(step.taps)} taps, got {len(step.breaks)}",
                                  where=where, item=item, field="breaks")
            if not step.taps:
                raise ConfigError("needs at least one tap", where=where, item=item,
                                  field="taps")
            if step.standoff <= 0:
                raise ConfigError(f"must be > 0 for a tap (the fingertip leaves the skin "
                                  f"between taps), got {step.standoff}", where=where,
                                  item=item, field="standoff")
