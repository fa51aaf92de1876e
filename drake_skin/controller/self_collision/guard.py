"""The pre-command self-collision check: :class:`SelfCollisionGuard`.

"Potential self-collisions are detected by the system before the arm moves":
between the controller and the station, each control tick the guard predicts
the configuration the arm command leads to within ``lookahead`` seconds and,
if any two links would come closer than ``d_min`` (plus a margin on the
set-point for the drive's compliance), scales the command down (bisection on
a factor s in [0, 1], :func:`largest_safe_scale`) until they do not.  The
ticks that need no query run compiled
(:mod:`~drake_skin.controller.self_collision.guard_tick`).
"""

import math
from collections.abc import Callable

import numpy as np

from drake_skin.controller.self_collision.bounds import distance_slack
from drake_skin.controller.self_collision.cache import PairDistanceCache
from drake_skin.controller.self_collision.config import (
    SelfCollisionConfig,
    validate_self_collision_config,
)
from drake_skin.controller.self_collision.guard_tick import (
    _ANCHORED,
    _ARM,
    _HELD,
    _HELD_Q,
    _HELD_STEP,
    _NUM_COMMAND,
    _P_DINF,
    _P_DMIN,
    _P_DT,
    _P_GAIN,
    _P_MARGIN,
    _P_RECOVERY,
    _Q,
    _RECOVERING,
    _TICK_PASS,
    _TICK_SLOW,
    _TWIST,
    _V,
    HOLD_RECHECK,
    NUM_GUARD_STATUS,
    GuardStatus,
    _guard_tick_finish,
    guard_tick_fast,
)
from drake_skin.controller.self_collision.model import RobotCollisionModel
from drake_skin.controller.stage import Input, Output, Stage, Var
from drake_skin.signals import (
    ARM_SLICE,
    NUM_ARM_JOINTS,
    NUM_ROBOT_DOFS,
    PORT_ARM_DESIRED_STATE,
    PORT_BASE_TWIST,
    PORT_ROBOT_STATE,
    PORT_SELF_COLLISION_STATUS,
)


def largest_safe_scale(is_safe: Callable[[float], bool], steps: int) -> float:
    """Largest scale s in [0, 1] with ``is_safe(s)``, by bisection.

    Tries s = 1 first; assumes s = 0 is safe (the caller makes it so).  With
    ``steps`` bisection steps the result is within ``2**-steps`` below the
    boundary for a predicate that switches once along [0, 1]; otherwise it is
    still a safe s (the bisection keeps a safe lower end), never an unsafe one.
    """
    if is_safe(1.0):
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        if is_safe(mid):
            lo = mid
        else:
            hi = mid
    return lo


class SelfCollisionGuard(Stage):
    """Pre-command self-collision check: scales arm commands that would collide.

    .. code-block:: text

                                  ┌────────────────────┐
         arm.desired_state (in) ─►│                    ├─► arm.desired_state
       base.twist_command (in) ──►│ SelfCollisionGuard ├─► base.twist_command
         robot.state_measured ───►│                    ├─► self_collision.status
                                  └────────────────────┘

    - inputs: the P-controller's ``arm.desired_state`` ``[q_c (8); v_c (8)]`` and
      ``base.twist_command`` ``[v; ω]``, and the measured ``[q; v]`` (26).
    - outputs: the same command ports, guarded; ``self_collision.status``
      (:data:`NUM_GUARD_STATUS`, see :class:`GuardStatus`).

    Each tick (period ``period``) the controller asks to move the set-point
    from ``q_p`` (issued last tick) by ``step = q_c - q_p``.  That motion,
    scaled by s and extrapolated over the lookahead ``T`` (``(1 + T / period)
    s step``: "where this command leads in T if it goes on"), is checked from
    two starting points:

    (a) the set-point ``q_p`` (where the drive takes the arm), and
    (b) the measured arm q ``q_m`` (where the arm *is*: covers a tracking error
        -- gravity sag, a hand's push -- that lies beyond the set-point; skipped
        when :func:`distance_slack` proves it cannot matter).

    The issued command is ``[q_p + s step; s v_c]`` with the largest s in
    [0, 1] (:func:`largest_safe_scale`) for which every link pair stays at least
    ``d_min + compliance_margin`` apart along (a) and ``d_min`` along (b)
    (fingers at their measured positions).  The margin on the set-point covers
    a push that comes *after* the guard has stopped the arm: no set-point
    scaling can undo the deflection it causes through the drive's stiffness.
    If a start point is itself already inside ``d_min``, its threshold is its
    own distance: only motions that do not bring the links closer pass.  So a
    safe command passes unchanged (s = 1), an approach toward ``d_min``
    decelerates smoothly (each tick covers at most ``period / (period + T)`` of
    the remaining gap), and s = 0 holds the last set-point (not the measured q,
    which would let the arm sag away under gravity) with zero velocity.  After
    a scaled tick the issued set-point rejoins the controller's, rate-limited
    to ``|v_c| + recovery_speed`` per joint (and checked the same way).

    The base twist passes through unscaled: every robot body rides on the
    platform, so a platform motion moves the whole robot rigidly and leaves
    every self-distance exactly unchanged (obstacles are not this guard's
    business).  It goes through the guard all the same so that arm and base
    commands leave on the same tick.

    Holding is always safe, so a tick whose step and measured q are within
    :data:`HOLD_RECHECK` of those of the tick that last decided to hold holds
    again without a query (a held arm under a steady push costs nothing).

    State (numeric): ``command``, the issued ``[q (8); v (8); twist (2)]``
    followed by ``[anchored, recovering, held, the held tick's step (8), its
    measured q (13)]`` (the layout of
    :mod:`~drake_skin.controller.self_collision.guard_tick`), and ``status``
    (:class:`GuardStatus`), advanced every ``period`` by :meth:`step`.
    Outputs are state (one control period of delay on arm and base commands,
    no direct feedthrough, no algebraic loop): the command ports are slices of
    ``command``, ``self_collision.status`` is ``status``.  The initialization
    anchors the set-point to the measured q; a non-finite input holds the last
    set-point with zero velocity and twist.
    """

    name = "self_collision_guard"

    def __init__(self, model: RobotCollisionModel, config: SelfCollisionConfig | None = None,
                 *, period: float = 1e-3):
        self.config = config = config if config is not None else SelfCollisionConfig()
        validate_self_collision_config(config)
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period must be > 0, got {period!r}")
        self.model = model
        self._dt = period
        self._cache = PairDistanceCache(model)
        self._model_context = self._cache.context
        # The checks from the measured q (b) get their own bounds: with a tracking
        # error they lie too far from the set-point's (a) for one reference per pair.
        self._cache_measured = PairDistanceCache(model)
        #: False: every tick takes the Python path (:meth:`_tick`), without the kernel
        self.fast_path = model.pair_levers.shape[1] == NUM_ROBOT_DOFS
        self._joint_reach = np.ascontiguousarray(model.joint_reach, dtype=float)
        self._params = np.zeros(6)
        self._params[[_P_DT, _P_RECOVERY, _P_GAIN, _P_DMIN, _P_MARGIN, _P_DINF]] = [
            period, config.recovery_speed, 1.0 + config.lookahead / period, config.d_min,
            config.compliance_margin, config.d_influence]
        self._q_a = np.zeros(NUM_ROBOT_DOFS)
        self._q_b = np.zeros(NUM_ROBOT_DOFS)
        self._q_p = np.zeros(NUM_ARM_JOINTS)  # the kernel's set-point and step
        self._step = np.zeros(NUM_ARM_JOINTS)
        # guard_tick_fast's arrays (changed in place only): one tuple for every tick.
        cache, measured = self._cache, self._cache_measured
        self._fast_constants = (self._joint_reach, self._params, cache.d_ref, cache.q_ref,
                                cache._levers, self._q_a, cache._mask, measured.d_ref,
                                measured.q_ref, self._q_b, self._q_p, self._step,
                                model.pair_shapes, cache.n_ref, measured.n_ref)

        self.period = period
        self.inputs = (Input(PORT_ARM_DESIRED_STATE, size=2 * NUM_ARM_JOINTS),
                       Input(PORT_BASE_TWIST, size=2),
                       Input(PORT_ROBOT_STATE, size=2 * NUM_ROBOT_DOFS))
        self.state = (Var("command", np.zeros(_NUM_COMMAND)),
                      Var("status", self.initial_status()))
        self.outputs = (
            Output(PORT_ARM_DESIRED_STATE, size=2 * NUM_ARM_JOINTS,
                   calc=lambda state, inputs, out: state["command"][_ARM]),
            Output(PORT_BASE_TWIST, size=2,
                   calc=lambda state, inputs, out: state["command"][_TWIST]),
            Output(PORT_SELF_COLLISION_STATUS, state="status"))

    # -- the distance of a predicted arm configuration

    def distance(self, q_robot: np.ndarray, q_arm: np.ndarray, max_distance: float,
                 *, measured: bool = False) -> float:
        """Smallest link-pair distance with the arm at ``q_arm`` (the other
        positions from ``q_robot``); ``inf`` when none is within ``max_distance``.
        ``measured``: a configuration of path (b) (its own cache of bounds)."""
        q = np.array(q_robot, dtype=float)
        q[ARM_SLICE] = q_arm
        cache = self._cache_measured if measured else self._cache
        cache.enabled = self._cache.enabled
        return cache.min_distance(q, max_distance)

    @property
    def queries(self) -> int:
        """Drake distance queries made so far (for benchmarks and tests; the
        Lipschitz bound of the :class:`PairDistanceCache` answers the others)."""
        return self._cache.queries + self._cache_measured.queries

    # -- the step

    def initialize(self, state, inputs) -> None:
        """Anchors the set-point at the measured state (unchanged when it is not finite)."""
        command = self.initial_command(inputs[PORT_ROBOT_STATE])
        if command is not None:
            state["command"] = command

    def initial_command(self, x: np.ndarray) -> np.ndarray | None:
        """The command state anchored at the measured x (None: x not finite)."""
        x = np.asarray(x)
        if not np.isfinite(x).all():
            return None
        command = np.zeros(_NUM_COMMAND)
        command[_Q] = x[ARM_SLICE]
        command[_ANCHORED] = 1.0
        return command

    def initial_status(self) -> np.ndarray:
        """The ``status`` variable's initial value."""
        status = np.zeros(NUM_GUARD_STATUS)
        status[[GuardStatus.MIN_DISTANCE, GuardStatus.LOWEST_DISTANCE]] = math.inf
        status[GuardStatus.SCALE] = 1.0
        status[GuardStatus.THRESHOLD] = self.config.d_min
        return status

    def update(self, t, state, inputs) -> None:
        # The state starts as a copy of the pre-tick one: stepped in place.
        self.step(inputs[PORT_ARM_DESIRED_STATE], inputs[PORT_BASE_TWIST],
                  inputs[PORT_ROBOT_STATE], state["command"], state["status"])

    def step(self, arm: np.ndarray, twist: np.ndarray, x: np.ndarray, command: np.ndarray,
             status: np.ndarray) -> None:
        """One guard tick on the ``command`` / ``status`` state vectors, in place.

        Compiled (:func:`guard_tick_fast`) but for the distance queries; the
        Python path :meth:`_tick` when :attr:`fast_path` is off or the cache
        disabled (the same numbers).
        """
        if not (self.fast_path and self._cache.enabled):
            self._tick(arm, twist, x, command.copy(), status.copy(), (command, status))
            return
        outcome = guard_tick_fast(arm, twist, x, command, status, command, status,
                                  *self._fast_constants)
        if outcome != _TICK_SLOW:
            if outcome == _TICK_PASS:
                self._cache.skipped += 1
            return
        # A query is needed: the kernel's prelude (q_p, step; finite, not a
        # hold), the Python decision, the kernel's epilogue (as _tick).
        s, d_s, threshold = self.scale(x[:NUM_ROBOT_DOFS], self._q_p, self._step)
        _guard_tick_finish(arm, twist, x, command, status, self._q_p, self._step,
                           s, d_s, threshold, True)

    def _tick(self, arm, twist, x, command, status, out) -> None:
        """The tick in Python, with the queries (bit-identical to the compiled path)."""
        c, dt = self.config, self._dt
        arm, twist, x = np.asarray(arm), np.asarray(twist), np.asarray(x)
        if not (np.isfinite(arm).all() and np.isfinite(twist).all() and np.isfinite(x).all()):
            command[_V] = 0.0
            command[_TWIST] = 0.0
            status[GuardStatus.FAULT_TICKS] += 1
            self._store(out, command, status)
            return
        q_c, v_c = arm[:NUM_ARM_JOINTS], arm[NUM_ARM_JOINTS:]
        q_robot = x[:NUM_ROBOT_DOFS]
        if command[_ANCHORED] < 0.5:
            command[_Q] = q_c
            command[_ANCHORED] = 1.0
        q_p = command[_Q].copy()
        target = q_c
        if command[_RECOVERING] > 0.5:
            reach = (np.abs(v_c) + c.recovery_speed) * dt
            target = q_p + np.clip(q_c - q_p, -reach, reach)
        step = target - q_p
        if (command[_HELD] > 0.5 and np.all(np.abs(step - command[_HELD_STEP]) < HOLD_RECHECK)
                and np.all(np.abs(q_robot[3:] - command[_HELD_Q][3:]) < HOLD_RECHECK)):
            # Nothing moved since a tick that held: hold again without a query.
            s, d_s, threshold = 0.0, status[GuardStatus.MIN_DISTANCE], \
                status[GuardStatus.THRESHOLD]
        else:
            s, d_s, threshold = self.scale(q_robot, q_p, step)
            if s == 0.0:
                command[_HELD_STEP], command[_HELD_Q] = step, q_robot
        command[_HELD] = float(s == 0.0)
        command[_Q] = q_p + s * step
        command[_V] = s * v_c
        command[_TWIST] = twist
        command[_RECOVERING] = float(bool(np.any(command[_Q] != q_c)))
        status[GuardStatus.MIN_DISTANCE] = d_s
        status[GuardStatus.SCALE] = s
        status[GuardStatus.SCALED_TICKS] += s < 1.0
        status[GuardStatus.HELD_TICKS] += s == 0.0
        status[GuardStatus.LOWEST_DISTANCE] = min(status[GuardStatus.LOWEST_DISTANCE], d_s)
        status[GuardStatus.THRESHOLD] = threshold
        self._store(out, command, status)

    def scale(self, q_robot: np.ndarray, q_p: np.ndarray, step: np.ndarray
              ) -> tuple[float, float, float]:
        """The guard's decision for one tick: ``(s, predicted distance, threshold)``.

        ``q_robot`` the measured positions (13), ``q_p`` the set-point issued
        last tick, ``step`` the set-point change the command asks for.  The
        step is extrapolated over the lookahead (``(1 + lookahead / period)``
        times) from the set-point (a) and from the measured arm q (b).
        """
        c = self.config
        q_m = q_robot[ARM_SLICE]
        gain = 1.0 + c.lookahead / self._dt
        error = q_m - q_p
        same = bool(np.all(np.abs(error) <= 1e-12))  # (b) is (a)
        slack = distance_slack(self.model.joint_reach, error)
        # Query ranges: only whether d >= d_min matters, so the first query looks
        # as far as the slack needs (its value is reported when within range);
        # a slack beyond d_influence (a large tracking error) always checks (b).
        use_slack = slack < c.d_influence
        d_set = c.d_min + c.compliance_margin  # what the set-point path (a) must keep
        first_range = d_set + slack if use_slack else d_set
        memo: dict[tuple[str, float], float] = {}

        def d(which: str, s: float, max_distance: float = d_set) -> float:
            if same:
                which = "a"
            key = (which, s)
            if key not in memo:
                start = q_p if which == "a" else q_m
                memo[key] = self.distance(q_robot, start + (s * gain) * step, max_distance,
                                          measured=which == "b")
            return memo[key]

        d_a1 = d("a", 1.0, first_range)
        if use_slack and d_a1 >= d_set + slack:
            return 1.0, d_a1, c.d_min  # (b) cannot be below d_min either
        if d_a1 >= d_set and d("b", 1.0) >= c.d_min:
            return 1.0, min(d_a1, d("b", 1.0)), c.d_min
        # A start point already inside its bound may only move outward from where it is.
        threshold_a = min(d_set, d("a", 0.0))
        threshold_b = min(c.d_min, d("b", 0.0))

        def is_safe(s: float) -> bool:
            return d("a", s) >= threshold_a and d("b", s) >= threshold_b

        s = largest_safe_scale(is_safe, c.bisection_steps)
        return s, min(d("a", s), d("b", s)), min(threshold_a, threshold_b)

    @staticmethod
    def _store(out: tuple[np.ndarray, np.ndarray], command: np.ndarray,
               status: np.ndarray) -> None:
        out[0][:] = command
        out[1][:] = status


__all__ = ["SelfCollisionGuard", "largest_safe_scale"]
