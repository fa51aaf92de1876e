"""Reactive P-controller: joint torques to arm, base and gripper commands.

Paper section 8: "a conventional proportional controller to command arm and base
... joint limits, velocity limits or acceleration limits were taken into
consideration".  Here the skin's generalized forces tau become velocity commands
that are integrated into a desired arm state; the station's drive (the plant's PD
or the real drive) tracks ``[q_d; v_d]``: a joint velocity command proportional
to tau tracked by a proportional position loop.

Arm, every tick whatever the input (``dt`` = control period, per joint):

1. ``v_des = K_arm * tau_arm``;
2. velocity limit ``|v| <= v_max``;
3. position limit: ``q_d`` stays in ``[q_min + margin, q_max - margin]`` by a
   braking bound on the speed toward each limit, exact in discrete time:
   ``v <= braking_speed(d) = -a dt + sqrt((a dt)^2 + 2 a d)`` solves
   ``v dt + v^2 / (2 a) = d`` (this tick's step plus a full stop at ``a_max``),
   and the set it defines is invariant: decelerating by ``a dt`` always stays
   feasible, so the limit is never reached;
4. acceleration limit ``|v - v_prev| <= a_max dt`` (applied last: it never breaks).
   ``q_d`` integrates ``v`` and is finally clamped to ``[q_min, q_max]``;
5. tracking bound: before each step ``q_d`` is pulled to within
   ``tracking_bound`` of the measured q, so no windup builds while the arm is
   blocked.  This pull (or a start inside the margin) can put ``q_d`` where it
   cannot stop before the margin; then it brakes as hard as ``a_max`` allows,
   and the clamp of step 4 keeps it within ``[q_min, q_max]`` in every case.

Base (non-holonomic, see :func:`base_twist_from_torque`): ``(v, omega)`` from the
base's generalized forces with their own speed and acceleration limits; only
``(v, omega)`` leave the controller.

Gripper: the requested gap (optional input) clamped to its range and rate-limited.

Faults: any non-finite input (tau, state, gripper request, enable) gives a zero
command at once -- ``q_d`` frozen at its last good value, ``v_d = 0``, base twist
0, gripper held -- and raises the fault flag on ``controller.status``; the
controller resumes from the frozen ``q_d`` (re-anchored to the measured q) as
soon as the inputs are finite again.  This stop deliberately ignores the
acceleration limit: with non-finite data there is no trustworthy state to
decelerate along.  Hold (``controller.enable`` < 0.5) is a *controlled* stop:
zero velocity demand through all the limits.
"""

# No ``from __future__ import annotations``: yaml_load_typed needs real field types.

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from drake_skin.jacobian_torque import PORT_JOINT_TORQUES, resolve_model_instance
from drake_skin.signals import (
    ARM_JOINTS,
    ARM_SLICE,
    BASE_SLICE,
    NUM_ARM_JOINTS,
    NUM_ROBOT_DOFS,
    PORT_ARM_DESIRED_STATE,
    PORT_AUTONOMY_VELOCITY,
    PORT_BASE_TWIST,
    PORT_CONTROLLER_STATUS,
    PORT_GRIPPER_COMMAND,
    PORT_ROBOT_STATE,
)

PORT_GRIPPER_REQUEST = "gripper.request"
PORT_CONTROLLER_ENABLE = "controller.enable"


class Status(IntEnum):
    """Entries of the ``controller.status`` output vector."""

    FAULT = 0  # 1 while the last tick saw a non-finite input, else 0
    FAULT_BITS = 1  # bitmask of that tick: see FaultBit
    HELD = 2  # 1 while controller.enable < 0.5 (controlled stop), else 0
    FAULT_TICKS = 3  # count of ticks with a fault
    ARM_VELOCITY_SATURATED = 4  # count of ticks where v_max clipped some joint
    ARM_POSITION_SATURATED = 5  # ... where the braking bound / position clamp acted
    ARM_ACCELERATION_SATURATED = 6  # ... where a_max clipped some joint
    ARM_TRACKING_SATURATED = 7  # ... where q_d was pulled toward the measured q
    BASE_VELOCITY_SATURATED = 8  # ... where |v| or |omega| was clipped
    BASE_ACCELERATION_SATURATED = 9  # ... where the base's acceleration limits acted
    GRIPPER_SATURATED = 10  # ... where the gap request was clamped or rate-limited


NUM_STATUS = len(Status)

# Plain ints for the per-tick code (IntEnum members index slowly).
_FAULT, _FAULT_BITS, _HELD, _FAULT_TICKS = (int(Status.FAULT), int(Status.FAULT_BITS),
                                            int(Status.HELD), int(Status.FAULT_TICKS))
_ARM_VEL, _ARM_POS, _ARM_ACC, _ARM_TRACK = (
    int(Status.ARM_VELOCITY_SATURATED), int(Status.ARM_POSITION_SATURATED),
    int(Status.ARM_ACCELERATION_SATURATED), int(Status.ARM_TRACKING_SATURATED))
_BASE_VEL, _BASE_ACC, _GRIP = (int(Status.BASE_VELOCITY_SATURATED),
                               int(Status.BASE_ACCELERATION_SATURATED),
                               int(Status.GRIPPER_SATURATED))


class FaultBit(IntEnum):
    """Bits of ``Status.FAULT_BITS``."""

    TORQUE = 1
    STATE = 2
    GRIPPER_REQUEST = 4
    ENABLE = 8


# --------------------------------------------------------------------------- config


@dataclass
class ControllerConfig:
    """Gains and limits of :class:`ReactiveController` (YAML-loadable).

    Per-joint arm entries are lists of one value (used for all 8 joints) or 8.
    Arm velocity / acceleration limits are the smaller of these and the plant's.
    """

    period: float = 1e-3  # [s] control period (zero-order hold)
    arm_gain: list[float] = field(default_factory=lambda: [0.2])  # [rad/s per N m]
    arm_v_max: list[float] = field(default_factory=lambda: [1.0])  # [rad/s]
    arm_a_max: list[float] = field(default_factory=lambda: [4.0])  # [rad/s^2]
    arm_limit_margin: float = 0.02  # [rad] q_d stays this far inside the joint limits
    arm_tracking_bound: float = 0.05  # [rad] max |q_d - q_measured|
    base_k_v: float = 0.05  # [m/s per N] forward speed per forward force
    base_k_omega: float = 0.2  # [rad/s per N m] turn rate per yaw moment
    base_k_lateral: float = 0.1  # [rad/s per N] turn rate per sideways force (0: off)
    base_v_max: float = 0.5  # [m/s]
    base_omega_max: float = 1.0  # [rad/s]
    base_a_max: float = 1.0  # [m/s^2]
    base_alpha_max: float = 2.0  # [rad/s^2]
    gripper_gap_min: float = 0.0  # [m]
    gripper_gap_max: float = 0.1  # [m] (the model's fingers travel 0..5 cm each)
    gripper_speed_max: float = 0.1  # [m/s]
    gripper_initial_gap: float = 0.06  # [m] commanded until a request arrives


@dataclass(frozen=True, eq=False)
class ArmLimits:
    """Per-joint arm limits (8,) each; position limits may be infinite."""

    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray

    def __post_init__(self):
        for name in ("q_min", "q_max", "v_max", "a_max"):
            value = np.asarray(getattr(self, name), float)
            if value.shape != (NUM_ARM_JOINTS,):
                raise ValueError(f"ArmLimits.{name}: expected {NUM_ARM_JOINTS} values, "
                                 f"got shape {value.shape}")
            object.__setattr__(self, name, value)
        if np.any(np.isnan(self.q_min) | np.isnan(self.q_max)) or np.any(
                self.q_min >= self.q_max):
            raise ValueError(f"ArmLimits: need q_min < q_max (got {self.q_min}, {self.q_max})")
        for name in ("v_max", "a_max"):
            value = getattr(self, name)
            if not np.all(np.isfinite(value) & (value > 0.0)):
                raise ValueError(f"ArmLimits.{name}: must be finite and > 0 (got {value})")


def _per_joint(values, name: str) -> np.ndarray:
    array = np.asarray(values, float).reshape(-1)
    if array.size not in (1, NUM_ARM_JOINTS):
        raise ValueError(f"ControllerConfig.{name}: need 1 or {NUM_ARM_JOINTS} values, "
                         f"got {array.size}")
    return np.broadcast_to(array, (NUM_ARM_JOINTS,)).copy()


def arm_limits_from_plant(plant: MultibodyPlant, config: ControllerConfig | None = None,
                          model_instance: ModelInstanceIndex | str | None = None) -> ArmLimits:
    """The arm joints' position limits from the plant; velocity and acceleration
    limits are the smaller of the plant's and the config's."""
    config = config or ControllerConfig()
    instance = resolve_model_instance(plant, model_instance)
    joints = [plant.GetJointByName(name, instance) for name in ARM_JOINTS]

    def limits(method) -> np.ndarray:
        return np.array([getattr(j, method)()[0] for j in joints], float)

    return ArmLimits(
        q_min=limits("position_lower_limits"), q_max=limits("position_upper_limits"),
        v_max=np.minimum(limits("velocity_upper_limits"),
                         _per_joint(config.arm_v_max, "arm_v_max")),
        a_max=np.minimum(limits("acceleration_upper_limits"),
                         _per_joint(config.arm_a_max, "arm_a_max")))


# --------------------------------------------------------------------------- math


def _clip(x, lo, hi):
    """``np.clip`` without its per-call overhead (this runs every tick)."""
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


#: [m] A sideways push whose yaw moment has at least this lever about the wheel axis
#: turns the base the way of the moment (see base_twist_from_torque).
LATERAL_LEVER_MIN = 0.05


def base_twist_from_torque(tau_base: np.ndarray, yaw: float, k_v: float, k_omega: float,
                           k_lateral: float) -> tuple[float, float]:
    """Unicycle twist ``(v, omega)`` from the base's generalized forces.

    ``tau_base = [tau_x, tau_y, tau_yaw]`` on the base_x / base_y (world axes) and
    base_yaw joints, ``yaw`` the measured heading.  The force splits into the
    forward component ``f = tau_x cos(yaw) + tau_y sin(yaw)`` and the sideways
    one ``s = -tau_x sin(yaw) + tau_y cos(yaw)`` (toward the base's left):

    - ``v = k_v * f``: the base drives along the push;
    - ``omega = k_omega * tau_yaw + k_lateral * |s| * d``.

    The sideways force is the part a differential drive cannot follow: a point
    of the base can only move sideways by turning about the wheel axis, and it
    moves away from the push when the base turns the way the push's yaw moment
    says, so ``d = sign(tau_yaw)`` whenever the push is clearly off the wheel
    axis (``|tau_yaw| > LATERAL_LEVER_MIN * |s|``: the front half of a side turns
    the front away, the rear half the rear).  Near the wheel axis no turn moves
    the pushed point away; there the base turns the end nearer the push
    direction toward it -- ``d = -1`` when the push points clearly backward
    (``f < -|s| / 2``), else ``d = +1``, signed like ``s`` -- and then drives off
    along the push once the turn gives it a forward part.  A nearly sideways
    push does not flip this choice tick by tick.
    """
    tau_x, tau_y, tau_yaw = (float(t) for t in tau_base[:3])  # Python floats: fast scalars
    c, s_yaw = math.cos(yaw), math.sin(yaw)
    forward = tau_x * c + tau_y * s_yaw
    sideways = -tau_x * s_yaw + tau_y * c
    if abs(tau_yaw) > LATERAL_LEVER_MIN * abs(sideways):
        turn = math.copysign(abs(sideways), tau_yaw)
    else:
        turn = -sideways if forward < -0.5 * abs(sideways) else sideways
    return float(k_v * forward), float(k_omega * tau_yaw + k_lateral * turn)


# --------------------------------------------------------------------------- system

# Layout of the command state (discrete group 0).
_QD = slice(0, NUM_ARM_JOINTS)
_VD = slice(NUM_ARM_JOINTS, 2 * NUM_ARM_JOINTS)
_ARM = slice(0, 2 * NUM_ARM_JOINTS)
_TWIST = slice(2 * NUM_ARM_JOINTS, 2 * NUM_ARM_JOINTS + 2)
_GAP = 2 * NUM_ARM_JOINTS + 2
_ANCHORED = _GAP + 1
_NUM_COMMAND = _ANCHORED + 1
_NO_AUTONOMY = np.zeros(NUM_ARM_JOINTS + 2)
_NO_AUTONOMY.setflags(write=False)


class ReactiveController(LeafSystem):
    """Proportional reactive controller with limits; outputs from state only.

    .. code-block:: text

                            ┌────────────────────┐
       robot.joint_torques ─┤                    ├─ arm.desired_state
      robot.state_measured ─┤                    ├─ base.twist_command
          gripper.request  ─┤ ReactiveController ├─ gripper.position_command
        controller.enable  ─┤                    ├─ controller.status
        autonomy.velocity  ─┤                    │
                            └────────────────────┘

    - ``robot.joint_torques`` (13): generalized forces over the robot's velocities.
    - ``robot.state_measured`` (26): ``[q; v]`` of the robot.
    - ``gripper.request`` (1, optional): desired finger gap [m]; unconnected:
      the gap stays at ``gripper_initial_gap``.
    - ``controller.enable`` (1, optional): < 0.5 holds (controlled stop);
      unconnected: enabled.
    - ``autonomy.velocity`` (10, optional): the autonomous motion of the current
      task phase, ``[q̇_arm (8); v; ω]``, added to the reactive command before
      all limits; unconnected: zero.
    - ``arm.desired_state`` (16): ``[q_d (8); v_d (8)]``.
    - ``base.twist_command`` (2): ``[v, omega]``.
    - ``gripper.position_command`` (1): finger gap [m].
    - ``controller.status`` (:data:`NUM_STATUS`): see :class:`Status`.

    State: discrete group 0 ``[q_d; v_d; v; omega; gap; anchored]`` and group 1
    the status, updated by a periodic discrete update every ``config.period``
    (a zero-order hold).  An initialization event anchors ``q_d`` to the measured
    q; a context that skipped it is anchored on its first tick.
    """

    def __init__(self, limits: ArmLimits | MultibodyPlant,
                 config: ControllerConfig | None = None, *,
                 model_instance: ModelInstanceIndex | str | None = None):
        super().__init__()
        self.config = config = config or ControllerConfig()
        if isinstance(limits, MultibodyPlant):
            limits = arm_limits_from_plant(limits, config, model_instance)
        self.limits = limits
        self._dt = dt = float(config.period)
        if not (np.isfinite(dt) and dt > 0.0):
            raise ValueError(f"ControllerConfig.period must be > 0 (got {config.period})")
        self._gain = _per_joint(config.arm_gain, "arm_gain")
        self._margin = float(config.arm_limit_margin)
        half_range = 0.5 * np.min(limits.q_max - limits.q_min)
        if not 0.0 <= self._margin < half_range:
            raise ValueError(f"ControllerConfig.arm_limit_margin must be in [0, {half_range}) "
                             f"(half the smallest joint range), got {self._margin}")
        self._bound = float(config.arm_tracking_bound)
        for name in ("arm_tracking_bound", "base_v_max", "base_omega_max", "base_a_max",
                     "base_alpha_max", "gripper_speed_max"):
            if not getattr(config, name) > 0.0:
                raise ValueError(f"ControllerConfig.{name} must be > 0 "
                                 f"(got {getattr(config, name)})")
        if not config.gripper_gap_min <= config.gripper_gap_max:
            raise ValueError("ControllerConfig: need gripper_gap_min <= gripper_gap_max")

        initial = np.zeros(_NUM_COMMAND)
        initial[_QD] = _clip(0.0, limits.q_min + self._margin, limits.q_max - self._margin)
        initial[_GAP] = self._initial_gap()

        self.joint_torques_input = self.DeclareVectorInputPort(PORT_JOINT_TORQUES,
                                                               NUM_ROBOT_DOFS)
        self.state_input = self.DeclareVectorInputPort(PORT_ROBOT_STATE, 2 * NUM_ROBOT_DOFS)
        self.gripper_request_input = self.DeclareVectorInputPort(PORT_GRIPPER_REQUEST, 1)
        self.enable_input = self.DeclareVectorInputPort(PORT_CONTROLLER_ENABLE, 1)
        self.autonomy_input = self.DeclareVectorInputPort(PORT_AUTONOMY_VELOCITY,
                                                          NUM_ARM_JOINTS + 2)
        self._command_index = self.DeclareDiscreteState(initial)
        self._status_index = self.DeclareDiscreteState(NUM_STATUS)
        command_ticket = {self.discrete_state_ticket(self._command_index)}
        self.arm_desired_state_output = self.DeclareVectorOutputPort(
            PORT_ARM_DESIRED_STATE, 2 * NUM_ARM_JOINTS, self._calc_arm_desired_state,
            prerequisites_of_calc=command_ticket)
        self.base_twist_output = self.DeclareVectorOutputPort(
            PORT_BASE_TWIST, 2, self._calc_base_twist, prerequisites_of_calc=command_ticket)
        self.gripper_command_output = self.DeclareVectorOutputPort(
            PORT_GRIPPER_COMMAND, 1, self._calc_gripper_command,
            prerequisites_of_calc=command_ticket)
        self.status_output = self.DeclareStateOutputPort(PORT_CONTROLLER_STATUS,
                                                         self._status_index)
        self.DeclareInitializationDiscreteUpdateEvent(self._on_initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(dt, 0.0, self._on_tick)

    def _initial_gap(self) -> float:
        c = self.config
        return float(_clip(c.gripper_initial_gap, c.gripper_gap_min, c.gripper_gap_max))

    # -- outputs (from state only)

    def _calc_arm_desired_state(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._command_index).value()[_ARM])

    def _calc_base_twist(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._command_index).value()[_TWIST])

    def _calc_gripper_command(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, context.get_discrete_state(self._command_index).value()[_GAP])

    # -- events

    def _on_initialize(self, context: Context, discrete_state: DiscreteValues) -> None:
        x = np.asarray(self.state_input.Eval(context))
        command = discrete_state.get_mutable_vector(self._command_index)
        if np.all(np.isfinite(x)):
            values = np.zeros(_NUM_COMMAND)
            values[_QD] = _clip(x[ARM_SLICE], self.limits.q_min, self.limits.q_max)
            values[_GAP] = self._initial_gap()
            values[_ANCHORED] = 1.0
            command.SetFromVector(values)

    def _read_optional(self, port, context: Context, default: float) -> float:
        return float(port.Eval(context)[0]) if port.HasValue(context) else default

    def _fault_bits(self, tau: np.ndarray, x: np.ndarray, request: float, enable: float,
                    auto: np.ndarray) -> int:
        """The :class:`FaultBit` set of this tick's inputs (0: all finite)."""
        if (math.isfinite(request) and math.isfinite(enable) and _all_finite(tau)
                and _all_finite(x) and _all_finite(auto)):
            return 0  # the common case
        return ((FaultBit.TORQUE if not np.isfinite(tau).all() else 0)
                | (FaultBit.STATE if not np.isfinite(x).all() else 0)
                | (FaultBit.GRIPPER_REQUEST if not np.isfinite(request) else 0)
                | (FaultBit.ENABLE if not np.isfinite(enable) else 0)
                | (FaultBit.TORQUE if not np.isfinite(auto).all() else 0))

    def _on_tick(self, context: Context, discrete_state: DiscreteValues) -> None:
        c, limits, dt = self.config, self.limits, self._dt
        command = context.get_discrete_state(self._command_index).value().copy()
        status = context.get_discrete_state(self._status_index).value().tolist()
        tau = np.asarray(self.joint_torques_input.Eval(context))
        x = np.asarray(self.state_input.Eval(context))
        gap_now, twist_now = float(command[_GAP]), command[_TWIST].tolist()
        request = self._read_optional(self.gripper_request_input, context, gap_now)
        enable = self._read_optional(self.enable_input, context, 1.0)
        auto = (np.asarray(self.autonomy_input.Eval(context))
                if self.autonomy_input.HasValue(context) else _NO_AUTONOMY)

        bits = self._fault_bits(tau, x, request, enable, auto)
        status[_FAULT_BITS] = float(bits)
        status[_FAULT] = float(bits != 0)
        if bits:
            # Zero command at once: q_d frozen, velocities and twist zero, gap held.
            command[_VD] = 0.0
            command[_TWIST] = 0.0
            status[_FAULT_TICKS] += 1
            self._store(discrete_state, command, status)
            return

        held = enable < 0.5
        status[_HELD] = float(held)
        q_meas = x[ARM_SLICE]
        if command[_ANCHORED] < 0.5:
            command[_QD] = _clip(q_meas, limits.q_min, limits.q_max)
            command[_VD] = 0.0
            command[_ANCHORED] = 1.0

        # Arm.
        q_d, tracking = reanchor(command[_QD], q_meas, self._bound, limits)
        v_des = (np.zeros(NUM_ARM_JOINTS) if held
                 else self._gain * tau[ARM_SLICE] + auto[:NUM_ARM_JOINTS])
        v, q_next, (vel_sat, pos_sat, acc_sat) = arm_velocity_step(
            v_des, command[_VD], q_d, limits, self._margin, dt)
        command[_QD], command[_VD] = q_next, v
        status[_ARM_VEL] += vel_sat
        status[_ARM_POS] += pos_sat
        status[_ARM_ACC] += acc_sat
        status[_ARM_TRACK] += tracking

        # Base.
        v_des_b, w_des = (0.0, 0.0) if held else base_twist_from_torque(
            tau[BASE_SLICE], float(x[BASE_SLICE.start + 2]), c.base_k_v, c.base_k_omega,
            c.base_k_lateral)
        if not held:
            v_des_b = v_des_b + float(auto[NUM_ARM_JOINTS])
            w_des = w_des + float(auto[NUM_ARM_JOINTS + 1])
        v_b, v_sat, v_acc = rate_limit(v_des_b, twist_now[0], c.base_v_max, c.base_a_max, dt)
        w_b, w_sat, w_acc = rate_limit(w_des, twist_now[1], c.base_omega_max,
                                       c.base_alpha_max, dt)
        command[_TWIST.start], command[_TWIST.start + 1] = v_b, w_b
        status[_BASE_VEL] += v_sat or w_sat
        status[_BASE_ACC] += v_acc or w_acc

        # Gripper: held at its current gap while the controller holds.
        target = gap_now if held else request
        gap, range_sat, rate_sat = self._gripper_step(target, gap_now)
        command[_GAP] = gap
        status[_GRIP] += range_sat or rate_sat
        self._store(discrete_state, command, status)

    def _gripper_step(self, target: float, gap: float) -> tuple[float, bool, bool]:
        c = self.config
        clamped = min(max(target, c.gripper_gap_min), c.gripper_gap_max)
        step = c.gripper_speed_max * self._dt
        new = min(max(clamped, gap - step), gap + step)
        return new, clamped != target, new != clamped

    def _store(self, discrete_state: DiscreteValues, command: np.ndarray,
               status: np.ndarray) -> None:
        discrete_state.get_mutable_vector(self._command_index).SetFromVector(command)
        discrete_state.get_mutable_vector(self._status_index).SetFromVector(status)


__all__ = [
    "NUM_STATUS", "PORT_CONTROLLER_ENABLE", "PORT_CONTROLLER_STATUS", "PORT_GRIPPER_REQUEST",
    "ArmLimits", "ControllerConfig", "FaultBit", "ReactiveController", "Status",
    "arm_limits_from_plant", "arm_velocity_step", "base_twist_from_torque", "braking_speed",
    "rate_limit", "reanchor",
]
