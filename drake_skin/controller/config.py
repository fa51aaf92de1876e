"""Settings of the controller's stages: the config dataclasses scenarios load.

One place for every controller stage's settings, in pipeline order: the segment
geometry mapper (:class:`MapperConfig`), the tactile alphabet
(:class:`AlphabetConfig` and its words) and the mode manager
(:class:`ModeManagerConfig`, its task phases and mode assignments), the force
laws of the link wrench aggregator (:class:`ForceLawConfig`) and the
P-controller (:class:`ControllerConfig`).  The systems that use them live in
their stage's modules; this module imports no Drake systems (and no numba), so
:mod:`drake_skin.scenario` composes these without loading the systems.
"""

# No `from __future__ import annotations` here: yaml_load_typed reads the real
# field types of these dataclasses.

from dataclasses import dataclass, field
from pathlib import Path

from pydrake.common.yaml import yaml_load_typed

from drake_skin.checks import (
    FRACTION,
    NON_NEGATIVE,
    NON_NEGATIVE_INT,
    POSITIVE,
    POSITIVE_INT,
    check_config,
    checked,
)
from drake_skin.errors import ConfigError, config_error_from
from drake_skin.signals import DEFAULT_OUTSIDE_TOL, NUM_ARM_JOINTS

# --------------------------------------------------------------------------- segment mapper


@dataclass
class MapperConfig:
    """Settings of the segment geometry mapper (times in seconds, pressures in newtons)."""

    # Control period [s]: one ingest per tick (the frame sources' period).
    period: float = checked(POSITIVE, default=0.001)
    # A contact starts when the pressure reaches this [N] ...
    on_threshold: float = checked(NON_NEGATIVE, default=0.5)
    # ... and ends when it falls to this or below [N] (hysteresis; <= on_threshold).
    off_threshold: float = checked(NON_NEGATIVE, default=0.25)
    # A segment with no good frame for longer than this is stale [s]
    # (2.5 x the 100 ms keep-alive period of skin_protocol.TransmitConfig).
    stale_timeout: float = checked(POSITIVE, default=0.25)
    # Readings outside the quad by at most this [fraction of the patch side] are
    # clamped and used; further out they are rejected (OUTSIDE_QUAD).
    outside_tol: float = checked(NON_NEGATIVE, default=DEFAULT_OUTSIDE_TOL)
    # A segment's frames may repeat its last counter this many times in a row
    # (DUPLICATE, ignored: CAN delivers a frame twice when an error hits the last bit
    # of its end of frame); the next repeat is STUCK.  A whole number >= 0.
    max_repeats: int = checked(NON_NEGATIVE_INT, default=1)
    # A pressed frame whose data (voltage codes and status bits, all but the counter)
    # arrived unchanged more than this long ago is STUCK [s]: a frozen ADC behind a
    # running counter.  A pressed segment sends every 10 ms and its ADC noise moves
    # the codes; 0.5 s (5 keep-alive periods, 50 pressed frames) of identical codes
    # is no real press.  Idle keep-alives are exempt (their data never change).
    stuck_timeout: float = checked(POSITIVE, default=0.5)
    # The DBC file of the skin frames; "" = the bundled models/can/skin.dbc.
    dbc_path: str = ""

    def __post_init__(self):
        self.validate()

    def validate(self, where: str = "mapper") -> None:
        """Raise ``ConfigError`` (a ``ValueError``) naming the field of a value out of its
        range or inconsistent (YAML loading skips __post_init__)."""
        check_config(self, where=where)
        if self.off_threshold > self.on_threshold:
            raise ConfigError(f"must be <= on_threshold, got off_threshold="
                              f"{self.off_threshold}, on_threshold={self.on_threshold}",
                              where=where, field="off_threshold")


# --------------------------------------------------------------------------- tactile alphabet


#: Tap selectors with a fixed meaning (anything else names a link or a group).
TAP_ANY = "any"  # any segment
TAP_SAME = "same"  # the segment of the previous tap
#: Action targets with a fixed meaning (anything else names a link or a group).
TARGET_TAPPED = "tapped"  # the segments that carried the taps
TARGET_ALL = "all"  # every segment

#: A mode in YAML: its name (any case).  YAML reads a bare ``OFF`` as the boolean
#: false, so ``False`` is accepted as OFF (``True``, a bare ON, is an error).
ModeName = str | bool


@dataclass
class ActionConfig:
    """What a recognised pattern does."""

    # Mode to set (OFF, PUSH, PULL, OBSTACLE, EXPLORE, GRASP, CALIBRATE); "" = none.
    set_mode: ModeName = ""
    # Segments that get `set_mode`: "tapped" (those that carried the taps), "all",
    # or a link name or group name (all segments on those links).
    target: str = TARGET_TAPPED
    # Behaviour command to issue (one of BEHAVIOUR_COMMANDS); "" = none.
    command: str = ""


@dataclass
class PatternConfig:
    """One word of the alphabet: a sequence of taps and the breaks between them."""

    # Unique name, used in the event log.
    name: str = ""
    # Per tap, which segment may carry it: "any", "same" (the previous tap's
    # segment), or a link name or group name.  At least two taps.
    taps: list[str] = field(default_factory=list)
    # Per break between consecutive taps (len(taps) - 1): "short", "long" or "any".
    breaks: list[str] = field(default_factory=list)
    # Total window [s] from the first press to the last release; None = no limit.
    max_duration: float | None = checked(POSITIVE, default=None)
    # What the pattern does when recognised.
    action: ActionConfig = field(default_factory=ActionConfig)


def _default_groups() -> dict[str, list[str]]:
    return {"left_pad": ["finger_left"], "right_pad": ["finger_right"],
            "gripper_pads": ["finger_left", "finger_right"]}


def _default_patterns() -> list[PatternConfig]:
    return [
        PatternConfig(name="double_tap_short", taps=[TAP_ANY, TAP_SAME], breaks=["short"],
                      action=ActionConfig(set_mode="PUSH")),
        PatternConfig(name="double_tap_long", taps=[TAP_ANY, TAP_SAME], breaks=["long"],
                      action=ActionConfig(set_mode="PULL")),
        PatternConfig(name="grasp", taps=["left_pad", "right_pad", "left_pad", "right_pad"],
                      breaks=["short", "short", "short"], max_duration=1.0,
                      action=ActionConfig(set_mode="GRASP", target="gripper_pads",
                                          command="gripper_close")),
    ]


@dataclass
class AlphabetConfig:
    """Timing windows and patterns of the tactile alphabet (``alphabet.yaml``).

    The embedded defaults equal the bundled file; all windows are inclusive
    ``[min, max]`` in seconds.
    """

    # A press of this length is a tap (a pulse); shorter is chatter, longer is motion.
    pulse: list[float] = checked(POSITIVE, default_factory=lambda: [0.03, 0.25])
    # A break (release -> next press) in this window is "short".
    short_break: list[float] = checked(NON_NEGATIVE, default_factory=lambda: [0.08, 0.30])
    # A break in this window is "long"; it must lie above `short_break`.
    long_break: list[float] = checked(NON_NEGATIVE, default_factory=lambda: [0.40, 0.90])
    # A sustained (motion) press survives contact dropouts up to this long [s]
    # (a finger chasing an evading link bounces); must be below short_break min.
    release_debounce: float = checked(NON_NEGATIVE, default=0.05)
    # A press that starts while a sustained press on the same link is held, or this
    # soon [s] after one ended, is motion at once, with no hold-back: the user is
    # guiding the robot (a finger following an evading link touches it again and
    # again; a second contact on a guided link pushes at once).  0 turns it off.
    motion_resume: float = checked(NON_NEGATIVE, default=0.5)
    # Named sets of links ("roles"), usable as tap selectors and action targets.
    groups: dict[str, list[str]] = field(default_factory=_default_groups)
    # The words; the first that matches a finished sequence wins.
    patterns: list[PatternConfig] = field(default_factory=_default_patterns)


# --------------------------------------------------------------------------- modes


@dataclass
class ModeAssignment:
    """Modes for some segments, by link (or alphabet group) and by segment id.

    Applied in order: ``default`` to every segment, then ``links``, then
    ``segments``; a segment named nowhere keeps its mode when ``default`` is "".
    """

    # Mode name for every segment; "" leaves segments not named below unchanged.
    # (A bare OFF, which YAML reads as false, means OFF.)
    default: ModeName = ""
    # Link name or alphabet group name -> mode name.
    links: dict[str, ModeName] = field(default_factory=dict)
    # Segment id (as a string key) -> mode name.
    segments: dict[str, ModeName] = field(default_factory=dict)


@dataclass
class PhaseConfig:
    """One phase of the task description."""

    # Name, shown in the event log.
    name: str = ""
    # Start time [s]; None: when the previous phase's `duration` ends (first phase: 0).
    start: float | None = checked(NON_NEGATIVE, default=None)
    # Length [s]; None: until the next phase starts (the last phase: forever).
    duration: float | None = checked(POSITIVE, default=None)
    # Modes the phase's segments need, applied when it starts.
    modes: ModeAssignment = field(default_factory=ModeAssignment)
    # Name of the phase's autonomous motion, interpreted by later stages ("" = none).
    motion: str = ""


def _default_initial_modes() -> ModeAssignment:
    return ModeAssignment(default="PUSH", links={"gripper_pads": "OFF"})


@dataclass
class ModeManagerConfig:
    """The mode manager: initial modes, task phases, alphabet, hold-back."""

    # Control period [s] of the mode machine's update.
    period: float = checked(POSITIVE, default=1e-3)
    # Modes at t = 0 (before the first phase applies its own).
    initial: ModeAssignment = field(default_factory=_default_initial_modes)
    # The task description: phases in time order (empty: no phases).
    phases: list[PhaseConfig] = field(default_factory=list)
    # The tactile alphabet (the defaults equal models/skin/alphabet.yaml).
    alphabet: AlphabetConfig = field(default_factory=AlphabetConfig)
    # Modes whose contacts reach the motion stage without the hold-back.
    immediate_modes: list[ModeName] = field(default_factory=lambda: ["OBSTACLE", "EXPLORE"])
    # Most events kept in the event log.
    max_events: int = checked(POSITIVE_INT, default=10000)


def load_mode_config(filename: str | Path | None = None, *,
                     data: str | None = None) -> ModeManagerConfig:
    """Load a :class:`ModeManagerConfig` from a YAML file or string (unknown fields rejected)."""
    where = str(filename) if data is None else "<string>"
    if data is None and (filename is None or not Path(filename).exists()):
        raise ConfigError("file not found", where=where)
    try:
        return yaml_load_typed(schema=ModeManagerConfig,
                               filename=None if data is not None else str(filename), data=data,
                               retain_map_defaults=False)
    except Exception as exc:  # YAML syntax, a value of the wrong type
        raise config_error_from(exc, where=where) from None


# --------------------------------------------------------------------------- force laws


@dataclass
class TaskConfig:
    """A task held while the skin moves the arm: the pose of one body (``frame``)
    is held, and the skin's joint motion acts in the null space of that body's
    Jacobian (:mod:`drake_skin.controller.task_hold`, docs/errata.md)."""

    # Hold the frame's pose from the start of the run (false: no task stage)
    enabled: bool = False
    # The body whose pose is held (a body of the robot model)
    frame: str = "gripper_palm"
    # [1/s] how fast a pose error is corrected (frame velocity per error)
    gain: float = checked(POSITIVE, default=10.0)
    # [m] damping of the least-squares inverse near singularities (J^T (J J^T +
    # damping^2 I)^-1)
    damping: float = checked(POSITIVE, default=0.02)
    # [-] Give way: the share of the frame motion a touch asks for (the part the
    # null space cannot give) that the held pose follows, up to the bounds below;
    # 0: the task never gives way, the touch is answered in the null space only
    give_way: float = checked(FRACTION, default=0.0)
    # [m] Give way: how far the held position may move from where it started
    max_offset: float = checked(NON_NEGATIVE, default=0.05)
    # [rad] Give way: how far the held orientation may turn from where it started
    max_angle: float = checked(NON_NEGATIVE, default=0.1745)
    # Hold the base still while the task is held (its motion would move the frame)
    hold_base: bool = True
    # Names of the task phases (modes.phases) during which the pose is held, taken
    # when such a phase starts and let go when it ends; empty: the whole run
    phases: list[str] = field(default_factory=list)


@dataclass
class ForceLawOverride:
    """Per-link or per-segment override of :class:`ForceLawConfig`; ``None`` inherits."""

    g_push: float | None = checked(POSITIVE, default=None)
    g_pull: float | None = checked(POSITIVE, default=None)
    p_ref: float | None = checked(NON_NEGATIVE, default=None)
    p_min: float | None = checked(NON_NEGATIVE, default=None)
    onset_time: float | None = checked(NON_NEGATIVE, default=None)
    onset_gain: float | None = checked(FRACTION, default=None)
    onset_power: float | None = checked(POSITIVE, default=None)


@dataclass
class ForceLawConfig:
    """Gains of the Push and Pull force laws (YAML-loadable with ``yaml_load_typed``).

    Resolution order: ``per_segment`` (keyed by segment id) over ``per_link``
    (keyed by body name) over the global values.
    """

    # [-] Push: motion force per newton of pressure
    g_push: float = checked(POSITIVE, default=1.0)
    # [-] Pull: motion force per newton of pressure error (1.0 oscillates in closed
    # loop on the upper arm: its surface moves ~6 cm/s per newton)
    g_pull: float = checked(POSITIVE, default=0.5)
    # [N] Pull: the pressure at which the surface rests
    p_ref: float = checked(NON_NEGATIVE, default=2.0)
    # [N] Pull: below this pressure the contact counts as lost
    p_min: float = checked(NON_NEGATIVE, default=0.5)
    # [s] Onset: over a touch's first onset_time seconds in its law (Push: since the
    # touch began; Pull: since it engaged) the motion force grows from onset_gain
    # times the law's to all of it, as onset_gain + (1 - onset_gain) (t /
    # onset_time)^onset_power, so a brief knock moves the robot much less than a
    # steady lean (0: off, the whole force at once).  Meant for Push with PUSH in
    # modes.immediate_modes (no hold-back); docs/errata.md, scenario push_onset.
    onset_time: float = checked(NON_NEGATIVE, default=0.0)
    # [-] Onset: the share of the law's force at a touch's first instant (0..1)
    onset_gain: float = checked(FRACTION, default=1.0)
    # [-] Onset: the ramp's power (1: linear; 2: a knock moves the robot less for
    # the same answer to a lean)
    onset_power: float = checked(POSITIVE, default=1.0)
    per_link: dict[str, ForceLawOverride] = field(default_factory=dict)
    per_segment: dict[str, ForceLawOverride] = field(default_factory=dict)  # key: segment id


# --------------------------------------------------------------------------- P-controller


@dataclass
class ControllerConfig:
    """Gains and limits of :class:`ReactiveController` (YAML-loadable).

    Per-joint arm entries are lists of one value (used for all 8 joints) or 8.
    Arm velocity / acceleration limits are the smaller of these and the plant's.
    """

    period: float = checked(POSITIVE, default=1e-3)  # [s] control period (zero-order hold)
    arm_gain: list[float] = checked(POSITIVE, default_factory=lambda: [0.2])  # [rad/s per N m]
    arm_v_max: list[float] = checked(POSITIVE, default_factory=lambda: [1.0])  # [rad/s]
    arm_a_max: list[float] = checked(POSITIVE, default_factory=lambda: [4.0])  # [rad/s^2]
    # [rad] q_d stays this far inside the joint limits
    arm_limit_margin: float = checked(NON_NEGATIVE, default=0.02)
    arm_tracking_bound: float = checked(POSITIVE, default=0.05)  # [rad] max |q_d - q_measured|
    # [m/s per N] forward speed per forward force (0: the base does not drive)
    base_k_v: float = checked(NON_NEGATIVE, default=0.05)
    # [rad/s per N m] turn rate per yaw moment (0: the base does not turn)
    base_k_omega: float = checked(NON_NEGATIVE, default=0.2)
    # [rad/s per N] turn rate per sideways force (0: off)
    base_k_lateral: float = checked(NON_NEGATIVE, default=0.1)
    base_v_max: float = checked(POSITIVE, default=0.5)  # [m/s]
    base_omega_max: float = checked(POSITIVE, default=1.0)  # [rad/s]
    base_a_max: float = checked(POSITIVE, default=1.0)  # [m/s^2]
    base_alpha_max: float = checked(POSITIVE, default=2.0)  # [rad/s^2]
    gripper_gap_min: float = checked(NON_NEGATIVE, default=0.0)  # [m]
    # [m] (the model's fingers travel 0..5 cm each)
    gripper_gap_max: float = checked(POSITIVE, default=0.1)
    gripper_speed_max: float = checked(POSITIVE, default=0.1)  # [m/s]
    # [m] commanded until a request arrives
    gripper_initial_gap: float = checked(NON_NEGATIVE, default=0.06)
    # Run the stage table in one LeafSystem (drake_skin.controller.fused.FusedStages:
    # the same numbers, less per-tick dispatch) instead of one LeafSystem per stage.
    fused: bool = False


def validate_controller_config(config: ControllerConfig, where: str = "controller") -> None:
    """Raise ``ConfigError`` naming the field of a value out of its range (the declared
    rules) or inconsistent with another (list sizes, the gripper's gaps)."""
    check_config(config, where=where)
    for name in ("arm_gain", "arm_v_max", "arm_a_max"):
        size = len(getattr(config, name))
        if size not in (1, NUM_ARM_JOINTS):
            raise ConfigError(f"needs 1 value (for every joint) or {NUM_ARM_JOINTS}, got "
                              f"{size}", where=where, field=name)
    if config.gripper_gap_min > config.gripper_gap_max:
        raise ConfigError(f"must be <= gripper_gap_max ({config.gripper_gap_max}), got "
                          f"{config.gripper_gap_min}", where=where, field="gripper_gap_min")
    if not config.gripper_gap_min <= config.gripper_initial_gap <= config.gripper_gap_max:
        raise ConfigError(f"must lie in [gripper_gap_min, gripper_gap_max] = "
                          f"[{config.gripper_gap_min}, {config.gripper_gap_max}], got "
                          f"{config.gripper_initial_gap}", where=where,
                          field="gripper_initial_gap")
