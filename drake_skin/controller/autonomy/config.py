"""The autonomy's config dataclasses: :class:`AutonomyConfig` and what it composes.

The motion kinds a phase's ``motion`` names, chosen in YAML by tag (the class
name: ``!JointMove``, ``!BaseDrive``, ``!CartesianMove``, ``!Explore`` with its
:class:`Probe` list, ``!Wriggle``), :class:`ObstacleConfig` (Obstacle
Detection), :class:`EnvironmentModelConfig` and :class:`HandoverConfig`.
Dataclasses only, so that :mod:`drake_skin.scenario` composes them without
importing the systems.
"""

# No `from __future__ import annotations` here: the config dataclasses are loaded
# with yaml_load_typed, which reads the real field types.

from dataclasses import dataclass, field

from drake_skin.checks import (
    FINITE,
    NON_NEGATIVE,
    NON_NEGATIVE_INT,
    POSITIVE,
    POSITIVE_INT,
    checked,
    in_range,
)

#: An angle between two directions [deg].
_HALF_TURN_DEG = in_range(0.0, 180.0)


@dataclass
class JointMove:
    """A straight line in arm joint space."""

    # Arm joint angles [rad] (8 values), or offsets from the start with `relative`.
    target: list[float] = checked(FINITE, default_factory=list)
    # The target is an offset from the arm's angles when the motion starts.
    relative: bool = False
    # Speed [rad/s] and acceleration [rad/s^2] of the joint with the longest way
    # (a trapezoidal profile, so the motion ends without overshoot).
    speed: float = checked(POSITIVE, default=0.2)
    acceleration: float = checked(POSITIVE, default=1.0)
    # Done when every joint is this close [rad] to the target ...
    tolerance: float = checked(NON_NEGATIVE, default=0.005)
    # ... or this long [s] after the reference reached it.
    settle_time: float = checked(NON_NEGATIVE, default=1.0)


@dataclass
class BaseDrive:
    """The platform drives with a constant twist for a while."""

    # Forward speed [m/s] and turn rate [rad/s].
    v: float = checked(FINITE, default=0.0)
    omega: float = checked(FINITE, default=0.0)
    # Driving time [s] (a pause does not count).
    duration: float = checked(POSITIVE, default=1.0)


@dataclass
class CartesianMove:
    """A point of a link moves along a straight line in the world."""

    # The link (a body of the robot) and the point on it [m], link frame.
    link: str = "arm_link5"
    point: list[float] = checked(FINITE, default_factory=lambda: [0.0, 0.0, 0.0])
    # Direction (world; normalized) and length [m] of the line.
    direction: list[float] = checked(FINITE, default_factory=lambda: [0.0, 0.0, 1.0])
    distance: float = checked(POSITIVE, default=0.05)
    # Speed [m/s] and acceleration [m/s^2] along it (trapezoidal profile).
    speed: float = checked(POSITIVE, default=0.05)
    acceleration: float = checked(POSITIVE, default=0.5)
    # Done when the point is this close [m] to the end (or `settle_time` [s] after).
    tolerance: float = checked(NON_NEGATIVE, default=0.002)
    settle_time: float = checked(NON_NEGATIVE, default=1.0)
    # Hold the link's orientation (as far as the joints allow) while moving.
    hold_orientation: bool = True


@dataclass
class Probe:
    """One probe of an exploration."""

    # Offsets [m] of the link point from its position at the start of the
    # exploration (world), visited in order by free moves before the search.
    via: list[list[float]] = checked(FINITE, default_factory=list)
    # Search direction (world; normalized): the guarded move.
    direction: list[float] = checked(FINITE, default_factory=lambda: [0.0, 0.0, -1.0])
    # Give up the probe after this far [m] without contact.
    max_distance: float = checked(POSITIVE, default=0.15)
    # After the contact, trace the surface along these legs [m] (world vectors,
    # projected on the touched plane), keeping the pressure near trace_force.
    trace: list[list[float]] = checked(FINITE, default_factory=list)


@dataclass
class Explore:
    """Exploration: guarded probes of one link point, contacts recorded in the world."""

    # The exploring link and its controlled point [m], link frame.
    link: str = "arm_link5"
    point: list[float] = checked(FINITE, default_factory=lambda: [0.0, 0.0, 0.0])
    # The probes, in order.
    probes: list[Probe] = field(default_factory=list)
    # Offsets [m] (as `via`) visited at the end; [[0, 0, 0]] returns to the start.
    home: list[list[float]] = checked(FINITE, default_factory=lambda: [[0.0, 0.0, 0.0]])
    # Speeds [m/s]: free moves (braking at `acceleration` [m/s^2] into each
    # target), the guarded search, tracing.
    free_speed: float = checked(POSITIVE, default=0.1)
    acceleration: float = checked(POSITIVE, default=0.5)
    search_speed: float = checked(POSITIVE, default=0.02)
    trace_speed: float = checked(POSITIVE, default=0.03)
    # The first EXPLORE contact with this pressure [N] or more ends the search.
    contact_force: float = checked(POSITIVE, default=1.0)
    # Pressure [N] kept while tracing, and the force loop's gain [m/s per N].
    trace_force: float = checked(POSITIVE, default=1.5)
    force_gain: float = checked(POSITIVE, default=0.004)
    # Tracing ends when contact is lost for this long [s].
    trace_lost_time: float = checked(NON_NEGATIVE, default=0.3)
    # Back-off distance [m] along the contact normal after a probe.
    back_off: float = checked(POSITIVE, default=0.02)
    # Recorded points of one segment are at least this far apart [m].
    record_spacing: float = checked(NON_NEGATIVE, default=0.005)
    # A free move arrives when the point is this close [m] to its target.
    tolerance: float = checked(POSITIVE, default=0.003)
    # Hold the link's orientation at the start (as far as the joints allow).
    hold_orientation: bool = True


@dataclass
class Wriggle:
    """An oscillation of one arm joint: ``q(τ) = q0 + A sin³(2π f τ)``, ``cycles / f`` long."""

    # The joint (arm_joint1 .. arm_joint8); the wrist's roll (arm_joint7) turns the object.
    joint: str = "arm_joint7"
    # Amplitude A [rad] (the extremes are exactly ±A).
    amplitude: float = checked(FINITE, default=0.08)
    # Frequency f [Hz]: 2 Hz gives left-right-left-right in one second.
    frequency: float = checked(POSITIVE, default=2.0)
    # Number of full cycles.
    cycles: float = checked(POSITIVE, default=2.0)

    @property
    def duration(self) -> float:
        return self.cycles / self.frequency


# The motion kinds, chosen in YAML by tag (!JointMove, !BaseDrive, ...).
Motion = JointMove | BaseDrive | CartesianMove | Explore | Wriggle


@dataclass
class ObstacleConfig:
    """Obstacle Detection: what stops, reverses and pauses an autonomous motion."""

    # Watch OBSTACLE-mode contacts at all.
    enabled: bool = True
    # A contact is in the direction of motion when the angle between the
    # segment's outward normal and the contact point's velocity under the
    # motion is below this [deg] ...
    cone_deg: float = checked(_HALF_TURN_DEG, default=75.0)
    # ... and the velocity along the normal exceeds this [m/s].
    min_speed: float = checked(NON_NEGATIVE, default=0.002)
    # A contact shorter than this [s] is a tap (None: the alphabet's pulse max).
    pulse_max: float | None = checked(POSITIVE, default=None)
    # A collision reverses the motion until the contact point moved this far [m].
    reverse_distance: float = checked(POSITIVE, default=0.05)
    # Speed [m/s] of the contact point while reversing (None: the motion's own).
    reverse_speed: float | None = checked(POSITIVE, default=None)
    # Reversing gives up after this long [s].
    reverse_timeout: float = checked(POSITIVE, default=3.0)
    # A paused phase retries its motion after this long [s] (None: stays paused).
    resume_after: float | None = checked(NON_NEGATIVE, default=None)


@dataclass
class EnvironmentModelConfig:
    """How contact points become a surface."""

    # A vertex closer than this [m] to a vertex of its patch is not inserted.
    min_spacing: float = checked(NON_NEGATIVE, default=0.004)
    # A vertex joins a patch if its normal is within this angle [deg] of the patch's ...
    normal_angle_deg: float = checked(_HALF_TURN_DEG, default=30.0)
    # ... and it lies within this distance [m] of the patch plane.
    plane_distance: float = checked(POSITIVE, default=0.012)
    # Triangles with an edge longer than this [m] are dropped, and slivers
    # with a smallest altitude below min_triangle_height [m].
    max_edge: float = checked(POSITIVE, default=0.08)
    min_triangle_height: float = checked(NON_NEGATIVE, default=0.001)
    # Period [s] at which the diagram system takes in new contacts.
    update_period: float = checked(POSITIVE, default=0.01)


@dataclass
class HandoverConfig:
    """The hand-over dialogue (see :mod:`drake_skin.controller.autonomy.handover`)."""

    # Run the dialogue at all.
    enabled: bool = False
    # Segment ids of the left and the right gripper pad.
    left_pad: int = checked(POSITIVE_INT, default=44)
    right_pad: int = checked(POSITIVE_INT, default=45)
    # Both pads at least this pressure [N]: the object is held.
    grip_pressure: float = checked(POSITIVE, default=2.0)
    # Held with the fingers at rest this long [s]: grasped.
    settle: float = checked(NON_NEGATIVE, default=0.3)
    # Gap rate [m/s] (low-passed) below which the fingers are at rest.
    finger_rest_speed: float = checked(POSITIVE, default=0.005)
    # Time [s] from grasped to the robot's wriggle.
    ready_delay: float = checked(NON_NEGATIVE, default=0.2)
    # The robot's ready-to-hand-over wriggle.
    wriggle: Wriggle = field(default_factory=Wriggle)
    # Time [s] after the wriggle before listening; the baseline is taken over it.
    quiet: float = checked(NON_NEGATIVE, default=0.3)
    # A load event: the pad load difference moves this far [N] from its baseline
    # (low-passed; the chatter of a closed gripper stays within about ±2.4 N in
    # the bundled scenario, a user's push reaches about ±8 N).
    threshold: float = checked(POSITIVE, default=4.0)
    # This many alternating load events (at least 2) ...
    alternations: int = checked(POSITIVE_INT, default=4)
    # ... within this window [s] (first to last event) are the user's wriggle.
    window: float = checked(POSITIVE, default=1.0)
    # A release is done when both pads are below grip_pressure, or after this [s].
    release_timeout: float = checked(NON_NEGATIVE, default=1.0)
    # Time constant [s] of the first-order low-pass on the pad pressures and
    # the finger speed.  A closed gripper chatters (fingers at about 30 Hz,
    # pad loads +-4 N, sampled unsynchronized every 10 ms by the skin); the
    # filter keeps that from looking like a wriggle or a moving finger.
    filter_time: float = checked(NON_NEGATIVE, default=0.05)


@dataclass
class AutonomyConfig:
    """Autonomous motions of the task phases, Obstacle Detection, Exploration, hand-over."""

    # Update period [s] (the control period).
    period: float = checked(POSITIVE, default=1e-3)
    # Motion name (as the phases' `motion`) -> motion, by tag.
    motions: dict[str, Motion] = field(default_factory=dict)
    # Obstacle Detection.
    obstacle: ObstacleConfig = field(default_factory=ObstacleConfig)
    # Damping [m] of the damped least squares of Cartesian moves.
    dls_damping: float = checked(POSITIVE, default=0.02)
    # Position gain [1/s] of joint and Cartesian moves (tracks the reference line).
    tracking_gain: float = checked(POSITIVE, default=2.0)
    # Null-space gain [1/s] pulling Cartesian moves toward the posture at their start.
    posture_gain: float = checked(POSITIVE, default=1.0)
    # Gain [1/s] and damping [-] of the orientation hold of Cartesian moves and
    # explorations (a secondary task in the null space of the point's motion).
    orientation_gain: float = checked(POSITIVE, default=2.0)
    orientation_damping: float = checked(POSITIVE, default=0.3)
    # Joint speed cap [rad/s] of Cartesian moves (scaled uniformly).
    joint_speed_max: float = checked(POSITIVE, default=0.8)
    # Most contacts kept on autonomy.recorded_contacts (later ones are dropped).
    max_records: int = checked(NON_NEGATIVE_INT, default=20000)
    # The environment model fed by the recorded contacts.
    environment: EnvironmentModelConfig = field(default_factory=EnvironmentModelConfig)
    # The grasp and hand-over dialogue (drake_skin.controller.autonomy.handover).
    handover: HandoverConfig = field(default_factory=HandoverConfig)


__all__ = [
    "AutonomyConfig", "BaseDrive", "CartesianMove", "EnvironmentModelConfig", "Explore",
    "HandoverConfig", "JointMove", "Motion", "ObstacleConfig", "Probe", "Wriggle",
]
