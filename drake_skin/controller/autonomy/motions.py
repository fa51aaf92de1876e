"""The runners of the motion kinds other than Exploration (paper 4.3).

One per config class of :mod:`drake_skin.controller.autonomy.config`
(``!Explore``'s is in :mod:`drake_skin.controller.autonomy.exploration`):

- ``!JointMove``: a straight line in arm joint space to ``target`` (or by it,
  ``relative``), the fastest joint on a trapezoidal profile (``speed``,
  ``acceleration``), tracked with a small position correction;
- ``!BaseDrive``: the platform's twist ``(v, ω)`` for ``duration`` seconds;
- ``!CartesianMove``: a link point along a world direction by ``distance``
  (trapezoidal profile; damped least squares over the arm joints, the link's
  orientation held as a secondary task in the null space of the point's
  motion -- as far as the joints upstream of the link allow -- and a pull
  toward the start posture in what is left);
- ``!Wriggle``: an oscillation of one arm joint
  (:func:`~drake_skin.controller.autonomy.handover.wriggle_profile`).

A runner takes a config whose declared rules were checked
(:func:`~drake_skin.controller.autonomy.supervisor.compile_motion` does) and
checks its structure when built (:class:`~drake_skin.errors.ConfigError`: sizes,
a zero direction, a joint name); ``start(tick)`` gives the progress of one run of the motion and
``step(tick, progress)`` the autonomy velocity ``[q̇_arm (8); v; ω]`` of the
tick and whether the motion is done.
"""

import math

import numpy as np

from drake_skin.controller.autonomy.config import BaseDrive, CartesianMove, JointMove, Wriggle
from drake_skin.controller.autonomy.handover import wriggle_profile
from drake_skin.controller.autonomy.state import _EPS, NUM_AUTONOMY_VELOCITY, Tick
from drake_skin.errors import ConfigError
from drake_skin.signals import ARM_JOINTS, NUM_ARM_JOINTS


def _vector3(values, where: str, item: str, fld: str, *, unit: bool = False) -> np.ndarray:
    v = np.asarray(values, float).reshape(-1)
    if v.shape != (3,):
        raise ConfigError(f"needs 3 numbers, got {list(values)}", where=where,
                          item=item, field=fld)
    if unit:
        norm = np.linalg.norm(v)
        if norm < 1e-9:
            raise ConfigError("must not be zero", where=where, item=item, field=fld)
        v = v / norm
    return v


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
        if target.shape != (NUM_ARM_JOINTS,):
            raise ConfigError(f"needs {NUM_ARM_JOINTS} joint angles, got "
                              f"{list(cfg.target)}", where=where, item=item, field="target")
        self.target = target
        self.speed = float(cfg.speed)
        self.acceleration = float(cfg.acceleration)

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
        self.distance = float(cfg.distance)
        self.speed = float(cfg.speed)
        self.acceleration = float(cfg.acceleration)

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


__all__ = ["trapezoid_step"]
