"""The simulated hand: a fingertip in the plant that touches the robot by script.

A sphere (a fingertip) hangs on an x / y / z prismatic chain from the world,
with gravity off and implicit PD actuators tracking a desired trajectory.  The
trajectory is compiled once, at build time, from a script of steps written in
the robot's terms (a segment id and a spot (λ, α) on it) and resolved against
the robot's *initial* configuration, so a push "keeps advancing 10 cm" along a
fixed line in the world while the robot evades it.  Pressing is position
control through a spring: the hand's PD stiffness ``stiffness`` [N/m] in series
with the skin's contact stiffness sets the force.

Steps (``HandStep.action``); the steps run one after another, each for its
``duration`` unless it says otherwise:

- ``move``: go to ``position`` (world).
- ``approach``: go to ``standoff`` outside segment ``segment`` at (``lam``, ``alpha``).
- ``press``: move in along the spot's inward normal to ``depth`` below the
  skin surface (or, with ``force`` > 0, the depth that gives that force).  The
  step ends pressed at that depth, the force established; the contact starts
  on the way in, when the fingertip reaches the skin.  A press of a given
  contact time is a ``tap`` with one tap (``taps: [0.6]``).
- ``hold``: stay.
- ``advance``: keep moving inward by ``distance`` (a sustained push).
- ``retract``: move out along the normal by ``distance``.
- ``slide``: move along the surface to (``lam``, ``alpha``) at the current depth.
- ``tap``: a tap sequence on the current spot, timed by *contact*: contact k
  lasts ``taps[k]`` seconds and the break after it (no contact) ``breaks[k]``
  seconds; the fingertip presses to ``depth`` (or ``force``) and waits at
  ``standoff`` between taps.  The first contact starts ``TAP_RAMP`` after the
  step starts and the step ends ``TAP_RAMP`` after the last contact, the hand
  back at its standoff: a tap step lasts ``sum(taps) + sum(breaks) + 2 TAP_RAMP``,
  after 0.05 s to reach the standoff first when the hand is not there.  With
  ``segment`` the hand first jumps to that segment's standoff in ``duration``,
  so the break from the last contact of a tap step to the first of a tap step
  that jumps is ``duration + 2 TAP_RAMP``.

Taps are planned by contact (:func:`plan_taps`).  A contact starts when the
fingertip reaches the skin and ends when it leaves it, which is not when its
reference does: the fingertip trails its reference (:func:`tracking_lag`:
0.9 ms with the default hand), and pressed at a depth it leaves the skin well
before its reference is back at the surface -- the PD spring holds it far less
deep than its reference, and the damping pulls it out as soon as the reference
moves (:func:`release_time`: 2.4 ms, where the reference takes 8.4 ms to come
up 3 mm at the tap speed of a 5 mm standoff).  So the reference moves at the
tap speed ``standoff / (TAP_RAMP - lag)``, crosses the surface that lag before
a contact is to start and starts out of the skin that release time before it
is to end, both from the hand's model of itself: per axis the fingertip's
``mass`` on its PD spring (``stiffness``, ``damping``), the skin a spring of
``skin_stiffness``.  A tap too short to reach ``depth`` turns back earlier,
less deep; a break too short to leave the skin and come back is a
:class:`~drake_skin.errors.ConfigError`.

In the closed loop the skin feels (force above ``sim_skin.press_threshold``)
contacts of the scripted length to within 3 ms (0-2 ms short on the arm, 3 ms
on a gripper pad), starting 3-4 ms after their scripted time (the plant's step,
the skin's tick, the arm's sag under gravity).  The segment mapper reports each
within one frame period (``sim_skin.min_interval``) of the script: its press
ends with the skin's first frame after the release, and starts a tick after
the contact, or up to a frame period later when a keep-alive frame has just
gone (``tests/station/test_hand_contact_timing.py`` measures both).  The spots
are those of the initial configuration: skin that yields under the press (a
gripper pad on its finger drive) gives way to the plan, and the contact is
lighter than ``force`` asks.

The settings -- :class:`~drake_skin.station.config.HandConfig`, its steps and
the script checks that need no robot -- live in :mod:`drake_skin.station.config`.
"""


from dataclasses import dataclass

import numpy as np
from pydrake.geometry import (
    AddContactMaterial,
    ProximityProperties,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import (
    PdControllerGains,
    PrismaticJoint,
    SpatialInertia,
    UnitInertia,
)
from pydrake.trajectories import PiecewisePolynomial

from drake_skin.errors import ConfigError
from drake_skin.skin.layout import SkinLayout
from drake_skin.skin.segments import contact_points
from drake_skin.station.config import TAP_RAMP, HandConfig, HandStep, check_hand_script

HAND_INSTANCE = "hand"
HAND_BODY = "fingertip"


def add_hand(plant: MultibodyPlant, config: HandConfig):
    """Adds the fingertip on its x/y/z chain to an unfinalized plant; returns the instance."""
    hand = plant.AddModelInstance(HAND_INSTANCE)
    tiny = SpatialInertia(1e-3, np.zeros(3), UnitInertia.SolidSphere(0.01))
    parent = plant.world_body()
    axes = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}
    park = np.asarray(config.park, float)
    for k, (name, axis) in enumerate(axes.items()):
        last = k == 2
        inertia = (SpatialInertia(config.mass, np.zeros(3),
                                  UnitInertia.SolidSphere(config.radius)) if last else tiny)
        body = plant.AddRigidBody(HAND_BODY if last else f"hand_{name}_link", hand, inertia)
        joint = plant.AddJoint(PrismaticJoint(
            f"hand_{name}", plant.world_frame() if k == 0 else parent.body_frame(),
            body.body_frame(), axis, -10.0, 10.0, 0.0))
        joint.set_default_translation(park[k])
        actuator = plant.AddJointActuator(f"hand_{name}_motor", joint)
        actuator.set_controller_gains(PdControllerGains(p=config.stiffness, d=config.damping))
        parent = body
    props = ProximityProperties()
    AddContactMaterial(dissipation=2.0, point_stiffness=config.skin_stiffness,
                       friction=CoulombFriction(0.5, 0.5), properties=props)
    plant.RegisterCollisionGeometry(parent, RigidTransform(), Sphere(config.radius),
                                    "fingertip", props)
    plant.RegisterVisualGeometry(parent, RigidTransform(), Sphere(config.radius),
                                 "fingertip", np.array([0.95, 0.75, 0.6, 1.0]))
    plant.set_gravity_enabled(hand, False)
    return hand


# --------------------------------------------------------------------------- contact timing
#
# The hand's model of itself, to plan taps by contact: per axis the fingertip's
# mass on its PD spring (``stiffness``, ``damping``), tracking the reference's
# position and velocity; the skin a spring of ``skin_stiffness``.


def _free_response(mass: float, damping: float, stiffness: float, x0: float, v0: float,
                   t: np.ndarray) -> np.ndarray:
    """x(t) of ``mass x'' + damping x' + stiffness x = 0`` from x(0) = x0, x'(0) = v0."""
    l1, l2 = np.roots([mass, damping, stiffness]).astype(complex)
    if abs(l1 - l2) < 1e-9 * abs(l1):  # critically damped: the limit of distinct roots
        l2 = l1 * (1.0 + 1e-6)
    c1 = (v0 - l2 * x0) / (l1 - l2)
    return (c1 * np.exp(l1 * t) + (x0 - c1) * np.exp(l2 * t)).real


def tracking_lag(config: HandConfig, t: float) -> float:
    """How far [s] the fingertip trails its reference ``t`` seconds after the
    reference set off from rest at a constant speed, in free motion (the PD's
    position error over the speed; the same at every speed)."""
    return float(_free_response(config.mass, config.damping, config.stiffness, 0.0, 1.0,
                                np.asarray(t, float)))


def release_time(config: HandConfig, depth: float, speed: float) -> float:
    """When [s] the fingertip leaves the skin after its reference, at rest ``depth``
    [m] below the surface, starts out at ``speed`` [m/s].

    Earlier than the reference reaches the surface (``depth / speed``): the PD
    spring holds the fingertip far less deep than its reference, and its damping
    pulls it out as soon as the reference moves.
    """
    k, kc, d = config.stiffness, config.skin_stiffness, config.damping
    stiff = k + kc  # in contact the PD and the skin act in parallel
    # The height x above the surface: a ramp x_p = a + b t plus the free response
    # from the pressed rest x(0) = -k depth / stiff, x'(0) = 0.
    b = k * speed / stiff
    a = (-k * depth + d * speed - d * b) / stiff
    t = np.arange(0.0, depth / speed + _EDGE_STEP, _EDGE_STEP)
    x = a + b * t + _free_response(config.mass, d, stiff, -k * depth / stiff - a, -b, t)
    out = np.flatnonzero(x >= 0.0)
    if len(out) == 0 or out[0] == 0:
        return depth / speed if len(out) == 0 else 0.0
    j = out[0]
    return float(t[j - 1] + _EDGE_STEP * -x[j - 1] / (x[j] - x[j - 1]))


def _root(f, lo: float, hi: float) -> float:
    """A root of ``f`` in [lo, hi] where f(lo) < 0 <= f(hi), by bisection (to 1e-12 of hi - lo)."""
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
    return lo


_EDGE_STEP = 1e-5  # [s] resolution of release_time
_MIN_STEP = 1e-4  # [s] shortest time between two knots of the trajectory
_TO_STANDOFF = 0.05  # [s] for a tap step to reach its standoff when the hand is not there


@dataclass(frozen=True)
class TapPlan:
    """A tap sequence planned by contact time (:func:`plan_taps`)."""

    #: Knot times [s] from the step's start (the hand at its standoff there) ...
    times: np.ndarray
    #: ... and the reference height of the fingertip above the skin there [m].
    heights: np.ndarray
    #: The contacts the plan makes: (start, end) [s] from the step's start.
    contacts: tuple[tuple[float, float], ...]
    #: The tap speed [m/s]: the reference's speed in and out.
    speed: float


def plan_taps(config: HandConfig, taps, breaks, *, standoff: float, depth: float,
              where: str = "hand.script", item: str = "tap") -> TapPlan:
    """The reference of a tap sequence that makes contact k last ``taps[k]`` and
    break k ``breaks[k]``, starting ``TAP_RAMP`` after the step's start.

    The reference sets off from ``standoff`` at the step's start and moves at the
    tap speed; it crosses the surface :func:`tracking_lag` before a contact is to
    start, and starts out of the skin :func:`release_time` before it is to end
    (a tap too short to reach ``depth`` turns back earlier, less deep).  It is
    back at the standoff ``TAP_RAMP`` after the last contact (later if that asks
    for more than twice the tap speed: a press much deeper than the standoff).
    Raises :class:`ConfigError` (naming ``item``) for no taps, a standoff or depth
    that is not > 0 and a break too short to leave the skin and come back.
    """
    if not standoff > 0:
        raise ConfigError(f"a tap needs a standoff > 0, got {standoff}", where=where,
                          item=item, field="standoff")
    if not depth > 0:
        raise ConfigError(f"a tap needs a depth > 0 (or a force > 0), got {depth}",
                          where=where, item=item, field="depth")
    if not taps:
        raise ConfigError("a tap step needs at least one tap", where=where, item=item,
                          field="taps")
    # The reference's time from the standoff to the surface, so that contact starts
    # TAP_RAMP after it set off.
    travel = _root(lambda t: t + tracking_lag(config, t) - TAP_RAMP, 0.0, 2 * TAP_RAMP)
    lag = TAP_RAMP - travel
    speed = standoff / travel

    def pressed_for(deep: float) -> float:  # reference surface-to-surface time of a press
        return deep / speed + release_time(config, deep, speed)

    knots: list[tuple[float, float]] = []
    contacts: list[tuple[float, float]] = []
    start = TAP_RAMP
    left = 0.0  # when the reference last came out through the surface
    for k, length in enumerate(taps):
        end = start + length
        inside = start - lag  # the reference reaches the surface
        if k > 0:
            gap = inside - left  # the reference's time outside
            if gap < 2 * _MIN_STEP:
                need = breaks[k - 1] - gap + 2 * _MIN_STEP
                raise ConfigError(f"break {k} of {breaks[k - 1]} s is too short: the hand "
                                  f"needs {need:.4f} s to leave the skin and come back",
                                  where=where, item=item, field="breaks")
            if 2 * travel + _MIN_STEP < gap:
                knots += [(left + travel, standoff), (inside - travel, standoff)]
            else:
                knots.append((left + 0.5 * gap, 0.5 * gap * speed))
        knots.append((inside, 0.0))
        deep = depth
        if pressed_for(depth) + _MIN_STEP < end - inside:
            out = end - release_time(config, depth, speed)
            knots += [(inside + depth / speed, -depth), (out, -depth)]
        else:  # turn back before the full depth: as deep as leaves in time
            pressed = end - inside
            deep = _root(lambda d, pressed=pressed: pressed_for(d) - pressed, 0.0, depth)
            out = inside + deep / speed
            knots.append((out, -deep))
        left = out + deep / speed
        knots.append((left, 0.0))
        contacts.append((start, end))
        if k < len(breaks):
            start = end + breaks[k]
    # Back at the standoff TAP_RAMP after the last contact, at up to twice the tap speed.
    knots.append((max(contacts[-1][1] + TAP_RAMP, left + 0.5 * travel), standoff))
    times, heights = np.array(knots).T
    return TapPlan(times, heights, tuple(contacts), speed)


def compile_hand_script(config: HandConfig, spot_of, *, where: str = "hand.script"
                        ) -> PiecewisePolynomial:
    """The script as a piecewise-linear trajectory of the fingertip (world) [m].

    ``spot_of(segment_id, lam, alpha) -> (point_W, outward_normal_W)`` resolves a
    spot on the skin (at the robot's initial configuration).  Depths and
    standoffs are measured from the skin surface to the fingertip's surface.
    """
    times = [0.0]
    points = [np.asarray(config.park, float)]
    state = {"spot": None, "segment": 0, "lam": 0.5, "alpha": 0.5, "depth": 0.0}

    def add(dt: float, p: np.ndarray) -> None:
        times.append(times[-1] + max(float(dt), _MIN_STEP))
        points.append(np.asarray(p, float))

    def press_depth(step: HandStep) -> float:
        if step.force > 0:
            return step.force / config.stiffness + step.force / config.skin_stiffness
        return step.depth

    def spot(step: HandStep, i: int) -> tuple[np.ndarray, np.ndarray]:
        segment = step.segment or state["segment"]
        if not segment:
            raise ConfigError("needs a segment (no earlier step named one)",
                              where=where, item=f"step {i} ({step.action})", field="segment")
        state.update(segment=segment, lam=step.lam, alpha=step.alpha)
        try:
            p, n = spot_of(segment, step.lam, step.alpha)
        except ValueError as exc:
            raise ConfigError(str(exc), where=where, item=f"step {i} ({step.action})",
                              field="segment") from None
        # The fingertip's centre when its surface just touches the skin there.
        return np.asarray(p) + config.radius * np.asarray(n), np.asarray(n)

    def need_spot(i: int, step: HandStep) -> tuple[np.ndarray, np.ndarray]:
        if state["spot"] is None:
            raise ConfigError("needs an earlier approach (no spot to work on)", where=where,
                              item=f"step {i} ({step.action})", field="action")
        return state["spot"]

    check_hand_script(config, where=where)
    for i, step in enumerate(config.script):
        if step.action == "move":
            add(step.duration, step.position)
            state["spot"] = None
        elif step.action == "approach":
            p, n = spot(step, i)
            state["spot"], state["depth"] = (p, n), -step.standoff
            add(step.duration, p + step.standoff * n)
        elif step.action == "press":
            p, n = need_spot(i, step)
            state["depth"] = press_depth(step)
            add(step.duration, p - state["depth"] * n)
        elif step.action == "hold":
            add(step.duration, points[-1])
        elif step.action == "advance":
            p, n = need_spot(i, step)
            state["depth"] += step.distance
            add(step.duration, p - state["depth"] * n)
        elif step.action == "retract":
            p, n = need_spot(i, step)
            state["depth"] -= step.distance
            add(step.duration, p - state["depth"] * n)
        elif step.action == "slide":
            need_spot(i, step)
            p, n = spot(step, i)
            state["spot"] = (p, n)
            add(step.duration, p - state["depth"] * n)
        elif step.action == "tap":
            if step.segment:
                p, n = spot(step, i)
                state["spot"] = (p, n)
                add(step.duration, p + step.standoff * n)
            p, n = need_spot(i, step)
            out = p + step.standoff * n
            if np.linalg.norm(points[-1] - out) > 1e-9:
                add(_TO_STANDOFF, out)
            start = times[-1]
            plan = plan_taps(config, step.taps, step.breaks, standoff=step.standoff,
                             depth=press_depth(step), where=where,
                             item=f"step {i} ({step.action})")
            for t, h in zip(plan.times, plan.heights, strict=True):
                add(start + t - times[-1], p + h * n)
            state["depth"] = -step.standoff
    add(0.5, points[-1])  # rest at the end of the script
    return PiecewisePolynomial.FirstOrderHold(times, np.array(points).T)


def make_spot_resolver(plant: MultibodyPlant, layout: SkinLayout, robot_instance):
    """``spot_of(segment_id, lam, alpha)`` in the world at the plant's default state."""
    context = plant.CreateDefaultContext()

    def spot_of(segment_id: int, lam: float, alpha: float):
        i = layout.index_of_id(int(segment_id))
        body = plant.GetBodyByName(layout.links[i], robot_instance)
        c, n = contact_points(layout.corners[i], layout.normals[i], lam, alpha,
                              layout.bulge[i])
        X_WB = plant.EvalBodyPoseInWorld(context, body)
        return X_WB.multiply(c), X_WB.rotation().multiply(n)

    return spot_of
