"""Self-collision avoidance: cost per control tick of the repulsion and of the guard.

The bundled robot (``models/sdf/robot.sdf``) in the controller's own collision
model: one convex hull per link (12 geometries, the default), and for
comparison the detailed geometry (57: link cores + skin patches).  Poses:

- ``far``: the default arm pose ``[0, 0.6, 0, 1.2, 0, 0.6, 0, 0]``; no link pair
  within the 4 cm influence distance (the common case);
- ``near``: ``arm_joint2`` = 1.75 (upper arm over the platform's front edge): three
  link pairs within 4 cm, the closest at 2.0 cm.

The measured q alternates by 1e-6 rad each call so no cached pose is reused
(the Lipschitz bound of ``PairDistanceCache`` still skips the query when
nothing can be in range: that is the point).  ``tick_*`` add the repulsion's
periodic update (scaled to one 1 ms tick: it runs every ``query_period``) and
the guard's; ``tick_far`` is the far tick's work by the two stages' own step
functions (``SelfCollisionGuard.step``, ``SelfCollisionWrenches.query``),
``tick_far_stage_systems`` the same through their ``StageSystem`` (the pydrake
update calls included).  The guard is timed by its periodic discrete update
(``EvalUniquePeriodicDiscreteUpdate``): a safe command far from everything
(one query), and a command into the platform that it must scale (bisection,
about 2 (steps + 2) queries).
"""

from __future__ import annotations

import numpy as np

from benchmarks.runner import Row, median_time
from drake_skin.controller.self_collision.config import SelfCollisionConfig
from drake_skin.controller.self_collision.guard import SelfCollisionGuard
from drake_skin.controller.self_collision.model import RobotCollisionModel
from drake_skin.controller.self_collision.repulsion import SelfCollisionWrenches
from drake_skin.controller.stage import StageSystem
from drake_skin.signals import (
    NUM_ARM_JOINTS,
    NUM_ROBOT_DOFS,
    PORT_ARM_DESIRED_STATE,
    PORT_BASE_TWIST,
    PORT_ROBOT_STATE,
)

NUMBER = 100  # calls per sample
FAR_ARM = [0.0, 0.6, 0.0, 1.2, 0.0, 0.6, 0.0, 0.0]
NEAR_ARM = [0.0, 1.75, 0.0, 1.2, 0.0, 0.6, 0.0, 0.0]
TICK_GOAL_US = 10.0  # repulsion + guard per 1 ms control tick, nothing near


def _q(arm, finger: float = 0.03) -> np.ndarray:
    q = np.zeros(NUM_ROBOT_DOFS)
    q[3:11] = arm
    q[11:] = finger
    return q


def _alternating(q: np.ndarray) -> list[np.ndarray]:
    other = q.copy()
    other[4] += 1e-6
    return [q, other]


def bench_self_collision() -> list[Row]:
    config = SelfCollisionConfig()
    model = RobotCollisionModel(ignored_pairs=config.ignored_pairs)
    rows: list[Row] = []
    flip = [0]

    # The bare query (pose update + broad- and narrow-phase) at the influence range.
    detailed = RobotCollisionModel(ignored_pairs=config.ignored_pairs, link_hulls=False)
    for label, m in (("hull", model), ("detailed", detailed)):
        context = m.create_context()
        for name, arm in (("far", FAR_ARM), ("near", NEAR_ARM)):
            qs = _alternating(_q(arm))

            def query(qs=qs, m=m, context=context):
                flip[0] ^= 1
                return m.min_distance(context, qs[flip[0]], config.d_influence)

            t = median_time(query, number=NUMBER)
            rows.append(Row(f"self_collision/query_{name}_{label}", t * 1e6, "us",
                            note=f"min_distance, {m.num_geometries} geometries, range "
                                 f"{config.d_influence} m, d = {query():.4f} m"))

    # The repulsion's update body: query, closest pair per link pair, wrenches.
    repel = SelfCollisionWrenches(model, config)
    times = {}
    for name, arm in (("far", FAR_ARM), ("near", NEAR_ARM)):
        qs = _alternating(_q(arm))

        def wrenches(qs=qs):
            flip[0] ^= 1
            return repel.calc_wrenches(qs[flip[0]])

        times[name] = t = median_time(wrenches, number=NUMBER)
        _, d, n = wrenches()
        rows.append(Row(f"self_collision/wrenches_{name}", t * 1e6, "us",
                        note=f"{n} link pairs within range, closest {d:.4f} m"))

    # The repulsion's periodic update as the Simulator runs it (every query_period):
    # with nothing in range and the bound proving it, it does nothing at all.
    repel_system = StageSystem(repel)
    for name, arm in (("far", FAR_ARM), ("near", NEAR_ARM)):
        ctx = repel_system.CreateDefaultContext()
        states = [np.concatenate([x, np.zeros(NUM_ROBOT_DOFS)]) for x in _alternating(_q(arm))]
        fixed = repel_system.GetInputPort(PORT_ROBOT_STATE).FixValue(ctx, states[0])
        repel_system.ExecuteInitializationEvents(ctx)

        def repel_update(fixed=fixed, states=states, ctx=ctx):
            flip[0] ^= 1
            fixed.GetMutableData().get_mutable_value().SetFromVector(states[flip[0]])
            return repel_system.EvalUniquePeriodicDiscreteUpdate(ctx)

        t = median_time(repel_update, number=NUMBER)
        times[f"update_{name}"] = t * 1e-3 / config.query_period  # per 1 ms control tick
        rows.append(Row(f"self_collision/repulsion_update_{name}", t * 1e6, "us",
                        note=f"periodic update (every {config.query_period * 1e3:g} ms)"))

    # The guard's periodic update.
    guard = SelfCollisionGuard(model, config, period=1e-3)
    guard_system = StageSystem(guard)
    for name, arm, v in (("pass_far", FAR_ARM, 0.2), ("scale_near", NEAR_ARM, 0.5)):
        ctx = guard_system.CreateDefaultContext()
        q = _q(arm)
        command = np.concatenate([q[3:11], np.zeros(NUM_ARM_JOINTS)])
        command[1] += v * 1e-3  # one tick of v rad/s on arm_joint2 (toward the platform)
        command[NUM_ARM_JOINTS + 1] = v
        guard_system.GetInputPort(PORT_ARM_DESIRED_STATE).FixValue(ctx, command)
        guard_system.GetInputPort(PORT_BASE_TWIST).FixValue(ctx, np.zeros(2))
        states = [np.concatenate([x, np.zeros(NUM_ROBOT_DOFS)]) for x in _alternating(q)]
        fixed = guard_system.GetInputPort(PORT_ROBOT_STATE).FixValue(ctx, states[0])
        guard_system.ExecuteInitializationEvents(ctx)

        def guard_tick(fixed=fixed, states=states, ctx=ctx):
            flip[0] ^= 1
            fixed.GetMutableData().get_mutable_value().SetFromVector(states[flip[0]])
            return guard_system.EvalUniquePeriodicDiscreteUpdate(ctx)  # not applied: same tick

        times[name] = t = median_time(guard_tick, number=NUMBER)
        before = guard.queries
        update = guard_tick().get_vector(1).value()
        rows.append(Row(f"self_collision/guard_{name}", t * 1e6, "us",
                        note=f"s = {update[1]:.3f}, {guard.queries - before} queries per tick, "
                             f"predicted d = {update[0]:.4f} m"))
    far_tick = times["update_far"] + times["pass_far"]
    rows.append(Row("self_collision/tick_far_stage_systems", far_tick * 1e6, "us",
                    note="repulsion update per tick + guard update, nothing near, as the "
                         "controller diagram's StageSystems"))

    # The same work by the stages' own step functions: the guard's step on its
    # state arrays (compiled; a pass needs no query) every tick and the
    # repulsion's query every query_period, without a system's update call.
    own = {}
    guard = SelfCollisionGuard(model, config, period=1e-3)
    repel = SelfCollisionWrenches(model, config)
    q = _q(FAR_ARM)
    arm = np.concatenate([q[3:11], np.zeros(NUM_ARM_JOINTS)])
    arm[1] += 0.2e-3
    arm[NUM_ARM_JOINTS + 1] = 0.2
    twist = np.zeros(2)
    states = [np.concatenate([x, np.zeros(NUM_ROBOT_DOFS)]) for x in _alternating(q)]
    command, status = guard.initial_command(states[0]), guard.initial_status()
    held = np.array([np.inf, 0.0])

    def guard_step():
        flip[0] ^= 1
        guard.step(arm, twist, states[flip[0]], command.copy(), status.copy())

    def repel_query():
        flip[0] ^= 1
        return repel.query(states[flip[0]], held)

    guard_step()
    repel_query()
    own["guard"] = median_time(guard_step, number=NUMBER)
    own["repel"] = median_time(repel_query, number=NUMBER) * 1e-3 / config.query_period
    own_tick = own["guard"] + own["repel"]
    rows.append(Row("self_collision/tick_far", own_tick * 1e6, "us", f"<= {TICK_GOAL_US:g} us",
                    own_tick * 1e6 <= TICK_GOAL_US,
                    note=f"guard step {own['guard'] * 1e6:.1f} us + repulsion query per "
                         f"tick {own['repel'] * 1e6:.1f} us, nothing near (the common "
                         f"case), the stages' step functions without their systems"))
    near_tick = times["update_near"] + times["scale_near"]
    rows.append(Row("self_collision/tick_scaling", near_tick * 1e6, "us",
                    note="repulsion + guard while the guard scales a command"))
    return rows
