"""Exploration, the ``!Explore`` motion (paper 4.3).

Paper 4.3: "the robot will actively (though carefully) seek
contact with the environment".  An ``!Explore`` motion moves a point of one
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
:class:`~drake_skin.controller.autonomy.environment_model.EnvironmentModelSystem`.
"""

import math

import numpy as np

from drake_skin.controller.autonomy.config import Explore
from drake_skin.controller.autonomy.motions import _vector3
from drake_skin.controller.autonomy.state import NUM_AUTONOMY_VELOCITY, Tick
from drake_skin.signals import Mode

# Exploration stages.
_VIA, _SEARCH, _TRACE, _BACK_OFF, _HOME, _FINISHED = range(6)


class _ExploreRunner:
    """Probes: via moves, a guarded search, an optional trace, a back-off; then home."""

    def __init__(self, cfg: Explore, where: str, item: str):
        self.cfg = cfg
        self.point = _vector3(cfg.point, where, item, "point")
        self.probes = []
        for k, probe in enumerate(cfg.probes):
            sub = f"{item}: probes[{k}]"
            self.probes.append((
                [_vector3(v, where, sub, "via") for v in probe.via],
                _vector3(probe.direction, where, sub, "direction", unit=True),
                float(probe.max_distance),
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
