"""The reactive P-controller's tick in numpy: the oracle of its compiled kernel.

:func:`reference_tick` is :class:`~drake_skin.controller.p_controller.ReactiveController`'s
periodic update built from the pure functions below (the math of the
controller's module docstring, vectorised in numpy); the tests check the
functions' properties and that the stage's kernel
(:func:`~drake_skin.controller.p_controller.controller_tick_kernel`) gives the
same state bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from drake_skin.controller.p_controller import (
    LATERAL_LEVER_MIN,
    ArmLimits,
    FaultBit,
    ReactiveController,
    Status,
)
from drake_skin.signals import ARM_SLICE, BASE_SLICE, NUM_ARM_JOINTS


def _clip(x, lo, hi):
    return np.minimum(np.maximum(x, lo), hi)


def _all_finite(x: np.ndarray) -> bool:
    return np.count_nonzero(np.isfinite(x)) == x.size


def braking_speed(distance: np.ndarray, a_max: np.ndarray, dt: float) -> np.ndarray:
    """Largest speed toward a limit ``distance`` away that can still stop before it.

    Solves ``v dt + v^2 / (2 a) = max(distance, 0)`` (this tick's step at v, then
    deceleration at ``a_max`` in steps of ``dt``, whose distance is at most
    ``v^2 / (2 a)``).  Infinite distance gives an infinite bound.
    """
    ad = a_max * dt
    return np.sqrt(ad * ad + 2.0 * a_max * np.maximum(distance, 0.0)) - ad


def reanchor(q_d: np.ndarray, q_measured: np.ndarray, bound: float,
             limits: ArmLimits) -> tuple[np.ndarray, bool]:
    """Pull ``q_d`` to within ``bound`` of the measured q (and into the limits).

    Returns the new ``q_d`` and whether it moved.
    """
    q_new = _clip(q_measured + _clip(q_d - q_measured, -bound, bound),
                  limits.q_min, limits.q_max)
    return q_new, np.count_nonzero(q_new != q_d) > 0


def arm_velocity_step(v_des: np.ndarray, v_prev: np.ndarray, q_d: np.ndarray,
                      limits: ArmLimits, margin: float, dt: float
                      ) -> tuple[np.ndarray, np.ndarray, tuple[bool, bool, bool]]:
    """One tick of the arm's limited velocity command.

    Returns ``(v, q_d_next, (velocity_saturated, position_saturated,
    acceleration_saturated))``.  Order: velocity limit, braking bound toward
    ``[q_min + margin, q_max - margin]``, acceleration limit, integrate, clamp to
    ``[q_min, q_max]``.  With ``|v_prev| <= v_max`` the result has
    ``|v| <= v_max`` and ``|v - v_prev| <= a_max dt`` always; when the state is
    feasible (it can stop before the margin) the braking bound is met too.
    """
    v1 = _clip(v_des, -limits.v_max, limits.v_max)
    # The braking bounds toward both limits in one call (rows: up, down).
    distance = np.empty((2,) + np.shape(q_d))
    np.subtract(limits.q_max - margin, q_d, out=distance[0])
    np.subtract(q_d, limits.q_min + margin, out=distance[1])
    up, down = braking_speed(distance, limits.a_max, dt)
    v2 = _clip(v1, -down, up)
    step = limits.a_max * dt
    v = _clip(v2, v_prev - step, v_prev + step)
    q_free = q_d + v * dt
    q_next = _clip(q_free, limits.q_min, limits.q_max)
    flags = (np.count_nonzero(v1 != v_des) > 0,
             np.count_nonzero((v2 != v1) | (q_next != q_free)) > 0,
             np.count_nonzero(v != v2) > 0)
    return v, q_next, flags


def rate_limit(x_des: float, x_prev: float, x_max: float, rate_max: float,
               dt: float) -> tuple[float, bool, bool]:
    """``x`` with ``|x| <= x_max`` and ``|x - x_prev| <= rate_max dt``; and the two
    saturation flags (value, rate)."""
    x1 = min(max(x_des, -x_max), x_max)
    step = rate_max * dt
    x = min(max(x1, x_prev - step), x_prev + step)
    return x, x1 != x_des, x != x1


def base_twist_from_torque(tau_base: np.ndarray, yaw: float, k_v: float, k_omega: float,
                           k_lateral: float) -> tuple[float, float]:
    """Unicycle twist ``(v, omega)`` from the base's generalized forces
    ``[tau_x, tau_y, tau_yaw]`` at heading ``yaw`` (the rule of
    :mod:`drake_skin.controller.p_controller`'s docstring)."""
    tau_x, tau_y, tau_yaw = (float(t) for t in tau_base[:3])  # Python floats: fast scalars
    c, s_yaw = math.cos(yaw), math.sin(yaw)
    forward = tau_x * c + tau_y * s_yaw
    sideways = -tau_x * s_yaw + tau_y * c
    if abs(tau_yaw) > LATERAL_LEVER_MIN * abs(sideways):
        turn = math.copysign(abs(sideways), tau_yaw)
    else:
        turn = -sideways if forward < -0.5 * abs(sideways) else sideways
    return float(k_v * forward), float(k_omega * tau_yaw + k_lateral * turn)


def _fault_bits(tau: np.ndarray, x: np.ndarray, request: float, enable: float,
                auto: np.ndarray) -> int:
    """The :class:`FaultBit` set of this tick's inputs (0: all finite)."""
    if (math.isfinite(request) and math.isfinite(enable) and _all_finite(tau)
            and _all_finite(x) and _all_finite(auto)):
        return 0
    return ((FaultBit.TORQUE if not np.isfinite(tau).all() else 0)
            | (FaultBit.STATE if not np.isfinite(x).all() else 0)
            | (FaultBit.GRIPPER_REQUEST if not np.isfinite(request) else 0)
            | (FaultBit.ENABLE if not np.isfinite(enable) else 0)
            | (FaultBit.TORQUE if not np.isfinite(auto).all() else 0))


def _gripper_step(controller: ReactiveController, target: float,
                  gap: float) -> tuple[float, bool, bool]:
    c = controller.config
    clamped = min(max(target, c.gripper_gap_min), c.gripper_gap_max)
    step = c.gripper_speed_max * controller._dt
    new = min(max(clamped, gap - step), gap + step)
    return new, clamped != target, new != clamped


def reference_tick(controller: ReactiveController, state: Mapping[str, np.ndarray],
                   tau: np.ndarray, x: np.ndarray, request: np.ndarray | None = None,
                   enable: np.ndarray | None = None,
                   auto: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The controller's periodic update in numpy: its new state variables
    (``arm``, ``status``, ``twist``, ``gap``, ``anchored``) from the ``state``
    before the tick and the inputs (``request`` / ``enable`` / ``auto``: the
    optional inputs' values, None when unconnected)."""
    c, limits, dt = controller.config, controller.limits, controller._dt
    n = NUM_ARM_JOINTS
    arm = np.array(state["arm"], float)
    status = np.asarray(state["status"], float).tolist()
    twist = np.array(state["twist"], float)
    gap_now, anchored = float(state["gap"][0]), float(state["anchored"][0])
    twist_now = twist.tolist()
    tau, x = np.asarray(tau, float), np.asarray(x, float)
    request = gap_now if request is None else float(request[0])
    enable = 1.0 if enable is None else float(enable[0])
    auto = np.zeros(n + 2) if auto is None else np.asarray(auto, float)

    def result(gap: float) -> dict[str, np.ndarray]:
        return {"arm": arm, "status": np.asarray(status, float), "twist": twist,
                "gap": np.array([gap]), "anchored": np.array([anchored])}

    bits = _fault_bits(tau, x, request, enable, auto)
    status[Status.FAULT_BITS] = float(bits)
    status[Status.FAULT] = float(bits != 0)
    if bits:
        # Zero command at once: q_d frozen, velocities and twist zero, gap held.
        arm[n:] = 0.0
        twist[:] = 0.0
        status[Status.FAULT_TICKS] += 1
        return result(gap_now)

    held = enable < 0.5
    status[Status.HELD] = float(held)
    q_meas = x[ARM_SLICE]
    if anchored < 0.5:
        arm[:n] = _clip(q_meas, limits.q_min, limits.q_max)
        arm[n:] = 0.0
        anchored = 1.0

    # Arm.
    q_d, tracking = reanchor(arm[:n], q_meas, controller._bound, limits)
    v_des = (np.zeros(n) if held
             else controller._gain * tau[ARM_SLICE] + auto[:n])
    v, q_next, (vel_sat, pos_sat, acc_sat) = arm_velocity_step(
        v_des, arm[n:], q_d, limits, controller._margin, dt)
    arm[:n], arm[n:] = q_next, v
    status[Status.ARM_VELOCITY_SATURATED] += vel_sat
    status[Status.ARM_POSITION_SATURATED] += pos_sat
    status[Status.ARM_ACCELERATION_SATURATED] += acc_sat
    status[Status.ARM_TRACKING_SATURATED] += tracking

    # Base.
    v_des_b, w_des = (0.0, 0.0) if held else base_twist_from_torque(
        tau[BASE_SLICE], float(x[BASE_SLICE.start + 2]), c.base_k_v, c.base_k_omega,
        c.base_k_lateral)
    if not held:
        v_des_b = v_des_b + float(auto[n])
        w_des = w_des + float(auto[n + 1])
    v_b, v_sat, v_acc = rate_limit(v_des_b, twist_now[0], c.base_v_max, c.base_a_max, dt)
    w_b, w_sat, w_acc = rate_limit(w_des, twist_now[1], c.base_omega_max,
                                   c.base_alpha_max, dt)
    twist[0], twist[1] = v_b, w_b
    status[Status.BASE_VELOCITY_SATURATED] += v_sat or w_sat
    status[Status.BASE_ACCELERATION_SATURATED] += v_acc or w_acc

    # Gripper: held at its current gap while the controller holds.
    target = gap_now if held else request
    gap, range_sat, rate_sat = _gripper_step(controller, target, gap_now)
    status[Status.GRIPPER_SATURATED] += range_sat or rate_sat
    return result(gap)


__all__ = ["arm_velocity_step", "base_twist_from_torque", "braking_speed", "rate_limit",
           "reanchor", "reference_tick"]
