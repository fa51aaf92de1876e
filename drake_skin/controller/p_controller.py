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

Base (non-holonomic): a unicycle twist ``(v, omega)`` from the base's
generalized forces ``[tau_x, tau_y, tau_yaw]`` (the base_x / base_y joints
along the world axes, base_yaw) at the measured heading ``yaw``, with its own
speed and acceleration limits; only ``(v, omega)`` leave the controller.  The
force splits into the forward component ``f = tau_x cos(yaw) + tau_y
sin(yaw)`` and the sideways one ``s = -tau_x sin(yaw) + tau_y cos(yaw)``
(toward the base's left):

- ``v = k_v * f``: the base drives along the push;
- ``omega = k_omega * tau_yaw + k_lateral * |s| * d``.

The sideways force is the part a differential drive cannot follow: a point of
the base can only move sideways by turning about the wheel axis, and it moves
away from the push when the base turns the way the push's yaw moment says, so
``d = sign(tau_yaw)`` whenever the push is clearly off the wheel axis
(``|tau_yaw| > LATERAL_LEVER_MIN * |s|``: the front half of a side turns the
front away, the rear half the rear).  Near the wheel axis no turn moves the
pushed point away; there the base turns the end nearer the push direction
toward it -- ``d = -1`` when the push points clearly backward (``f < -|s| /
2``), else ``d = +1``, signed like ``s`` -- and then drives off along the push
once the turn gives it a forward part.  A nearly sideways push does not flip
this choice tick by tick.

Gripper: the requested gap (optional input) clamped to its range and rate-limited.

Faults: any non-finite input (tau, state, gripper request, enable) gives a zero
command at once -- ``q_d`` frozen at its last good value, ``v_d = 0``, base twist
0, gripper held -- and raises the fault flag on ``controller.status``; the
controller resumes from the frozen ``q_d`` (re-anchored to the measured q) as
soon as the inputs are finite again.  This stop deliberately ignores the
acceleration limit: with non-finite data there is no trustworthy state to
decelerate along.  Hold (``controller.enable`` < 0.5) is a *controlled* stop:
zero velocity demand through all the limits.

The tick is one compiled kernel (:func:`controller_tick_kernel`).
"""

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from drake_skin.controller.config import ControllerConfig, validate_controller_config
from drake_skin.controller.jacobian_torque import resolve_model_instance
from drake_skin.controller.stage import Input, Output, Stage, Var
from drake_skin.errors import ConfigError
from drake_skin.jit import kernel
from drake_skin.signals import (
    ARM_JOINTS,
    ARM_SLICE,
    BASE_SLICE,
    NUM_ARM_JOINTS,
    NUM_ROBOT_DOFS,
    PORT_ARM_DESIRED_STATE,
    PORT_AUTONOMY_VELOCITY,
    PORT_BASE_TWIST,
    PORT_CONTROLLER_ENABLE,
    PORT_CONTROLLER_STATUS,
    PORT_GRIPPER_COMMAND,
    PORT_GRIPPER_REQUEST,
    PORT_JOINT_TORQUES,
    PORT_ROBOT_STATE,
)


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

# The status entries as plain ints: the kernels index with these (numba reads
# module-level ints as compile-time constants; IntEnum members index slowly).
_FAULT = int(Status.FAULT)
_FAULT_BITS = int(Status.FAULT_BITS)
_HELD = int(Status.HELD)
_FAULT_TICKS = int(Status.FAULT_TICKS)
_ARM_VEL = int(Status.ARM_VELOCITY_SATURATED)
_ARM_POS = int(Status.ARM_POSITION_SATURATED)
_ARM_ACC = int(Status.ARM_ACCELERATION_SATURATED)
_ARM_TRACK = int(Status.ARM_TRACKING_SATURATED)
_BASE_VEL = int(Status.BASE_VELOCITY_SATURATED)
_BASE_ACC = int(Status.BASE_ACCELERATION_SATURATED)
_GRIP = int(Status.GRIPPER_SATURATED)


class FaultBit(IntEnum):
    """Bits of ``Status.FAULT_BITS``."""

    TORQUE = 1
    STATE = 2
    GRIPPER_REQUEST = 4
    ENABLE = 8


# The fault bits as plain ints, for the kernel.
_BIT_TORQUE = int(FaultBit.TORQUE)
_BIT_STATE = int(FaultBit.STATE)
_BIT_GRIPPER_REQUEST = int(FaultBit.GRIPPER_REQUEST)
_BIT_ENABLE = int(FaultBit.ENABLE)
# Where the kernel reads the base and the arm in tau and in x = [q; v].
_BASE_X, _BASE_Y, _BASE_YAW = BASE_SLICE.start, BASE_SLICE.start + 1, BASE_SLICE.start + 2
_ARM_START = ARM_SLICE.start


# --------------------------------------------------------------------------- config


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


def per_joint(values) -> np.ndarray:
    """One value per arm joint from a validated list of 1 or NUM_ARM_JOINTS values."""
    array = np.asarray(values, float).reshape(-1)
    return np.broadcast_to(array, (NUM_ARM_JOINTS,)).copy()


def arm_limits_from_plant(plant: MultibodyPlant, config: ControllerConfig | None = None,
                          model_instance: ModelInstanceIndex | str | None = None) -> ArmLimits:
    """The arm joints' position limits from the plant; velocity and acceleration
    limits are the smaller of the plant's and the config's."""
    config = config or ControllerConfig()
    validate_controller_config(config)
    instance = resolve_model_instance(plant, model_instance)
    joints = [plant.GetJointByName(name, instance) for name in ARM_JOINTS]

    def limits(method) -> np.ndarray:
        return np.array([getattr(j, method)()[0] for j in joints], float)

    return ArmLimits(
        q_min=limits("position_lower_limits"), q_max=limits("position_upper_limits"),
        v_max=np.minimum(limits("velocity_upper_limits"),
                         per_joint(config.arm_v_max)),
        a_max=np.minimum(limits("acceleration_upper_limits"),
                         per_joint(config.arm_a_max)))


# --------------------------------------------------------------------------- kernels


def _clip(x, lo, hi):
    """``np.clip`` without its per-call overhead."""
    return np.minimum(np.maximum(x, lo), hi)


#: [m] A sideways push whose yaw moment has at least this lever about the wheel axis
#: turns the base the way of the moment (see the module docstring).
LATERAL_LEVER_MIN = 0.05

# The per-tick math, compiled and allocation-free.  The helpers reproduce numpy's
# (NaN-propagating) and Python's (first-argument) min / max exactly.


@kernel
def _np_max(a, b):
    return a if (a >= b or a != a) else b


@kernel
def _np_min(a, b):
    return a if (a <= b or a != a) else b


@kernel
def _py_max(a, b):
    return b if b > a else a


@kernel
def _py_min(a, b):
    return b if b < a else a


@kernel
def _np_clip(x, lo, hi):
    return _np_min(_np_max(x, lo), hi)


#: Bits of the flags :func:`arm_velocity_step_kernel` returns.
ARM_VELOCITY_BIT, ARM_POSITION_BIT, ARM_ACCELERATION_BIT = 1, 2, 4


@kernel
def arm_velocity_step_kernel(v_des, v_prev, q_d, q_min, q_max, v_max, a_max, margin, dt,
                             v_out, q_out):
    """One tick of the arm's limited velocity command, into ``v_out`` / ``q_out``
    (which may alias ``v_prev`` / ``q_d``).

    Order: velocity limit, braking bound toward ``[q_min + margin, q_max -
    margin]``, acceleration limit, integrate, clamp to ``[q_min, q_max]``.
    With ``|v_prev| <= v_max`` the result has ``|v| <= v_max`` and ``|v -
    v_prev| <= a_max dt`` always; when the state is feasible (it can stop
    before the margin) the braking bound is met too.  Returns the saturation
    flags as bits: :data:`ARM_VELOCITY_BIT` (v_max clipped a joint),
    :data:`ARM_POSITION_BIT` (the braking bound or the clamp acted),
    :data:`ARM_ACCELERATION_BIT` (a_max clipped a joint).
    """
    flags = 0
    for i in range(v_des.shape[0]):
        a = a_max[i]
        ad = a * dt
        q = q_d[i]
        v_p = v_prev[i]
        up = np.sqrt(ad * ad + 2.0 * a * _np_max((q_max[i] - margin) - q, 0.0)) - ad
        down = np.sqrt(ad * ad + 2.0 * a * _np_max(q - (q_min[i] + margin), 0.0)) - ad
        v1 = _np_clip(v_des[i], -v_max[i], v_max[i])
        v2 = _np_clip(v1, -down, up)
        step = a * dt
        v = _np_clip(v2, v_p - step, v_p + step)
        q_free = q + v * dt
        q_next = _np_clip(q_free, q_min[i], q_max[i])
        if v1 != v_des[i]:
            flags |= ARM_VELOCITY_BIT
        if v2 != v1 or q_next != q_free:
            flags |= ARM_POSITION_BIT
        if v != v2:
            flags |= ARM_ACCELERATION_BIT
        v_out[i] = v
        q_out[i] = q_next
    return flags


@kernel
def _rate_limit(x_des, x_prev, x_max, rate_max, dt):
    """``x`` with ``|x| <= x_max`` and ``|x - x_prev| <= rate_max dt``; and the two
    saturation flags (value, rate)."""
    x1 = _py_min(_py_max(x_des, -x_max), x_max)
    step = rate_max * dt
    x = _py_min(_py_max(x1, x_prev - step), x_prev + step)
    return x, x1 != x_des, x != x1


# Entries of the parameter vector of controller_tick_kernel.
_P_DT, _P_MARGIN, _P_BOUND, _P_K_V, _P_K_OMEGA, _P_K_LATERAL, _P_V_MAX, _P_OMEGA_MAX, \
    _P_A_MAX, _P_ALPHA_MAX, _P_GAP_MIN, _P_GAP_MAX, _P_GAP_SPEED, _P_LEVER = range(14)
# Rows of the per-joint array of controller_tick_kernel.
_J_GAIN, _J_Q_MIN, _J_Q_MAX, _J_V_MAX, _J_A_MAX = range(5)


@kernel
def controller_tick_kernel(arm, status, twist, gap, anchored, tau, x, request, has_request,
                           enable, auto, joints, params):
    """One periodic update of :class:`ReactiveController`, in place on its state
    variables ``arm = [q_d; v_d]``, ``status``, ``twist = [v; omega]``, ``gap`` (1,)
    and ``anchored`` (1,), from this tick's inputs.

    ``request`` is the gripper request (ignored unless ``has_request``), ``enable``
    the enable value (1.0 when unconnected), ``auto`` the autonomy velocity (zeros
    when unconnected); ``joints`` (5, 8) the rows ``[gain, q_min, q_max, v_max,
    a_max]``, ``params`` the scalars in the ``_P_*`` order.
    """
    na = joints.shape[1]
    gap_now = gap[0]
    if not has_request:
        request = gap_now
    # Faults: any non-finite input.
    bits = 0
    for i in range(tau.shape[0]):
        if not np.isfinite(tau[i]):
            bits |= _BIT_TORQUE
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            bits |= _BIT_STATE
    if not np.isfinite(request):
        bits |= _BIT_GRIPPER_REQUEST
    if not np.isfinite(enable):
        bits |= _BIT_ENABLE
    for i in range(auto.shape[0]):
        if not np.isfinite(auto[i]):
            bits |= _BIT_TORQUE
    status[_FAULT_BITS] = float(bits)
    status[_FAULT] = 1.0 if bits != 0 else 0.0
    if bits != 0:  # zero command at once: q_d frozen, velocities and twist zero, gap held
        arm[na:] = 0.0
        twist[:] = 0.0
        status[_FAULT_TICKS] += 1.0
        return
    dt = params[_P_DT]
    held = enable < 0.5
    status[_HELD] = 1.0 if held else 0.0
    q_d = arm[:na]
    v_d = arm[na:]
    q_min, q_max = joints[_J_Q_MIN], joints[_J_Q_MAX]
    if anchored[0] < 0.5:  # not anchored yet (no initialization event)
        for i in range(na):
            q_d[i] = _np_clip(x[_ARM_START + i], q_min[i], q_max[i])
            v_d[i] = 0.0
        anchored[0] = 1.0
    # Arm: q_d pulled to within the tracking bound of the measured q, then the
    # limited velocity step.
    bound = params[_P_BOUND]
    tracking = False
    v_des = np.empty(na)
    for i in range(na):
        q_meas = x[_ARM_START + i]
        q_new = _np_clip(q_meas + _np_clip(q_d[i] - q_meas, -bound, bound), q_min[i], q_max[i])
        if q_new != q_d[i]:
            tracking = True
        q_d[i] = q_new
        v_des[i] = 0.0 if held else joints[_J_GAIN, i] * tau[_ARM_START + i] + auto[i]
    flags = arm_velocity_step_kernel(v_des, v_d, q_d, q_min, q_max, joints[_J_V_MAX],
                                     joints[_J_A_MAX], params[_P_MARGIN], dt, v_d, q_d)
    status[_ARM_VEL] += 1.0 if flags & ARM_VELOCITY_BIT else 0.0
    status[_ARM_POS] += 1.0 if flags & ARM_POSITION_BIT else 0.0
    status[_ARM_ACC] += 1.0 if flags & ARM_ACCELERATION_BIT else 0.0
    status[_ARM_TRACK] += 1.0 if tracking else 0.0
    # Base: the unicycle twist of the module docstring.
    v_des_b, w_des = 0.0, 0.0
    if not held:
        tau_x, tau_y, tau_yaw = tau[_BASE_X], tau[_BASE_Y], tau[_BASE_YAW]
        yaw = x[_BASE_YAW]
        c, s_yaw = np.cos(yaw), np.sin(yaw)
        forward = tau_x * c + tau_y * s_yaw
        sideways = -tau_x * s_yaw + tau_y * c
        if abs(tau_yaw) > params[_P_LEVER] * abs(sideways):
            turn = np.copysign(abs(sideways), tau_yaw)
        else:
            turn = -sideways if forward < -0.5 * abs(sideways) else sideways
        v_des_b = params[_P_K_V] * forward + auto[na]
        w_des = (params[_P_K_OMEGA] * tau_yaw + params[_P_K_LATERAL] * turn) + auto[na + 1]
    v_b, v_sat, v_acc = _rate_limit(v_des_b, twist[0], params[_P_V_MAX], params[_P_A_MAX], dt)
    w_b, w_sat, w_acc = _rate_limit(w_des, twist[1], params[_P_OMEGA_MAX],
                                    params[_P_ALPHA_MAX], dt)
    twist[0], twist[1] = v_b, w_b
    status[_BASE_VEL] += 1.0 if (v_sat or w_sat) else 0.0
    status[_BASE_ACC] += 1.0 if (v_acc or w_acc) else 0.0
    # Gripper: held at its current gap while the controller holds.
    target = gap_now if held else request
    clamped = _py_min(_py_max(target, params[_P_GAP_MIN]), params[_P_GAP_MAX])
    step = params[_P_GAP_SPEED] * dt
    gap[0] = _py_min(_py_max(clamped, gap_now - step), gap_now + step)
    status[_GRIP] += 1.0 if (clamped != target or gap[0] != clamped) else 0.0


# --------------------------------------------------------------------------- the stage

# Layout of a command vector (initial_value, initial_command): the state
# variables arm = [q_d; v_d], twist, gap and anchored, in this order.
_QD = slice(0, NUM_ARM_JOINTS)
_VD = slice(NUM_ARM_JOINTS, 2 * NUM_ARM_JOINTS)
_ARM = slice(0, 2 * NUM_ARM_JOINTS)
_TWIST = slice(2 * NUM_ARM_JOINTS, 2 * NUM_ARM_JOINTS + 2)
_GAP = 2 * NUM_ARM_JOINTS + 2
_ANCHORED = _GAP + 1
_NUM_COMMAND = _ANCHORED + 1
#: The state variables of a command vector, in its order.
_COMMAND_VARS = (("arm", _ARM), ("twist", _TWIST), ("gap", slice(_GAP, _GAP + 1)),
                 ("anchored", slice(_ANCHORED, _ANCHORED + 1)))
_NO_AUTONOMY = np.zeros(NUM_ARM_JOINTS + 2)
_NO_AUTONOMY.setflags(write=False)


class ReactiveController(Stage):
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

    State (numeric): ``arm`` = ``[q_d; v_d]``, ``status`` (the
    :class:`Status` vector), ``twist`` = ``[v; omega]``, ``gap`` = ``[gap]``
    and ``anchored`` = ``[1 once q_d is anchored to the measured q, else 0]``,
    advanced every ``config.period`` (a zero-order hold) by
    :func:`controller_tick_kernel`; the four outputs are ``arm``, ``twist``,
    ``gap`` and ``status`` as they are (state output ports: no Python callback
    when they are evaluated).  The initialization anchors ``q_d`` to the
    measured q; a context that skipped it is anchored on its first tick.
    """

    name = "reactive_controller"

    def __init__(self, limits: ArmLimits | MultibodyPlant,
                 config: ControllerConfig | None = None, *,
                 model_instance: ModelInstanceIndex | str | None = None):
        self.config = config = config or ControllerConfig()
        validate_controller_config(config)
        if isinstance(limits, MultibodyPlant):
            limits = arm_limits_from_plant(limits, config, model_instance)
        self.limits = limits
        self._dt = dt = float(config.period)
        self._gain = per_joint(config.arm_gain)
        self._margin = float(config.arm_limit_margin)
        half_range = 0.5 * np.min(limits.q_max - limits.q_min)
        if not self._margin < half_range:
            raise ConfigError(f"must be below half the smallest joint range ({half_range}), "
                              f"got {self._margin}", where="controller",
                              field="arm_limit_margin")
        self._bound = float(config.arm_tracking_bound)

        # The kernel's parameters (see controller_tick_kernel).
        self._joint_rows = np.ascontiguousarray(
            [self._gain, limits.q_min, limits.q_max, limits.v_max, limits.a_max], float)
        self._params = np.array(
            [dt, self._margin, self._bound, config.base_k_v, config.base_k_omega,
             config.base_k_lateral, config.base_v_max, config.base_omega_max,
             config.base_a_max, config.base_alpha_max, config.gripper_gap_min,
             config.gripper_gap_max, config.gripper_speed_max, LATERAL_LEVER_MIN], float)

        initial = self.initial_value()
        self.period = dt
        self.inputs = (Input(PORT_JOINT_TORQUES, size=NUM_ROBOT_DOFS),
                       Input(PORT_ROBOT_STATE, size=2 * NUM_ROBOT_DOFS),
                       Input(PORT_GRIPPER_REQUEST, size=1, optional=True),
                       Input(PORT_CONTROLLER_ENABLE, size=1, optional=True),
                       Input(PORT_AUTONOMY_VELOCITY, size=NUM_ARM_JOINTS + 2, optional=True))
        self.state = (Var("arm", initial[_ARM].copy()),
                      Var("status", np.zeros(NUM_STATUS)),
                      *(Var(name, initial[part].copy()) for name, part in _COMMAND_VARS[1:]))
        self.outputs = (Output(PORT_ARM_DESIRED_STATE, state="arm"),
                        Output(PORT_BASE_TWIST, state="twist"),
                        Output(PORT_GRIPPER_COMMAND, state="gap"),
                        Output(PORT_CONTROLLER_STATUS, state="status"))

    def initial_value(self) -> np.ndarray:
        """The command vector ``[q_d; v_d; v; omega; gap; anchored]`` before the
        initialization: joints mid-range of the margin."""
        limits = self.limits
        initial = np.zeros(_NUM_COMMAND)
        initial[_QD] = _clip(0.0, limits.q_min + self._margin, limits.q_max - self._margin)
        initial[_GAP] = self._initial_gap()
        return initial

    def _initial_gap(self) -> float:
        c = self.config
        return float(_clip(c.gripper_initial_gap, c.gripper_gap_min, c.gripper_gap_max))

    def initial_command(self, x: np.ndarray) -> np.ndarray | None:
        """The command vector anchored at the measured state x (None: x not finite)."""
        x = np.asarray(x)
        if not np.all(np.isfinite(x)):
            return None
        values = np.zeros(_NUM_COMMAND)
        values[_QD] = _clip(x[ARM_SLICE], self.limits.q_min, self.limits.q_max)
        values[_GAP] = self._initial_gap()
        values[_ANCHORED] = 1.0
        return values

    def initialize(self, state, inputs) -> None:
        """Anchors the command at the measured state (unchanged when it is not finite)."""
        values = self.initial_command(inputs[PORT_ROBOT_STATE])
        if values is not None:
            for name, part in _COMMAND_VARS:
                state[name] = values[part]

    def update(self, t, state, inputs) -> None:
        # The state starts as a copy of the pre-tick one: the kernel updates it in place.
        request = inputs[PORT_GRIPPER_REQUEST]
        enable = inputs[PORT_CONTROLLER_ENABLE]
        auto = inputs[PORT_AUTONOMY_VELOCITY]
        controller_tick_kernel(
            state["arm"], state["status"], state["twist"], state["gap"], state["anchored"],
            inputs[PORT_JOINT_TORQUES], inputs[PORT_ROBOT_STATE],
            0.0 if request is None else float(request[0]), request is not None,
            1.0 if enable is None else float(enable[0]),
            _NO_AUTONOMY if auto is None else auto, self._joint_rows, self._params)


__all__ = [
    "ARM_ACCELERATION_BIT", "ARM_POSITION_BIT", "ARM_VELOCITY_BIT", "LATERAL_LEVER_MIN",
    "NUM_STATUS", "PORT_CONTROLLER_STATUS", "per_joint",
    "ArmLimits", "ControllerConfig", "FaultBit", "ReactiveController", "Status",
    "arm_limits_from_plant", "arm_velocity_step_kernel", "controller_tick_kernel",
]
