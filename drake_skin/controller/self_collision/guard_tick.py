"""The pre-command guard's state layout and its compiled tick.

:class:`GuardStatus` (the ``self_collision.status`` entries), the layout of
the guard's command state and kernel parameters, and the kernels of a tick:
:func:`guard_tick_fast` (the ticks that need no distance query) and
:func:`_guard_tick_finish` (the tick's end once its scale is decided), both
bit-identical to :meth:`~drake_skin.controller.self_collision.guard.SelfCollisionGuard._tick`.
"""

import math
from enum import IntEnum

from drake_skin.controller.self_collision.bounds import (
    BOUND_TOLERANCE,
    _copy,
    _pairs_possibly_within,
)
from drake_skin.jit import kernel
from drake_skin.signals import NUM_ARM_JOINTS, NUM_ROBOT_DOFS


class GuardStatus(IntEnum):
    """Entries of the ``self_collision.status`` output of :class:`SelfCollisionGuard`."""

    MIN_DISTANCE = 0  # predicted smallest link-pair distance of the issued command [m]
    #                   (inf: none within the query range, at least d_min + the slack)
    SCALE = 1  # scale factor s of the last tick (1: passed unchanged)
    SCALED_TICKS = 2  # count of ticks with s < 1
    HELD_TICKS = 3  # count of ticks with s = 0 (the set-point held)
    LOWEST_DISTANCE = 4  # smallest MIN_DISTANCE so far [m]
    THRESHOLD = 5  # the smallest bound the last tick had to keep (d_min, less if already inside)
    FAULT_TICKS = 6  # count of ticks with a non-finite input (command held, velocity 0)


NUM_GUARD_STATUS = len(GuardStatus)
# The entries as plain ints for the compiled tick (numba constants).
_S_MIN_D, _S_SCALE, _S_SCALED, _S_HELD = (
    int(GuardStatus.MIN_DISTANCE), int(GuardStatus.SCALE), int(GuardStatus.SCALED_TICKS),
    int(GuardStatus.HELD_TICKS))
_S_LOWEST, _S_THRESHOLD, _S_FAULTS = (
    int(GuardStatus.LOWEST_DISTANCE), int(GuardStatus.THRESHOLD), int(GuardStatus.FAULT_TICKS))

# Layout of the guard's ``command`` state variable.
_Q = slice(0, NUM_ARM_JOINTS)
_V = slice(NUM_ARM_JOINTS, 2 * NUM_ARM_JOINTS)
_ARM = slice(0, 2 * NUM_ARM_JOINTS)
_TWIST = slice(2 * NUM_ARM_JOINTS, 2 * NUM_ARM_JOINTS + 2)
_ANCHORED = 2 * NUM_ARM_JOINTS + 2
_RECOVERING = _ANCHORED + 1
_HELD = _RECOVERING + 1  # 1 after a tick that held the set-point (s = 0)
_HELD_STEP = slice(_HELD + 1, _HELD + 1 + NUM_ARM_JOINTS)  # that tick's step ...
_HELD_Q = slice(_HELD_STEP.stop, _HELD_STEP.stop + NUM_ROBOT_DOFS)  # ... and measured q
_NUM_COMMAND = _HELD_Q.stop
# The same layout as plain integers, for the kernel.
NUM_ARM_JOINTS_K = NUM_ARM_JOINTS
_ANCHORED_K, _RECOVERING_K, _HELD_K = _ANCHORED, _RECOVERING, _HELD
_HELD_STEP_K, _HELD_Q_K = _HELD_STEP.start, _HELD_Q.start
#: [rad] (or m for the fingers) a held command is re-checked once its step or the
#: measured q moved this much since the tick that held it (holding is always safe).
HOLD_RECHECK = 1e-4

# Entries of the guard kernel's parameter vector.
_P_DT, _P_RECOVERY, _P_GAIN, _P_DMIN, _P_MARGIN, _P_DINF = range(6)
# Outcomes of guard_tick_fast.
_TICK_SLOW, _TICK_FAULT, _TICK_HOLD, _TICK_PASS = range(4)


@kernel
def guard_tick_fast(arm, twist, x, old_command, old_status, command, status, joint_reach,
                     params, d_ref, q_ref, levers, q_a, mask, d_ref_b, q_ref_b, q_b, q_p, step,
                     shapes, n_ref, n_ref_b):
    """The guard's tick (:meth:`SelfCollisionGuard.step`) in the cases that need
    no distance query: a non-finite input, a hold that nothing changed, a
    command the Lipschitz bound proves safe (s = 1, nothing within the first
    query's range).  Writes ``command`` / ``status`` and returns the outcome,
    or returns ``_TICK_SLOW`` (nothing written but ``q_p`` / ``step``, the tick's
    set-point and step, for :func:`_guard_tick_finish`) when a query is needed.

    The same operations in the same order as the Python path (bit-identical).
    """
    na = NUM_ARM_JOINTS_K
    nq = x.shape[0] // 2
    finite = True
    for i in range(arm.shape[0]):
        finite = finite and math.isfinite(arm[i])
    for i in range(twist.shape[0]):
        finite = finite and math.isfinite(twist[i])
    for i in range(x.shape[0]):
        finite = finite and math.isfinite(x[i])
    if not finite:
        _copy(command, old_command)
        _copy(status, old_status)
        command[na:2 * na] = 0.0
        command[2 * na:2 * na + 2] = 0.0
        status[_S_FAULTS] += 1
        return _TICK_FAULT
    anchored = old_command[_ANCHORED_K] >= 0.5
    recovering = old_command[_RECOVERING_K] > 0.5
    for i in range(na):
        q_p[i] = old_command[i] if anchored else arm[i]
        target = arm[i]
        if recovering:
            reach = (abs(arm[na + i]) + params[_P_RECOVERY]) * params[_P_DT]
            target = q_p[i] + min(max(arm[i] - q_p[i], -reach), reach)
        step[i] = target - q_p[i]
    outcome = _TICK_SLOW
    s, d_s, threshold = 0.0, 0.0, 0.0
    if old_command[_HELD_K] > 0.5:
        same = True
        for i in range(na):
            same = same and abs(step[i] - old_command[_HELD_STEP_K + i]) < HOLD_RECHECK
        for i in range(3, nq):
            same = same and abs(x[i] - old_command[_HELD_Q_K + i]) < HOLD_RECHECK
        if same:
            outcome = _TICK_HOLD
            s, d_s, threshold = 0.0, old_status[_S_MIN_D], old_status[_S_THRESHOLD]
    if outcome == _TICK_SLOW:
        slack = 0.0
        for i in range(na):
            slack += abs(x[3 + i] - q_p[i]) * joint_reach[i]
        slack *= 2.0
        d_set = params[_P_DMIN] + params[_P_MARGIN]
        for i in range(nq):
            q_a[i] = x[i]
        gain = 1.0 * params[_P_GAIN]
        for i in range(na):
            q_a[3 + i] = q_p[i] + gain * step[i]
        if slack < params[_P_DINF]:
            # (b) cannot come below d_min if (a) keeps d_set + the slack.
            if _pairs_possibly_within(d_ref, q_ref, levers, q_a, d_set + slack
                                      + BOUND_TOLERANCE, mask, shapes, n_ref) > 0:
                return _TICK_SLOW
        else:
            # A tracking error too large for the slack: (a) and (b) each checked
            # to d_set, (b) by the measured path's own bounds.
            if _pairs_possibly_within(d_ref, q_ref, levers, q_a, d_set + BOUND_TOLERANCE,
                                      mask, shapes, n_ref) > 0:
                return _TICK_SLOW
            for i in range(nq):
                q_b[i] = x[i]
            for i in range(na):
                q_b[3 + i] = x[3 + i] + gain * step[i]
            if _pairs_possibly_within(d_ref_b, q_ref_b, levers, q_b, d_set + BOUND_TOLERANCE,
                                      mask, shapes, n_ref_b) > 0:
                return _TICK_SLOW
        outcome = _TICK_PASS
        s, d_s, threshold = 1.0, math.inf, params[_P_DMIN]
    _copy(command, old_command)
    _copy(status, old_status)
    _guard_tick_finish(arm, twist, x, command, status, q_p, step, s, d_s, threshold, False)
    return outcome


@kernel
def _guard_tick_finish(arm, twist, x, command, status, q_p, step, s, d_s, threshold,
                       record_hold):
    """The end of the guard's tick, after ``(s, d_s, threshold)`` is decided on the
    ``q_p`` / ``step`` of :func:`guard_tick_fast`, by the bound there or by
    :meth:`~SelfCollisionGuard.scale` (``record_hold``: a hold decided by a query
    records its step and q): writes ``command`` / ``status`` in place.  The same
    operations in the same order as :meth:`SelfCollisionGuard._tick` (bit-identical)."""
    na = NUM_ARM_JOINTS_K
    nq = x.shape[0] // 2
    if record_hold and s == 0.0:
        for i in range(na):
            command[_HELD_STEP_K + i] = step[i]
        for i in range(nq):
            command[_HELD_Q_K + i] = x[i]
    command[_ANCHORED_K] = 1.0
    command[_HELD_K] = 1.0 if s == 0.0 else 0.0
    moved = False
    for i in range(na):
        command[i] = q_p[i] + s * step[i]
        command[na + i] = s * arm[na + i]
        moved = moved or command[i] != arm[i]
    command[2 * na] = twist[0]
    command[2 * na + 1] = twist[1]
    command[_RECOVERING_K] = 1.0 if moved else 0.0
    status[_S_MIN_D] = d_s
    status[_S_SCALE] = s
    status[_S_SCALED] += 1.0 if s < 1.0 else 0.0
    status[_S_HELD] += 1.0 if s == 0.0 else 0.0
    status[_S_LOWEST] = d_s if d_s < status[_S_LOWEST] else status[_S_LOWEST]
    status[_S_THRESHOLD] = threshold


__all__ = ["HOLD_RECHECK", "NUM_GUARD_STATUS", "GuardStatus", "guard_tick_fast"]
