"""Autonomous motion of the task phases, with Obstacle Detection and Exploration (paper 4.3).

Every task phase (:class:`~drake_skin.modes.PhaseConfig`) names a ``motion``;
:class:`AutonomyConfig` ``.motions`` defines it, by YAML tag:

- ``!JointMove``: a straight line in arm joint space to ``target`` (or by it,
  ``relative``), the fastest joint on a trapezoidal profile (``speed``,
  ``acceleration``), tracked with a small position correction;
- ``!BaseDrive``: the platform's twist ``(v, ω)`` for ``duration`` seconds;
- ``!CartesianMove``: a link point along a world direction by ``distance``
  (trapezoidal profile; damped least squares over the arm joints, the link's
  orientation held as a secondary task in the null space of the point's
  motion -- as far as the joints upstream of the link allow -- and a pull
  toward the start posture in what is left);
- ``!Explore``: Exploration (below);
- ``!Wriggle``: an oscillation of one arm joint (:func:`~drake_skin.handover.wriggle_profile`).

:class:`AutonomousMotion` outputs the phase's motion as ``autonomy.velocity``
``[q̇_arm (8); v; ω]``, which the controller adds to its reactive command
before all its limits.

**Obstacle Detection** (paper 4.3: "each contact in the direction of motion is
interpreted as a collision and the motion is stopped and then reversed").  A
contact on a segment in OBSTACLE mode is *in the direction of motion* when its
point, moved by the motion's generalized velocity, moves into the touching
body: with ``n`` the segment's outward normal (world) and ``v = J_v(c) q̇`` the
contact point's velocity under the motion, ``n·v > max(min_speed, |v| cos
cone)``.  Then:

1. the motion stops at once: ``autonomy.velocity`` is zero from the next tick
   (the one after the mapper first reports the contact; the controller's
   acceleration limit then brakes the arm -- there is no hard stop; measured
   in ``obstacle.yaml`` at 0.1 m/s: 2.3 mm from the first report, 29 N peak);
2. a contact that ends within the alphabet's pulse length (``pulse[1]``,
   0.25 s) was a **tap**: the motion resumes where it stopped (the mode
   manager sees the tap too: the alphabet stays usable during the motion);
3. one that lasts longer is a **collision**: its point goes into the
   environment model, the motion is **reversed** (the negated joint-space
   velocity of the motion at the stop, which retraces the path of a joint
   move, a base drive and -- to first order -- a Cartesian move) until the
   contact point has moved ``reverse_distance`` back, and the phase is
   **paused** (``resume_after`` may retry it).

Contacts not in the direction of motion (pressing beside or behind the moving
surface) do not stop it.  Every step is an event on ``autonomy.events``.

**Exploration** (paper 4.3: "the robot will actively (though carefully) seek
contact with the environment").  An ``!Explore`` motion moves a point of one
link through a list of probes.  A probe visits ``via`` points (offsets of the
point from its start, world), then makes a slow guarded move along
``direction``; the first contact on a segment in EXPLORE mode with a pressure
of ``contact_force`` or more stops it.  The contact (and every further one,
spaced ``record_spacing`` apart) is recorded in the world frame (the measured
state's kinematics applied to the mapper's link-frame point and normal); the
point then optionally *traces* the surface along ``trace`` legs (projected on
the touched plane) while a force loop keeps the pressure near
``trace_force``, then backs off ``back_off`` along the contact normal and goes
on to the next probe.  At the end it returns through ``home``.

Recorded contacts (exploration and collisions) leave on
``autonomy.recorded_contacts`` for the
:class:`~drake_skin.environment_model.EnvironmentModelSystem`.

The logic is :class:`AutonomyMachine` (pure Python over a
:class:`RobotKinematics`, its own plant context); :class:`AutonomousMotion`
is the LeafSystem.
"""

# No `from __future__ import annotations` here: the config dataclasses are loaded
# with yaml_load_typed, which reads the real field types.

import copy
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable, ModelInstanceIndex
from pydrake.systems.framework import Context, EventStatus, LeafSystem, State

from drake_skin.environment_model import (
    PORT_ENVIRONMENT_MODEL,
    EnvironmentModelConfig,
    WorldContact,
)
from drake_skin.errors import ConfigError
from drake_skin.handover import HandoverConfig, Wriggle, wriggle_profile
from drake_skin.jacobian_torque import resolve_model_instance
from drake_skin.signals import (
    ARM_JOINTS,
    ARM_SLICE,
    NUM_ARM_JOINTS,
    NUM_ROBOT_DOFS,
    PORT_AUTONOMY_VELOCITY,
    PORT_MODES_MOTION,
    PORT_MODES_PHASE,
    PORT_RECORDED_CONTACTS,
    PORT_ROBOT_STATE,
    PORT_SKIN_CONTACTS,
    PORT_SKIN_MODES,
    Mode,
    SkinContacts,
)
from drake_skin.skin_layout import SkinLayout

PORT_AUTONOMY_EVENTS = "autonomy.events"
PORT_AUTONOMY_STATUS = "autonomy.status"
NUM_AUTONOMY_VELOCITY = NUM_ARM_JOINTS + 2

# Supervisor states (autonomy.status[0]).
IDLE, RUNNING, STOPPED, REVERSING, PAUSED, DONE = range(6)
STATE_NAMES = ("idle", "running", "stopped", "reversing", "paused", "done")
_EPS = 1e-9


# --------------------------------------------------------------------------- config


@dataclass
class JointMove:
    """A straight line in arm joint space."""

    # Arm joint angles [rad] (8 values), or offsets from the start with `relative`.
    target: list[float] = field(default_factory=list)
    # The target is an offset from the arm's angles when the motion starts.
    relative: bool = False
    # Speed [rad/s] and acceleration [rad/s^2] of the joint with the longest way
    # (a trapezoidal profile, so the motion ends without overshoot).
    speed: float = 0.2
    acceleration: float = 1.0
    # Done when every joint is this close [rad] to the target ...
    tolerance: float = 0.005
    # ... or this long [s] after the reference reached it.
    settle_time: float = 1.0


@dataclass
class BaseDrive:
    """The platform drives with a constant twist for a while."""

    # Forward speed [m/s] and turn rate [rad/s].
    v: float = 0.0
    omega: float = 0.0
    # Driving time [s] (a pause does not count).
    duration: float = 1.0


@dataclass
class CartesianMove:
    """A point of a link moves along a straight line in the world."""

    # The link (a body of the robot) and the point on it [m], link frame.
    link: str = "arm_link5"
    point: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Direction (world; normalized) and length [m] of the line.
    direction: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0])
    distance: float = 0.05
    # Speed [m/s] and acceleration [m/s^2] along it (trapezoidal profile).
    speed: float = 0.05
    acceleration: float = 0.5
    # Done when the point is this close [m] to the end (or `settle_time` [s] after).
    tolerance: float = 0.002
    settle_time: float = 1.0
    # Hold the link's orientation (as far as the joints allow) while moving.
    hold_orientation: bool = True


@dataclass
class Probe:
    """One probe of an exploration."""

    # Offsets [m] of the link point from its position at the start of the
    # exploration (world), visited in order by free moves before the search.
    via: list[list[float]] = field(default_factory=list)
    # Search direction (world; normalized): the guarded move.
    direction: list[float] = field(default_factory=lambda: [0.0, 0.0, -1.0])
    # Give up the probe after this far [m] without contact.
    max_distance: float = 0.15
    # After the contact, trace the surface along these legs [m] (world vectors,
    # projected on the touched plane), keeping the pressure near trace_force.
    trace: list[list[float]] = field(default_factory=list)


@dataclass
class Explore:
    """Exploration: guarded probes of one link point, contacts recorded in the world."""

    # The exploring link and its controlled point [m], link frame.
    link: str = "arm_link5"
    point: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # The probes, in order.
    probes: list[Probe] = field(default_factory=list)
    # Offsets [m] (as `via`) visited at the end; [[0, 0, 0]] returns to the start.
    home: list[list[float]] = field(default_factory=lambda: [[0.0, 0.0, 0.0]])
    # Speeds [m/s]: free moves (braking at `acceleration` [m/s^2] into each
    # target), the guarded search, tracing.
    free_speed: float = 0.1
    acceleration: float = 0.5
    search_speed: float = 0.02
    trace_speed: float = 0.03
    # The first EXPLORE contact with this pressure [N] or more ends the search.
    contact_force: float = 1.0
    # Pressure [N] kept while tracing, and the force loop's gain [m/s per N].
    trace_force: float = 1.5
    force_gain: float = 0.004
    # Tracing ends when contact is lost for this long [s].
    trace_lost_time: float = 0.3
    # Back-off distance [m] along the contact normal after a probe.
    back_off: float = 0.02
    # Recorded points of one segment are at least this far apart [m].
    record_spacing: float = 0.005
    # A free move arrives when the point is this close [m] to its target.
    tolerance: float = 0.003
    # Hold the link's orientation at the start (as far as the joints allow).
    hold_orientation: bool = True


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
    cone_deg: float = 75.0
    # ... and the velocity along the normal exceeds this [m/s].
    min_speed: float = 0.002
    # A contact shorter than this [s] is a tap (None: the alphabet's pulse max).
    pulse_max: float | None = None
    # A collision reverses the motion until the contact point moved this far [m].
    reverse_distance: float = 0.05
    # Speed [m/s] of the contact point while reversing (None: the motion's own).
    reverse_speed: float | None = None
    # Reversing gives up after this long [s].
    reverse_timeout: float = 3.0
    # A paused phase retries its motion after this long [s] (None: stays paused).
    resume_after: float | None = None


@dataclass
class AutonomyConfig:
    """Autonomous motions of the task phases, Obstacle Detection, Exploration, hand-over."""

    # Update period [s] (the control period).
    period: float = 1e-3
    # Motion name (as the phases' `motion`) -> motion, by tag.
    motions: dict[str, Motion] = field(default_factory=dict)
    # Obstacle Detection.
    obstacle: ObstacleConfig = field(default_factory=ObstacleConfig)
    # Damping [m] of the damped least squares of Cartesian moves.
    dls_damping: float = 0.02
    # Position gain [1/s] of joint and Cartesian moves (tracks the reference line).
    tracking_gain: float = 2.0
    # Null-space gain [1/s] pulling Cartesian moves toward the posture at their start.
    posture_gain: float = 1.0
    # Gain [1/s] and damping [-] of the orientation hold of Cartesian moves and
    # explorations (a secondary task in the null space of the point's motion).
    orientation_gain: float = 2.0
    orientation_damping: float = 0.3
    # Joint speed cap [rad/s] of Cartesian moves (scaled uniformly).
    joint_speed_max: float = 0.8
    # Most contacts kept on autonomy.recorded_contacts (later ones are dropped).
    max_records: int = 20000
    # The environment model fed by the recorded contacts.
    environment: EnvironmentModelConfig = field(default_factory=EnvironmentModelConfig)
    # The grasp and hand-over dialogue (drake_skin.handover).
    handover: HandoverConfig = field(default_factory=HandoverConfig)


# --------------------------------------------------------------------------- kinematics


class RobotKinematics:
    """Forward kinematics and point Jacobians of the robot from a measured q.

    Uses its own context of the (controller's) plant, never the station's.
    Jacobian columns are in the robot's velocity order (signals.ROBOT_JOINTS).
    """

    def __init__(self, plant: MultibodyPlant,
                 model_instance: ModelInstanceIndex | str | None = None):
        self.plant = plant
        self.instance = resolve_model_instance(plant, model_instance)
        self.context = plant.CreateDefaultContext()
        self._v_index = plant.GetVelocitiesFromArray(
            self.instance, np.arange(plant.num_velocities(), dtype=float)).astype(int)
        self._bodies: dict = {}
        self._q: np.ndarray | None = None

    def set_positions(self, q: np.ndarray) -> None:
        q = np.asarray(q, float)
        if self._q is None or not np.array_equal(q, self._q):
            self.plant.SetPositions(self.context, self.instance, q)
            self._q = q.copy()

    def body(self, name: str):
        body = self._bodies.get(name)
        if body is None:
            body = self._bodies[name] = self.plant.GetBodyByName(name, self.instance)
        return body

    def pose(self, name: str):
        return self.plant.EvalBodyPoseInWorld(self.context, self.body(name))

    def point(self, name: str, p_B) -> np.ndarray:
        """The world position of the point ``p_B`` of body ``name``."""
        return self.pose(name).multiply(np.asarray(p_B, float))

    def angular_jacobian(self, name: str) -> np.ndarray:
        """(3, 13) angular-velocity Jacobian (kV) of body ``name``, world frame."""
        J = self.plant.CalcJacobianAngularVelocity(
            self.context, JacobianWrtVariable.kV, self.body(name).body_frame(),
            self.plant.world_frame(), self.plant.world_frame())
        return J[:, self._v_index]

    def jacobian(self, name: str, p_B) -> np.ndarray:
        """(3, 13) translational Jacobian (kV) of the point, world frame."""
        J = self.plant.CalcJacobianTranslationalVelocity(
            self.context, JacobianWrtVariable.kV, self.body(name).body_frame(),
            np.asarray(p_B, float), self.plant.world_frame(), self.plant.world_frame())
        return J[:, self._v_index]


def generalized_velocity(autonomy: np.ndarray, yaw: float) -> np.ndarray:
    """The robot's generalized velocity (13) of an autonomy velocity ``[q̇_arm; v; ω]``.

    The platform's (v, ω) become the base_x, base_y, base_yaw rates at heading
    ``yaw``; the fingers do not move.
    """
    v = np.zeros(NUM_ROBOT_DOFS)
    v[0] = autonomy[NUM_ARM_JOINTS] * math.cos(yaw)
    v[1] = autonomy[NUM_ARM_JOINTS] * math.sin(yaw)
    v[2] = autonomy[NUM_ARM_JOINTS + 1]
    v[ARM_SLICE] = autonomy[:NUM_ARM_JOINTS]
    return v


def dls_velocity(J: np.ndarray, v: np.ndarray, damping: float,
                 posture: np.ndarray | None = None) -> np.ndarray:
    """Damped least squares ``q̇ = Jᵀ (J Jᵀ + λ² I)⁻¹ v`` plus a null-space term.

    ``posture`` (a joint velocity) is projected onto the approximate null space
    ``I - J⁺ J`` of ``J`` and added, so it does not disturb the point's motion.
    """
    JJt = J @ J.T + damping * damping * np.eye(J.shape[0])
    qd = J.T @ np.linalg.solve(JJt, v)
    if posture is not None:
        J_pinv = J.T @ np.linalg.inv(JJt)
        qd = qd + (np.eye(J.shape[1]) - J_pinv @ J) @ posture
    return qd


def prioritized_velocity(J1: np.ndarray, v1: np.ndarray, J2: np.ndarray, v2: np.ndarray,
                         damping: float, posture: np.ndarray | None = None, *,
                         damping2: float = 0.3) -> np.ndarray:
    """Two tasks by priority: ``J1 q̇ = v1`` first, then ``J2 q̇ = v2`` in its null space.

    ``q̇ = q̇1 + (J2 N1)⁺ (v2 - J2 q̇1)`` with damped pseudo-inverses (``damping``
    for the first task, ``damping2`` for the second) and ``N1 = I - J1⁺ J1``;
    ``posture`` goes into what both tasks leave free.  The second task's
    strong damping matters: where the null space can barely produce ``v2``
    (an orientation the joints cannot hold), a weakly damped inverse would
    answer a small, persistent error with large joint speeds.
    """
    n = J1.shape[1]

    def pinv(J, lam):
        return J.T @ np.linalg.inv(J @ J.T + lam * lam * np.eye(J.shape[0]))

    J1p = pinv(J1, damping)
    qd = J1p @ v1
    N1 = np.eye(n) - J1p @ J1
    J2N = J2 @ N1
    J2Np = pinv(J2N, damping2)
    qd = qd + J2Np @ (v2 - J2 @ qd)
    if posture is not None:
        qd = qd + (N1 - J2Np @ J2N) @ posture
    return qd


def in_direction_of_motion(normal_W: np.ndarray, velocity_W: np.ndarray, *,
                           cos_cone: float, min_speed: float) -> bool:
    """Does a surface with outward normal ``normal_W`` moving at ``velocity_W`` press
    into what touches it?  ``n·v > max(min_speed, |v| cos_cone)``."""
    vn = float(normal_W @ velocity_W)
    return vn > max(min_speed, float(np.linalg.norm(velocity_W)) * cos_cone)


# --------------------------------------------------------------------------- values


class AutonomyEvent(NamedTuple):
    """One entry of the autonomy's event log."""

    time: float  # [s]
    kind: str  # motion_start, motion_done, obstacle_stop, tap_resume, collision,
    # reversed, paused, resume, explore_contact, explore_no_contact, explore_done
    segments: tuple[int, ...]  # segment ids involved
    detail: str


@dataclass
class _Stop:
    """What an obstacle stop remembers."""

    since: float  # [s] the tick that saw the contact
    velocity: np.ndarray  # (10,) the motion's velocity at the stop
    segment: int  # layout index of the primary (strongest) contact
    link: str
    point_link: np.ndarray  # its contact point, link frame
    first_world: np.ndarray  # its world position at the stop
    reverse_from: np.ndarray | None = None  # world position when reversing began
    reverse_since: float = 0.0
    scale: float = 1.0  # reverse velocity = -scale * velocity


class AutonomyState:
    """The machine's state (copied each update; the event and record tuples are shared)."""

    def __init__(self):
        self.phase = -1
        self.motion = ""
        self.mode = IDLE
        self.since = 0.0  # [s] when the current mode began
        self.velocity = np.zeros(NUM_AUTONOMY_VELOCITY)
        self.progress = None  # the runner's own progress (a small object)
        self.stop: _Stop | None = None
        self.events: tuple[AutonomyEvent, ...] = ()
        self.records: tuple[WorldContact, ...] = ()

    def copy(self) -> "AutonomyState":
        # Runners and the stop only rebind their entries (arrays are never
        # modified in place), so shallow copies suffice; nested dicts are copied.
        other = copy.copy(self)
        other.velocity = self.velocity.copy()
        if self.progress is not None:
            other.progress = {k: dict(v) if isinstance(v, dict) else v
                              for k, v in self.progress.items()}
        other.stop = copy.copy(self.stop)
        return other

    def __deepcopy__(self, memo) -> "AutonomyState":
        # Shared: AutonomousMotion never modifies a state stored in a context (it
        # copies first), so Drake's copies of the abstract state share it.
        return self


class Tick:
    """Everything a motion runner sees in one control tick."""

    def __init__(self, machine: "AutonomyMachine", state: AutonomyState, t: float,
                 x: np.ndarray, contacts: SkinContacts, modes: np.ndarray):
        self.machine, self.state, self.t = machine, state, t
        self.dt = machine.period
        self.x = x
        self.q = x[:NUM_ROBOT_DOFS]
        self.q_arm = self.q[ARM_SLICE]
        self.contacts = contacts
        self.modes = modes
        self.kin = machine.kinematics
        self.kin.set_positions(self.q)
        self.usable = contacts.active & ~contacts.stale & ~contacts.fault

    def in_mode(self, mode: Mode) -> np.ndarray:
        """Layout indices of usable active contacts on segments in ``mode``."""
        return np.flatnonzero(self.usable & (self.modes == int(mode)))

    def contact_world(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """World point and the segment's outward normal (world) of contact ``i``."""
        X = self.kin.pose(self.machine.layout.links[i])
        return X.multiply(self.contacts.point[i]), X.rotation().multiply(self.contacts.normal[i])

    def log(self, kind: str, detail: str = "", segments=()) -> None:
        self.machine.log(self.state, AutonomyEvent(self.t, kind, tuple(
            int(self.machine.layout.ids[i]) for i in segments), detail))

    def record(self, i: int, source: str) -> WorldContact:
        p, n = self.contact_world(i)
        contact = WorldContact(self.t, int(self.machine.layout.ids[i]), tuple(p.tolist()),
                               tuple((-n).tolist()), float(self.contacts.pressure[i]), source)
        if len(self.state.records) < self.machine.config.max_records:
            self.state.records = (*self.state.records, contact)
        return contact

    def arm_velocity_for_point(self, link: str, point_B, v_W: np.ndarray, q_home: np.ndarray,
                               R_WB_hold=None) -> np.ndarray:
        """Autonomy velocity (10) moving the point at ``v_W`` (DLS over the arm joints).

        With ``R_WB_hold`` (a RotationMatrix) the link's orientation is held
        there as a secondary task in the null space of the point's motion, as
        far as the joints upstream of the link allow; the remaining redundancy
        is pulled toward the posture ``q_home``.
        """
        c = self.machine.config
        J = self.kin.jacobian(link, point_B)[:, ARM_SLICE]
        posture = c.posture_gain * (q_home - self.q_arm)
        if R_WB_hold is None:
            qd = dls_velocity(J, v_W, c.dls_damping, posture)
        else:
            R_err = R_WB_hold.multiply(self.kin.pose(link).rotation().transpose())
            angle_axis = R_err.ToAngleAxis()
            omega = c.orientation_gain * angle_axis.angle() * angle_axis.axis()
            J_w = self.kin.angular_jacobian(link)[:, ARM_SLICE]
            qd = prioritized_velocity(J, v_W, J_w, omega, c.dls_damping, posture,
                                      damping2=c.orientation_damping)
        peak = float(np.max(np.abs(qd)))
        if peak > c.joint_speed_max:
            qd *= c.joint_speed_max / peak
        out = np.zeros(NUM_AUTONOMY_VELOCITY)
        out[:NUM_ARM_JOINTS] = qd
        return out


# --------------------------------------------------------------------------- runners


def _vector3(values, where: str, item: str, fld: str, *, unit: bool = False) -> np.ndarray:
    v = np.asarray(values, float).reshape(-1)
    if v.shape != (3,) or not np.isfinite(v).all():
        raise ConfigError(f"needs 3 finite numbers, got {list(values)}", where=where,
                          item=item, field=fld)
    if unit:
        norm = np.linalg.norm(v)
        if norm < 1e-9:
            raise ConfigError("must not be zero", where=where, item=item, field=fld)
        v = v / norm
    return v


def _positive(value: float, where: str, item: str, fld: str) -> float:
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"must be > 0, got {value}", where=where, item=item, field=fld)
    return float(value)


def trapezoid_step(s: float, rate: float, length: float, speed: float, acceleration: float,
                   dt: float) -> tuple[float, float]:
    """One tick of a trapezoidal profile along a path of ``length``: ``(s, rate)``.

    The rate rises by at most ``acceleration * dt`` a tick, never exceeds
    ``speed``, and brakes so that it reaches zero at ``length``.
    """
    remaining = max(length - s, 0.0)
    rate = min(speed, rate + acceleration * dt, math.sqrt(2.0 * acceleration * remaining))
    return min(s + rate * dt, length), rate


class _JointMoveRunner:
    def __init__(self, cfg: JointMove, where: str, item: str):
        self.cfg = cfg
        target = np.asarray(cfg.target, float).reshape(-1)
        if target.shape != (NUM_ARM_JOINTS,) or not np.isfinite(target).all():
            raise ConfigError(f"needs {NUM_ARM_JOINTS} finite joint angles, got "
                              f"{list(cfg.target)}", where=where, item=item, field="target")
        self.target = target
        self.speed = _positive(cfg.speed, where, item, "speed")
        self.acceleration = _positive(cfg.acceleration, where, item, "acceleration")

    def start(self, tick: Tick) -> dict:
        q0 = tick.q_arm.copy()
        goal = q0 + self.target if self.cfg.relative else self.target.copy()
        return {"q0": q0, "goal": goal, "length": float(np.max(np.abs(goal - q0))), "s": 0.0,
                "rate": 0.0, "settle": 0.0}

    def step(self, tick: Tick, p: dict) -> tuple[np.ndarray, bool]:
        out = np.zeros(NUM_AUTONOMY_VELOCITY)
        length = p["length"]
        if length < _EPS:
            return out, True
        s, rate = trapezoid_step(p["s"], p["rate"], length, self.speed, self.acceleration,
                                 tick.dt)
        p["s"], p["rate"] = s, rate
        u = (p["goal"] - p["q0"]) / length
        q_ref = p["q0"] + s * u
        out[:NUM_ARM_JOINTS] = rate * u + tick.machine.config.tracking_gain * (q_ref - tick.q_arm)
        if s >= length - _EPS:
            p["settle"] += tick.dt
            if (np.max(np.abs(p["goal"] - tick.q_arm)) <= self.cfg.tolerance
                    or p["settle"] >= self.cfg.settle_time):
                return np.zeros(NUM_AUTONOMY_VELOCITY), True
        return out, False


class _BaseDriveRunner:
    def __init__(self, cfg: BaseDrive, where: str, item: str):
        self.cfg = cfg
        if not (math.isfinite(cfg.v) and math.isfinite(cfg.omega)):
            raise ConfigError("v and omega must be finite", where=where, item=item, field="v")
        _positive(cfg.duration, where, item, "duration")

    def start(self, tick: Tick) -> dict:
        return {"tau": 0.0}

    def step(self, tick: Tick, p: dict) -> tuple[np.ndarray, bool]:
        out = np.zeros(NUM_AUTONOMY_VELOCITY)
        if p["tau"] >= self.cfg.duration - _EPS:
            return out, True
        p["tau"] += tick.dt
        out[NUM_ARM_JOINTS:] = (self.cfg.v, self.cfg.omega)
        return out, False


class _CartesianMoveRunner:
    def __init__(self, cfg: CartesianMove, where: str, item: str):
        self.cfg = cfg
        self.point = _vector3(cfg.point, where, item, "point")
        self.direction = _vector3(cfg.direction, where, item, "direction", unit=True)
        self.distance = _positive(cfg.distance, where, item, "distance")
        self.speed = _positive(cfg.speed, where, item, "speed")
        self.acceleration = _positive(cfg.acceleration, where, item, "acceleration")

    def start(self, tick: Tick) -> dict:
        return {"p0": tick.kin.point(self.cfg.link, self.point), "q_home": tick.q_arm.copy(),
                "R0": tick.kin.pose(self.cfg.link).rotation() if self.cfg.hold_orientation
                else None, "s": 0.0, "rate": 0.0, "settle": 0.0}

    def step(self, tick: Tick, p: dict) -> tuple[np.ndarray, bool]:
        s, rate = trapezoid_step(p["s"], p["rate"], self.distance, self.speed,
                                 self.acceleration, tick.dt)
        p["s"], p["rate"] = s, rate
        here = tick.kin.point(self.cfg.link, self.point)
        ref = p["p0"] + s * self.direction
        if s >= self.distance - _EPS:
            p["settle"] += tick.dt
            if (np.linalg.norm(ref - here) <= self.cfg.tolerance
                    or p["settle"] >= self.cfg.settle_time):
                return np.zeros(NUM_AUTONOMY_VELOCITY), True
        v = rate * self.direction + tick.machine.config.tracking_gain * (ref - here)
        return tick.arm_velocity_for_point(self.cfg.link, self.point, v, p["q_home"],
                                           p["R0"]), False


class _WriggleRunner:
    def __init__(self, cfg: Wriggle, where: str, item: str):
        self.cfg = cfg
        if cfg.joint not in ARM_JOINTS:
            raise ConfigError(f"must be one of {', '.join(ARM_JOINTS)}, got {cfg.joint!r}",
                              where=where, item=item, field="joint")
        self.joint = ARM_JOINTS.index(cfg.joint)
        _positive(cfg.frequency, where, item, "frequency")
        _positive(cfg.cycles, where, item, "cycles")

    def start(self, tick: Tick) -> dict:
        return {"tau": 0.0}

    def step(self, tick: Tick, p: dict) -> tuple[np.ndarray, bool]:
        out = np.zeros(NUM_AUTONOMY_VELOCITY)
        c = self.cfg
        if p["tau"] > c.duration + _EPS:
            return out, True
        out[self.joint] = wriggle_profile(p["tau"], c.amplitude, c.frequency, c.duration)[1]
        p["tau"] += tick.dt
        return out, False


# Exploration stages.
_VIA, _SEARCH, _TRACE, _BACK_OFF, _HOME, _FINISHED = range(6)


class _ExploreRunner:
    """Probes: via moves, a guarded search, an optional trace, a back-off; then home."""

    def __init__(self, cfg: Explore, where: str, item: str):
        self.cfg = cfg
        self.point = _vector3(cfg.point, where, item, "point")
        for name in ("free_speed", "acceleration", "search_speed", "trace_speed",
                     "contact_force", "back_off", "tolerance"):
            _positive(getattr(cfg, name), where, item, name)
        self.probes = []
        for k, probe in enumerate(cfg.probes):
            sub = f"{item}: probes[{k}]"
            self.probes.append((
                [_vector3(v, where, sub, "via") for v in probe.via],
                _vector3(probe.direction, where, sub, "direction", unit=True),
                _positive(probe.max_distance, where, sub, "max_distance"),
                [_vector3(v, where, sub, "trace") for v in probe.trace]))
        self.home = [_vector3(v, where, item, "home") for v in cfg.home]

    def start(self, tick: Tick) -> dict:
        p0 = tick.kin.point(self.cfg.link, self.point)
        progress = {"p0": p0, "q_home": tick.q_arm.copy(), "probe": 0, "index": 0,
                    "R0": tick.kin.pose(self.cfg.link).rotation() if self.cfg.hold_orientation
                    else None,
                    "stage": _VIA, "anchor": p0.copy(), "normal": np.zeros(3), "lost": 0.0,
                    "timer": 0.0, "last": {}, "contacts": 0, "after": _VIA, "after_index": 0}
        self._begin_probe(tick, progress)
        return progress

    # -- stage changes

    def _begin_probe(self, tick: Tick, p: dict) -> None:
        if p["probe"] >= len(self.probes):
            self._enter(tick, p, _HOME, index=0)
            return
        self._enter(tick, p, _VIA, index=0)

    def _enter(self, tick: Tick, p: dict, stage: int, *, index: int = 0) -> None:
        p["stage"], p["index"], p["timer"], p["lost"] = stage, index, 0.0, 0.0
        p["anchor"] = tick.kin.point(self.cfg.link, self.point)

    def _back_off(self, tick: Tick, p: dict, normal: np.ndarray, after: int) -> None:
        p["normal"], p["after"], p["after_index"] = normal, after, p["index"]
        self._enter(tick, p, _BACK_OFF)

    def _next_probe(self, tick: Tick, p: dict) -> None:
        p["probe"] += 1
        self._begin_probe(tick, p)

    # -- contacts

    def _touches(self, tick: Tick, force: float) -> np.ndarray:
        idx = tick.in_mode(Mode.EXPLORE)
        return idx[tick.contacts.pressure[idx] >= force]

    def _record(self, tick: Tick, p: dict, idx: np.ndarray) -> None:
        for i in idx:
            here, _ = tick.contact_world(i)
            last = p["last"].get(int(i))
            if last is None or np.linalg.norm(here - last) >= self.cfg.record_spacing:
                tick.record(int(i), "explore")
                p["last"][int(i)] = here
                p["contacts"] += 1

    def _touch_normal(self, tick: Tick, idx: np.ndarray) -> np.ndarray:
        strongest = idx[np.argmax(tick.contacts.pressure[idx])]
        return tick.contact_world(int(strongest))[1]

    # -- the step

    def step(self, tick: Tick, p: dict) -> tuple[np.ndarray, bool]:
        c = self.cfg
        p["timer"] += tick.dt
        here = tick.kin.point(c.link, self.point)
        touch = self._touches(tick, c.contact_force)
        stage = p["stage"]
        if stage in (_VIA, _HOME):
            targets = self.probes[p["probe"]][0] if stage == _VIA else self.home
            if len(touch):
                self._record(tick, p, touch)
                where = f"probe {p['probe']}" if stage == _VIA else "home"
                tick.log("explore_contact", f"unexpected contact on the way ({where})", touch)
                self._back_off(tick, p, self._touch_normal(tick, touch),
                               after=_VIA if stage == _VIA else _HOME)
                return np.zeros(NUM_AUTONOMY_VELOCITY), False
            if p["index"] >= len(targets):
                if stage == _HOME:
                    tick.log("explore_done", f"{p['contacts']} contacts recorded in "
                                             f"{len(self.probes)} probes")
                    p["stage"] = _FINISHED
                    return np.zeros(NUM_AUTONOMY_VELOCITY), True
                self._enter(tick, p, _SEARCH)
                return self.step(tick, p)
            goal = p["p0"] + targets[p["index"]]
            error = goal - here
            distance = float(np.linalg.norm(error))
            timeout = 2.0 + 3.0 * float(np.linalg.norm(goal - p["anchor"])) / c.free_speed
            if distance <= c.tolerance or p["timer"] > timeout:
                p["index"] += 1
                p["anchor"], p["timer"] = here, 0.0
                return self.step(tick, p)
            speed = min(c.free_speed, math.sqrt(2.0 * c.acceleration * distance))
            return self._move(tick, p, error / distance * speed), False
        if stage == _SEARCH:
            direction, max_distance = self.probes[p["probe"]][1:3]
            if len(touch):
                self._record(tick, p, touch)
                normal = self._touch_normal(tick, touch)
                at = np.round(tick.contact_world(int(touch[0]))[0], 4).tolist()
                tick.log("explore_contact", f"probe {p['probe']}: contact at {at}", touch)
                p["normal"] = normal
                if self.probes[p["probe"]][3]:
                    self._enter(tick, p, _TRACE, index=0)
                else:
                    self._back_off(tick, p, normal, after=_VIA)
                return np.zeros(NUM_AUTONOMY_VELOCITY), False
            travel = float((here - p["anchor"]) @ direction)
            if travel >= max_distance:
                tick.log("explore_no_contact", f"probe {p['probe']}: nothing within "
                                               f"{max_distance:g} m")
                self._next_probe(tick, p)
                return np.zeros(NUM_AUTONOMY_VELOCITY), False
            on_line = p["anchor"] + travel * direction
            v = c.search_speed * direction + tick.machine.config.tracking_gain * (on_line - here)
            return self._move(tick, p, v), False
        if stage == _TRACE:
            legs = self.probes[p["probe"]][3]
            normal = p["normal"]
            active = tick.in_mode(Mode.EXPLORE)
            self._record(tick, p, active)
            pressure = float(tick.contacts.pressure[active].max()) if len(active) else 0.0
            p["lost"] = 0.0 if len(active) else p["lost"] + tick.dt
            leg = legs[p["index"]]
            tangent = leg - (leg @ normal) * normal
            length = float(np.linalg.norm(tangent))
            done_leg = length < 1e-6 or float((here - p["anchor"]) @ tangent) / length >= length
            if p["lost"] > c.trace_lost_time or (done_leg and p["index"] + 1 >= len(legs)):
                self._back_off(tick, p, normal, after=_VIA)
                return np.zeros(NUM_AUTONOMY_VELOCITY), False
            if done_leg:
                self._enter(tick, p, _TRACE, index=p["index"] + 1)
                p["normal"] = normal
                return self.step(tick, p)
            press = np.clip(c.force_gain * (c.trace_force - pressure), -c.search_speed,
                            c.search_speed)
            v = c.trace_speed * tangent / length + press * normal
            return self._move(tick, p, v), False
        if stage == _BACK_OFF:
            away = -p["normal"]
            moved = float((here - p["anchor"]) @ away)
            clear = not len(tick.in_mode(Mode.EXPLORE))
            if (moved >= c.back_off and clear) or p["timer"] > 3.0:
                if p["after"] == _HOME:  # skip the home target that was in the way
                    self._enter(tick, p, _HOME, index=p["after_index"] + 1)
                else:
                    self._next_probe(tick, p)
                return np.zeros(NUM_AUTONOMY_VELOCITY), False
            return self._move(tick, p, 0.5 * c.free_speed * away), False
        return np.zeros(NUM_AUTONOMY_VELOCITY), True

    def _move(self, tick: Tick, p: dict, v_W: np.ndarray) -> np.ndarray:
        return tick.arm_velocity_for_point(self.cfg.link, self.point, v_W, p["q_home"],
                                           p["R0"])


_RUNNERS = {JointMove: _JointMoveRunner, BaseDrive: _BaseDriveRunner,
            CartesianMove: _CartesianMoveRunner, Explore: _ExploreRunner,
            Wriggle: _WriggleRunner}


def compile_motion(name: str, motion, *, where: str = "<autonomy>"):
    """A runner for one motion config (raises :class:`ConfigError` on bad values)."""
    runner = _RUNNERS.get(type(motion))
    if runner is None:
        raise ConfigError(f"unknown motion kind {type(motion).__name__}", where=where,
                          item=f"autonomy.motions.{name}")
    return runner(motion, where, f"autonomy.motions.{name}")


# --------------------------------------------------------------------------- machine


class AutonomyMachine:
    """The supervisor: runs the phase's motion and applies Obstacle Detection."""

    def __init__(self, plant: MultibodyPlant, layout: SkinLayout,
                 config: AutonomyConfig | None = None, *, pulse_max: float = 0.25,
                 model_instance: ModelInstanceIndex | str | None = None,
                 where: str = "<autonomy>"):
        self.config = config = config or AutonomyConfig()
        self.layout = layout
        self.period = _positive(config.period, where, "autonomy", "period")
        self.kinematics = RobotKinematics(plant, model_instance)
        for link in set(layout.links):
            self.kinematics.body(link)
        self.runners = {name: compile_motion(name, m, where=where)
                        for name, m in config.motions.items()}
        for name, motion in config.motions.items():
            link = getattr(motion, "link", None)
            if link is not None and not plant.HasBodyNamed(link, self.kinematics.instance):
                raise ConfigError(f"the robot has no body {link!r}", where=where,
                                  item=f"autonomy.motions.{name}", field="link")
        ob = config.obstacle
        self.pulse_max = float(ob.pulse_max if ob.pulse_max is not None else pulse_max)
        self.cos_cone = math.cos(math.radians(ob.cone_deg))
        _positive(ob.reverse_distance, where, "autonomy.obstacle", "reverse_distance")

    def initial_state(self) -> AutonomyState:
        return AutonomyState()

    def log(self, state: AutonomyState, event: AutonomyEvent) -> None:
        state.events = (*state.events, event)

    # -- obstacle detection

    def blocking(self, tick: Tick, velocity: np.ndarray) -> list[int]:
        """OBSTACLE contacts (layout indices) in the direction of ``velocity`` (10)."""
        if not self.config.obstacle.enabled or not np.any(velocity):
            return []
        idx = tick.in_mode(Mode.OBSTACLE)
        if not len(idx):
            return []
        qdot = generalized_velocity(velocity, float(tick.q[2]))
        hits = []
        for i in idx:
            link = self.layout.links[i]
            J = self.kinematics.jacobian(link, tick.contacts.point[i])
            normal_W = self.kinematics.pose(link).rotation().multiply(tick.contacts.normal[i])
            if in_direction_of_motion(normal_W, J @ qdot, cos_cone=self.cos_cone,
                                      min_speed=self.config.obstacle.min_speed):
                hits.append(int(i))
        return hits

    # -- the tick

    def advance(self, state: AutonomyState, t: float, motion: str, phase: int, x: np.ndarray,
                contacts: SkinContacts, modes: np.ndarray) -> None:
        """Update ``state`` in place for the control tick at time ``t``."""
        changed = phase != state.phase or motion != state.motion
        if not changed and self._at_rest(state):
            return  # nothing moves: skip the kinematics (velocity is already zero)
        tick = Tick(self, state, t, np.asarray(x, float), contacts,
                    np.asarray(modes).astype(int))
        if changed:
            self._start(tick, phase, motion)
        mode = state.mode
        if mode == RUNNING:
            self._run(tick)
        elif mode == STOPPED:
            self._stopped(tick)
        elif mode == REVERSING:
            self._reverse(tick)
        elif mode == PAUSED:
            state.velocity = np.zeros(NUM_AUTONOMY_VELOCITY)
            after = self.config.obstacle.resume_after
            if after is not None and t - state.since >= after - _EPS:
                tick.log("resume", f"{state.motion}: retried after {after:g} s paused")
                self._set_mode(state, t, RUNNING)
                self._run(tick)
        else:
            state.velocity = np.zeros(NUM_AUTONOMY_VELOCITY)

    def idle(self, state: AutonomyState, motion: str, phase: int) -> bool:
        """Would :meth:`advance` leave ``state`` as it is (no new phase, nothing moving)?"""
        return phase == state.phase and motion == state.motion and self._at_rest(state)

    def _at_rest(self, state: AutonomyState) -> bool:
        mode = state.mode
        return mode in (IDLE, DONE) or (
            mode == PAUSED and self.config.obstacle.resume_after is None)

    def _set_mode(self, state: AutonomyState, t: float, mode: int) -> None:
        state.mode, state.since = mode, t

    def _start(self, tick: Tick, phase: int, motion: str) -> None:
        state = tick.state
        if state.mode in (RUNNING, STOPPED, REVERSING, PAUSED) and state.motion:
            tick.log("motion_end", f"{state.motion}: the phase ended while "
                                   f"{STATE_NAMES[state.mode]}")
        state.phase, state.motion = phase, motion
        state.stop, state.progress = None, None
        state.velocity = np.zeros(NUM_AUTONOMY_VELOCITY)
        runner = self.runners.get(motion)
        if not motion:
            self._set_mode(state, tick.t, IDLE)
            return
        if runner is None:
            tick.log("unknown_motion", f"phase {phase}: no motion named {motion!r}")
            self._set_mode(state, tick.t, IDLE)
            return
        state.progress = runner.start(tick)
        tick.log("motion_start", f"{motion} ({type(runner.cfg).__name__}), phase {phase}")
        self._set_mode(state, tick.t, RUNNING)

    def _run(self, tick: Tick) -> None:
        state = tick.state
        velocity, done = self.runners[state.motion].step(tick, state.progress)
        hits = self.blocking(tick, velocity)
        if hits:
            self._stop(tick, velocity, hits)
            return
        if done:
            tick.log("motion_done", state.motion)
            self._set_mode(state, tick.t, DONE)
            velocity = np.zeros(NUM_AUTONOMY_VELOCITY)
        state.velocity = velocity

    def _stop(self, tick: Tick, velocity: np.ndarray, hits: list[int]) -> None:
        state = tick.state
        strongest = max(hits, key=lambda i: tick.contacts.pressure[i])
        link = self.layout.links[strongest]
        point_B = tick.contacts.point[strongest].copy()
        first = self.kinematics.point(link, point_B)
        state.stop = _Stop(tick.t, velocity.copy(), strongest, link, point_B, first)
        if isinstance(state.progress, dict) and "rate" in state.progress:
            state.progress["rate"] = 0.0  # a resumed profile accelerates again
        state.velocity = np.zeros(NUM_AUTONOMY_VELOCITY)
        self._set_mode(state, tick.t, STOPPED)
        tick.log("obstacle_stop", f"{state.motion}: contact in the direction of motion, "
                                  f"{tick.contacts.pressure[strongest]:.2f} N", hits)

    def _stopped(self, tick: Tick) -> None:
        state, stop = tick.state, tick.state.stop
        state.velocity = np.zeros(NUM_AUTONOMY_VELOCITY)
        hits = self.blocking(tick, stop.velocity)
        held = tick.t - stop.since
        if not hits:
            tick.log("tap_resume", f"{state.motion}: the contact lasted {held:.3f} s "
                                   f"(<= {self.pulse_max:g} s): a tap; resuming")
            self._set_mode(state, tick.t, RUNNING)
            self._run(tick)
            return
        if held <= self.pulse_max + _EPS:
            return
        for i in hits:
            tick.record(i, "collision")
        here = self.kinematics.point(stop.link, stop.point_link)
        stopping = float(np.linalg.norm(here - stop.first_world))
        tick.log("collision", f"{state.motion}: contact held {held:.3f} s; stopping distance "
                              f"{1000 * stopping:.1f} mm; reversing "
                              f"{self.config.obstacle.reverse_distance:g} m", hits)
        stop.reverse_from, stop.reverse_since = here, tick.t
        speed = self.config.obstacle.reverse_speed
        if speed is not None:
            J = self.kinematics.jacobian(stop.link, stop.point_link)
            v_point = float(np.linalg.norm(J @ generalized_velocity(stop.velocity,
                                                                    float(tick.q[2]))))
            stop.scale = speed / v_point if v_point > _EPS else 1.0
        self._set_mode(state, tick.t, REVERSING)
        self._reverse(tick)

    def _reverse(self, tick: Tick) -> None:
        state, stop, ob = tick.state, tick.state.stop, self.config.obstacle
        here = self.kinematics.point(stop.link, stop.point_link)
        moved = float(np.linalg.norm(here - stop.reverse_from))
        velocity = -stop.scale * stop.velocity
        hits = self.blocking(tick, velocity)
        timed_out = tick.t - stop.reverse_since > ob.reverse_timeout
        if moved >= ob.reverse_distance or timed_out or hits:
            why = ("blocked by a contact behind" if hits else
                   "timed out" if moved < ob.reverse_distance else "done")
            tick.log("reversed", f"{state.motion}: moved back {1000 * moved:.1f} mm ({why})",
                     hits)
            tick.log("paused", f"{state.motion}: paused after a collision")
            state.velocity = np.zeros(NUM_AUTONOMY_VELOCITY)
            self._set_mode(state, tick.t, PAUSED)
            return
        state.velocity = velocity


# --------------------------------------------------------------------------- system


_DID_NOTHING = EventStatus.DidNothing()
_SUCCEEDED = EventStatus.Succeeded()


class AutonomousMotion(LeafSystem):
    """The task phase's autonomous motion with Obstacle Detection and Exploration.

    .. code-block:: text

                              ┌──────────────────┐
            modes.motion ────►│                  ├─► autonomy.velocity  (10) [q̇_arm; v; ω]
             modes.phase ────►│                  ├─► autonomy.events    tuple[AutonomyEvent]
    robot.state_measured ────►│ AutonomousMotion ├─► autonomy.status    [state, phase, events,
           skin.contacts ────►│                  │                       records]
              skin.modes ────►│                  ├─► autonomy.recorded_contacts
                              └──────────────────┘     tuple[WorldContact] (world frame)

    - ``modes.motion`` (abstract str) / ``modes.phase`` (1): the mode manager's
      current phase; a change starts the new phase's motion.  Unconnected: none.
    - ``skin.contacts``: the mapper's contacts (not held back: a collision or a
      tap is seen on the first tick the mapper reports it).
    - ``skin.modes`` (N): the per-segment modes (OBSTACLE / EXPLORE matter here).

    State: one abstract :class:`AutonomyState`, periodic unrestricted update
    every ``config.period`` (velocity and status mirrored in discrete state for
    their outputs; a tick with nothing moving and no new phase does nothing);
    all outputs from the state only, so they lag the inputs by one tick and
    form no algebraic loop.
    """

    def __init__(self, plant: MultibodyPlant, layout: SkinLayout,
                 config: AutonomyConfig | None = None, *, pulse_max: float = 0.25,
                 model_instance: ModelInstanceIndex | str | None = None,
                 where: str = "<autonomy>"):
        super().__init__()
        self.machine = AutonomyMachine(plant, layout, config, pulse_max=pulse_max,
                                       model_instance=model_instance, where=where)
        self.config = self.machine.config
        n = layout.num_segments
        self.motion_input = self.DeclareAbstractInputPort(PORT_MODES_MOTION,
                                                          AbstractValue.Make(""))
        self.phase_input = self.DeclareVectorInputPort(PORT_MODES_PHASE, 1)
        self.state_input = self.DeclareVectorInputPort(PORT_ROBOT_STATE, 2 * NUM_ROBOT_DOFS)
        self.contacts_input = self.DeclareAbstractInputPort(
            PORT_SKIN_CONTACTS, AbstractValue.Make(SkinContacts.zeros(n)))
        self.modes_input = self.DeclareVectorInputPort(PORT_SKIN_MODES, n)
        initial = self.machine.initial_state()
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(initial))
        # The velocity and the status also as discrete state (kept equal to the
        # AutonomyState's), so that their outputs are plain state outputs.
        self._velocity_index = self.DeclareDiscreteState(initial.velocity)
        self._status_index = self.DeclareDiscreteState(_status(initial))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.machine.period, 0.0, self._on_tick)
        state_only = {self.abstract_state_ticket(self._state_index)}
        self.velocity_output = self.DeclareStateOutputPort(PORT_AUTONOMY_VELOCITY,
                                                           self._velocity_index)
        self.events_output = self.DeclareAbstractOutputPort(
            PORT_AUTONOMY_EVENTS, lambda: AbstractValue.Make(()), self._calc_events,
            prerequisites_of_calc=state_only)
        self.status_output = self.DeclareStateOutputPort(PORT_AUTONOMY_STATUS,
                                                         self._status_index)
        self.recorded_contacts_output = self.DeclareAbstractOutputPort(
            PORT_RECORDED_CONTACTS, lambda: AbstractValue.Make(()), self._calc_records,
            prerequisites_of_calc=state_only)

    def _on_tick(self, context: Context, state: State):
        motion = self.motion_input.Eval(context) if self.motion_input.HasValue(context) else ""
        phase = (int(round(self.phase_input.Eval(context)[0]))
                 if self.phase_input.HasValue(context) else -1)
        old = self.autonomy_state(context)
        autonomy = self.step(old, context.get_time(), motion, phase, self.state_input,
                             self.contacts_input, self.modes_input, context)
        if autonomy is None:
            return _DID_NOTHING  # nothing moves, no new phase
        state.get_mutable_abstract_state(self._state_index).set_value(autonomy)
        if autonomy.velocity is not old.velocity and not np.array_equal(autonomy.velocity,
                                                                        old.velocity):
            state.get_mutable_discrete_state(self._velocity_index).SetFromVector(
                autonomy.velocity)
        status = _status(autonomy)
        if status != _status(old):
            state.get_mutable_discrete_state(self._status_index).SetFromVector(status)
        return _SUCCEEDED

    def step(self, old: AutonomyState, t: float, motion: str, phase: int, x, contacts, modes,
             context: Context | None = None) -> AutonomyState | None:
        """The state after one tick at time t; None when nothing moves and no phase
        starts (``old`` is not changed).  ``x``, ``contacts``, ``modes``: the
        values, or input ports evaluated on ``context`` only when needed."""
        if self.machine.idle(old, motion, phase):
            return None
        if context is not None:
            x, contacts, modes = (port.Eval(context) for port in (x, contacts, modes))
        # The simulator's copy of the state shares the context's AutonomyState (its
        # deepcopy is itself): update a copy.
        autonomy = old.copy()
        self.machine.advance(autonomy, t, motion, phase, x, contacts, modes)
        return autonomy

    @staticmethod
    def status_of(state: AutonomyState) -> list[float]:
        """The ``autonomy.status`` values of a state."""
        return _status(state)

    def _calc_events(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self.autonomy_state(context).events)

    def _calc_records(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self.autonomy_state(context).records)

    def autonomy_state(self, context: Context) -> AutonomyState:
        """The :class:`AutonomyState` in this system's context (do not modify it)."""
        return context.get_abstract_state(self._state_index).get_value()


def _status(s: AutonomyState) -> list[float]:
    """The ``autonomy.status`` value: ``[state, phase, events, records]``."""
    return [float(s.mode), float(s.phase), float(len(s.events)), float(len(s.records))]


def autonomy_events_to_dicts(events) -> list[dict]:
    """The event log as JSON-ready dicts ``{time, kind, segments, detail}``."""
    return [{"time": float(e.time), "kind": e.kind, "segments": [int(i) for i in e.segments],
             "detail": e.detail} for e in events]


def autonomy_summary(diagram, context: Context) -> dict:
    """The autonomy's part of ``summary.json``, read from a built diagram's ports.

    ``autonomy_events`` and ``handover_events`` (JSON-ready dicts) and the
    ``environment_model``'s size; entries whose port the diagram lacks are left out.
    """
    from drake_skin.handover import PORT_HANDOVER_EVENTS, handover_events_to_dicts

    out: dict = {}
    if diagram.HasOutputPort(PORT_AUTONOMY_EVENTS):
        out["autonomy_events"] = autonomy_events_to_dicts(
            diagram.GetOutputPort(PORT_AUTONOMY_EVENTS).Eval(context))
    if diagram.HasOutputPort(PORT_HANDOVER_EVENTS):
        out["handover_events"] = handover_events_to_dicts(
            diagram.GetOutputPort(PORT_HANDOVER_EVENTS).Eval(context))
    if diagram.HasOutputPort(PORT_ENVIRONMENT_MODEL):
        model = diagram.GetOutputPort(PORT_ENVIRONMENT_MODEL).Eval(context)
        _, faces, _ = model.to_triangles()
        out["environment_model"] = {"vertices": model.num_vertices, "triangles": len(faces),
                                    "patches": len(model.patches)}
    return out


def export_environment_model(diagram, context: Context, path):
    """Write the diagram's environment model as ASCII PLY to ``path`` (after a run).

    Returns the path, or None when the model is empty or the diagram has none.
    """
    if not diagram.HasOutputPort(PORT_ENVIRONMENT_MODEL):
        return None
    model = diagram.GetOutputPort(PORT_ENVIRONMENT_MODEL).Eval(context)
    return model.write_ply(path) if model.num_vertices else None


__all__ = [
    "PORT_AUTONOMY_EVENTS", "PORT_AUTONOMY_STATUS", "PORT_AUTONOMY_VELOCITY",
    "PORT_RECORDED_CONTACTS", "STATE_NAMES", "AutonomousMotion", "AutonomyConfig",
    "AutonomyEvent", "AutonomyMachine", "AutonomyState", "BaseDrive", "CartesianMove",
    "Explore", "JointMove", "Motion", "ObstacleConfig", "Probe", "RobotKinematics", "Tick",
    "Wriggle", "autonomy_events_to_dicts", "autonomy_summary", "compile_motion", "dls_velocity",
    "export_environment_model",
    "generalized_velocity", "in_direction_of_motion", "prioritized_velocity",
    "trapezoid_step",
]
