"""The autonomy's supervisor, :class:`AutonomyMachine`: runs the phase's motion
and applies Obstacle Detection (pure Python over a
:class:`~drake_skin.controller.autonomy.kinematics.RobotKinematics`, its own
plant context; the stage around it is
:class:`~drake_skin.controller.autonomy.system.AutonomousMotion`).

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
"""

import math

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from drake_skin.checks import check_config
from drake_skin.controller.autonomy.config import (
    AutonomyConfig,
    BaseDrive,
    CartesianMove,
    Explore,
    JointMove,
    Wriggle,
)
from drake_skin.controller.autonomy.exploration import _ExploreRunner
from drake_skin.controller.autonomy.kinematics import RobotKinematics, generalized_velocity
from drake_skin.controller.autonomy.motions import (
    _BaseDriveRunner,
    _CartesianMoveRunner,
    _JointMoveRunner,
    _WriggleRunner,
)
from drake_skin.controller.autonomy.state import (
    _EPS,
    DONE,
    IDLE,
    NUM_AUTONOMY_VELOCITY,
    PAUSED,
    REVERSING,
    RUNNING,
    STATE_NAMES,
    STOPPED,
    AutonomyEvent,
    AutonomyState,
    Tick,
    _Stop,
)
from drake_skin.errors import ConfigError
from drake_skin.signals import Mode, SkinContacts
from drake_skin.skin.layout import SkinLayout


def in_direction_of_motion(normal_W: np.ndarray, velocity_W: np.ndarray, *,
                           cos_cone: float, min_speed: float) -> bool:
    """Does a surface with outward normal ``normal_W`` moving at ``velocity_W`` press
    into what touches it?  ``n·v > max(min_speed, |v| cos_cone)``."""
    vn = float(normal_W @ velocity_W)
    return vn > max(min_speed, float(np.linalg.norm(velocity_W)) * cos_cone)


_RUNNERS = {JointMove: _JointMoveRunner, BaseDrive: _BaseDriveRunner,
            CartesianMove: _CartesianMoveRunner, Explore: _ExploreRunner,
            Wriggle: _WriggleRunner}


def compile_motion(name: str, motion, *, where: str = "<autonomy>"):
    """A runner for one motion config: its declared rules
    (:func:`~drake_skin.checks.check_config`, paths under ``autonomy.motions.<name>``),
    then its structure; raises :class:`ConfigError` on bad values."""
    item = f"autonomy.motions.{name}"
    runner = _RUNNERS.get(type(motion))
    if runner is None:
        raise ConfigError(f"unknown motion kind {type(motion).__name__}", where=where,
                          item=item)
    check_config(motion, where=where, prefix=item)
    return runner(motion, where, item)


class AutonomyMachine:
    """The supervisor: runs the phase's motion and applies Obstacle Detection."""

    def __init__(self, plant: MultibodyPlant, layout: SkinLayout,
                 config: AutonomyConfig | None = None, *, pulse_max: float = 0.25,
                 model_instance: ModelInstanceIndex | str | None = None,
                 where: str = "<autonomy>"):
        self.config = config = config or AutonomyConfig()
        check_config(config, where=where, prefix="autonomy")
        self.layout = layout
        self.period = float(config.period)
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


__all__ = ["AutonomyMachine", "compile_motion", "in_direction_of_motion"]
