"""Touch in the null space of a task: hold one body's pose while the skin moves the arm.

Paper, section 9: "The redundant DOF in our setup will be utilized for tactile
interaction and object manipulation at the same time."  With ``task.enabled``
this stage sits between the Jacobian-transpose stage and the P-controller.  Per
tick, with ``J`` the held body's spatial Jacobian (6 x 8, the arm's columns, in
the world frame about the body's origin) at the measured q:

- ``q_dot_touch = K tau_arm``: the arm motion the skin asks for (K: the
  P-controller's ``arm_gain``);
- ``x_dot_task = gain * [e_R; e_p]``: the held pose's error as a spatial
  velocity (``e_R`` the rotation vector of ``R_target R^T``, ``e_p = p_target -
  p``);
- ``q_dot = J+ x_dot_task + N q_dot_touch`` with the damped least-squares
  inverse ``J+ = J^T (J J^T + damping^2 I)^-1`` and ``N = I - J+ J``;
- the whole ``q_dot`` scaled down uniformly until every joint is within
  ``arm_v_max`` (a per-joint clip would turn it off the null space);
- out: ``tau_arm' = q_dot / K``, so the P-controller's ``K tau'`` is ``q_dot``
  and its joint, velocity and acceleration limits still apply after it (they
  always win over the task).  The base's torques are zeroed with
  ``hold_base``; the gripper's pass.

**Give way.** ``u = J q_dot_touch`` is the frame motion the touch asks for; the
null space gives none of it.  A share of it, ``give_way * u``, is let through
(added to ``x_dot_task``) and the held target moves with it, as an offset
``[d_theta; d_p]`` from the pose at the start whose parts stay within
``max_angle`` and ``max_offset``; at a bound only the part that keeps the offset
within it passes.  So a push the null space cannot absorb moves the held body
by at most that much, and then the touch is answered only as far as the null
space allows (``give_way`` 0, the default: the task never gives way).

State ``task`` (:class:`TaskState` indices): whether the pose was taken, the
start pose, the offset, and the largest pose error and offset so far (the
summary's ``metrics.task``).  The pose is taken when the simulation is
initialized (from the measured state) or, if that state is not finite then, at
the first tick with a finite one.  With ``task.phases`` the task is held only
during those task phases (input ``modes.phase``): the pose is taken at the
first tick of such a phase and let go when it ends; outside them the torques
pass unchanged.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from drake_skin.controller.config import ControllerConfig, TaskConfig
from drake_skin.controller.jacobian_torque import (
    kinematic_tree,
    resolve_model_instance,
    world_jacobians,
)
from drake_skin.controller.p_controller import per_joint
from drake_skin.controller.stage import UNCHANGED, Input, Output, Stage, Var
from drake_skin.errors import ConfigError
from drake_skin.jit import kernel
from drake_skin.signals import (
    ARM_SLICE,
    BASE_SLICE,
    NUM_ARM_JOINTS,
    PORT_JOINT_TORQUES,
    PORT_MODES_PHASE,
    PORT_ROBOT_STATE,
    PORT_TASK_STATUS,
    PORT_TASK_TORQUES,
)

__all__ = ["NUM_TASK_STATE", "TaskHold", "TaskState", "damped_null_space_step",
           "rotation_matrix", "rotation_vector", "task_step_kernel"]


class TaskState(IntEnum):
    """Indices into the ``task.status`` vector (the stage's state)."""

    TAKEN = 0  # 1 once the start pose is taken
    P0 = 1  # .. 3: the start position [m], world
    R0 = 4  # .. 12: the start orientation, row-major 3 x 3
    OFFSET = 13  # .. 18: the give-way offset [d_theta (rad); d_p (m)]
    PEAK_POSITION_ERROR = 19  # [m] largest |p_target - p| at a tick
    PEAK_ANGLE_ERROR = 20  # [rad] largest angle of R_target R^T at a tick
    PEAK_OFFSET = 21  # [m] largest |d_p|
    PEAK_OFFSET_ANGLE = 22  # [rad] largest |d_theta|
    SCALED_TICKS = 23  # ticks on which q_dot was scaled to the velocity limits
    PEAK_DRIFT = 24  # [m] largest distance of the body from its start position
    PEAK_DRIFT_ANGLE = 25  # [rad] largest angle of the body from its start orientation


NUM_TASK_STATE = 26
# ... as plain ints for the kernel.
TASK_P0, TASK_R0, TASK_OFFSET = int(TaskState.P0), int(TaskState.R0), int(TaskState.OFFSET)
TASK_SCALED_TICKS = int(TaskState.SCALED_TICKS)
TASK_PEAKS = (int(TaskState.PEAK_POSITION_ERROR), int(TaskState.PEAK_ANGLE_ERROR),
              int(TaskState.PEAK_OFFSET), int(TaskState.PEAK_OFFSET_ANGLE),
              int(TaskState.PEAK_DRIFT), int(TaskState.PEAK_DRIFT_ANGLE))


@kernel
def damped_null_space_step(J, x_dot, q_dot_touch, damping, out) -> None:
    """``out = J+ x_dot + (I - J+ J) q_dot_touch`` with ``J+ = J^T (J J^T + damping^2
    I)^-1``, as ``q_dot_touch + J^T y`` where ``(J J^T + damping^2 I) y = x_dot - J
    q_dot_touch`` (a Cholesky solve: the matrix is symmetric positive definite)."""
    m, n = J.shape
    A = np.empty((m, m))
    r = np.empty(m)
    for i in range(m):
        acc = x_dot[i]
        for k in range(n):
            acc -= J[i, k] * q_dot_touch[k]
        r[i] = acc
        for j in range(i + 1):
            dot = 0.0
            for k in range(n):
                dot += J[i, k] * J[j, k]
            A[i, j] = dot
        A[i, i] += damping * damping
    for j in range(m):  # A = L L^T, L in the lower triangle of A
        d = A[j, j]
        for k in range(j):
            d -= A[j, k] * A[j, k]
        A[j, j] = np.sqrt(d)
        for i in range(j + 1, m):
            acc = A[i, j]
            for k in range(j):
                acc -= A[i, k] * A[j, k]
            A[i, j] = acc / A[j, j]
    for i in range(m):  # L z = r
        acc = r[i]
        for k in range(i):
            acc -= A[i, k] * r[k]
        r[i] = acc / A[i, i]
    for i in range(m - 1, -1, -1):  # L^T y = z
        acc = r[i]
        for k in range(i + 1, m):
            acc -= A[k, i] * r[k]
        r[i] = acc / A[i, i]
    for k in range(n):
        acc = q_dot_touch[k]
        for i in range(m):
            acc += J[i, k] * r[i]
        out[k] = acc


@kernel
def rotation_vector(R, out) -> None:
    """``out``: the rotation vector (axis times angle, angle in [0, pi]) of ``R``."""
    w0 = 0.5 * (R[2, 1] - R[1, 2])
    w1 = 0.5 * (R[0, 2] - R[2, 0])
    w2 = 0.5 * (R[1, 0] - R[0, 1])
    sin = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    cos = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    if sin > 1e-6 or cos > 0.0:
        scale = np.arctan2(sin, cos) / sin if sin > 1e-12 else 1.0
        out[0], out[1], out[2] = scale * w0, scale * w1, scale * w2
        return
    # Near a half turn: the axis from R + I = 2 a a^T (its largest column).
    k = 0
    for i in range(1, 3):
        if R[i, i] > R[k, k]:
            k = i
    norm = np.sqrt(max(2.0 * (R[k, k] + 1.0), 0.0))
    angle = np.pi - np.arcsin(min(sin, 1.0))
    for i in range(3):
        out[i] = angle * (R[i, k] + R[k, i] + (2.0 if i == k else 0.0)) / (2.0 * norm)


@kernel
def rotation_matrix(vector, out) -> None:
    """``out``: the rotation matrix of a rotation vector (Rodrigues)."""
    angle = np.sqrt(vector[0] ** 2 + vector[1] ** 2 + vector[2] ** 2)
    for i in range(3):
        for j in range(3):
            out[i, j] = 1.0 if i == j else 0.0
    if angle < 1e-12:
        return
    k0, k1, k2 = vector[0] / angle, vector[1] / angle, vector[2] / angle
    s, c = np.sin(angle), 1.0 - np.cos(angle)
    K = np.array([[0.0, -k2, k1], [k2, 0.0, -k0], [-k1, k0, 0.0]])
    for i in range(3):
        for j in range(3):
            kk = 0.0
            for m in range(3):
                kk += K[i, m] * K[m, j]
            out[i, j] += s * K[i, j] + c * kk


@kernel
def task_step_kernel(p, R, J, task, q_dot_touch, settings, v_max, q_dot, advance) -> bool:
    """One tick of the task (module docstring): ``p`` (3,), ``R`` (3, 3), ``J`` (6, 8)
    the frame's pose and Jacobian; ``task`` the stage's state (:class:`TaskState`);
    ``settings`` ``[gain, damping, give_way, dt, max_angle, max_offset]``.  Writes
    the arm's ``q_dot`` (8,); with ``advance`` also the tick's offset, peaks and
    count into ``task``.  Returns False, writing nothing, when an input is not
    finite."""
    for i in range(3):
        if not np.isfinite(p[i]):
            return False
        for j in range(3):
            if not np.isfinite(R[i, j]):
                return False
    for k in range(q_dot_touch.shape[0]):
        if not np.isfinite(q_dot_touch[k]):
            return False
        for i in range(6):
            if not np.isfinite(J[i, k]):
                return False
    gain, damping, give_way, dt = settings[0], settings[1], settings[2], settings[3]
    # The frame motion the touch asks for, and the offset after giving way to it.
    u = J @ q_dot_touch
    moved = np.empty(6)
    sizes = np.empty(2)
    for part in range(2):
        size = 0.0
        for i in range(3):
            moved[3 * part + i] = (task[TASK_OFFSET + 3 * part + i]
                                   + give_way * dt * u[3 * part + i])
            size += moved[3 * part + i] ** 2
        size = np.sqrt(size)
        bound = settings[4 + part]
        if size > bound:
            for i in range(3):
                moved[3 * part + i] *= bound / size
            size = bound
        sizes[part] = size
    # The pose error against the target (the start pose moved by the offset).
    R0 = task[TASK_R0:TASK_R0 + 9].copy().reshape(3, 3)
    offset_R = np.empty((3, 3))
    rotation_matrix(task[TASK_OFFSET:TASK_OFFSET + 3], offset_R)
    e = np.empty(6)
    rotation_vector(offset_R @ R0 @ R.T, e[:3])
    for i in range(3):
        e[3 + i] = task[TASK_P0 + i] + task[TASK_OFFSET + 3 + i] - p[i]
    x_dot = gain * e
    for i in range(6):
        x_dot[i] += (moved[i] - task[TASK_OFFSET + i]) / dt
    damped_null_space_step(J, x_dot, q_dot_touch, damping, q_dot)
    ratio = 0.0
    for k in range(q_dot.shape[0]):
        ratio = max(ratio, abs(q_dot[k]) / v_max[k])
    if ratio > 1.0:
        for k in range(q_dot.shape[0]):
            q_dot[k] /= ratio
    if not advance:
        return True
    drift = np.empty(3)
    rotation_vector(R0 @ R.T, drift)
    peaks = (np.sqrt(e[3] ** 2 + e[4] ** 2 + e[5] ** 2),
             np.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2), sizes[1], sizes[0],
             np.sqrt((p[0] - task[TASK_P0]) ** 2 + (p[1] - task[TASK_P0 + 1]) ** 2
                     + (p[2] - task[TASK_P0 + 2]) ** 2),
             np.sqrt(drift[0] ** 2 + drift[1] ** 2 + drift[2] ** 2))
    for k, value in zip(TASK_PEAKS, peaks):  # noqa: B905 (numba: no strict=)
        task[k] = max(task[k], value)
    for i in range(6):
        task[TASK_OFFSET + i] = moved[i]
    if ratio > 1.0:
        task[TASK_SCALED_TICKS] += 1.0
    return True


class TaskHold(Stage):
    """Holds ``config.frame``'s pose; passes the skin's motion on in its null space.

    .. code-block:: text

                                ┌──────────┐
      robot.joint_torques ─────►│          ├─► task.joint_torques
      robot.state_measured ────►│ TaskHold ├─► task.status
                                └──────────┘
    """

    name = "task_hold"

    def __init__(self, plant: MultibodyPlant, config: TaskConfig,
                 controller: ControllerConfig, *, model_instance="robot",
                 phase_names: tuple[str, ...] = ()):
        self.config = config
        instance = resolve_model_instance(plant, model_instance)
        if not plant.HasBodyNamed(config.frame, instance):
            raise ConfigError(f"the robot has no body {config.frame!r}", item="task",
                              field="frame")
        self._plant = plant
        self._context = plant.CreateDefaultContext()
        self._frame = plant.GetBodyByName(config.frame, instance).body_frame()
        # The compiled kinematics of the frame's chain (None: Drake's, per call).
        self._tree = kinematic_tree(plant, instance, (config.frame,))
        if self._tree is not None:  # its work arrays
            self._pose = np.empty((self._tree.ints.shape[0], 18))
            self._jacobian = np.empty((1, 6, self._tree.nv))
        self._q_dot_touch, self._q_dot = np.empty(NUM_ARM_JOINTS), np.empty(NUM_ARM_JOINTS)
        self._nq, self._nv = plant.num_positions(), plant.num_velocities()
        self._gain = per_joint(controller.arm_gain)
        self._v_max = per_joint(controller.arm_v_max)
        self.period = float(controller.period)
        self._settings = np.array([config.gain, config.damping, config.give_way, self.period,
                                   config.max_angle, config.max_offset], float)
        self.inputs = (Input(PORT_JOINT_TORQUES, size=self._nv),
                       Input(PORT_ROBOT_STATE, size=self._nq + self._nv))
        reads = (PORT_JOINT_TORQUES, PORT_ROBOT_STATE)
        # The phases that hold the task (None: the whole run).
        self._holding = None
        if config.phases:
            unknown = sorted(set(config.phases) - set(phase_names))
            if unknown:
                raise ConfigError(f"names phases that modes.phases does not define: "
                                  f"{', '.join(unknown)}", item="task", field="phases")
            self._holding = frozenset(k for k, name in enumerate(phase_names)
                                      if name in config.phases)
            self.inputs += (Input(PORT_MODES_PHASE, size=1),)
            reads += (PORT_MODES_PHASE,)
        self.state = (Var("task", np.zeros(NUM_TASK_STATE)),)
        self.outputs = (
            Output(PORT_TASK_TORQUES, size=self._nv, calc=self._calc_torques, reads=reads),
            Output(PORT_TASK_STATUS, state="task"),
        )

    # ------------------------------------------------------------------ kinematics

    def _pose_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The frame's world position, rotation and 6 x 8 arm Jacobian (world, about
        its origin) at the robot's ``q``."""
        tree = self._tree
        if tree is not None:
            world_jacobians(np.ascontiguousarray(q, dtype=float), tree.ints, tree.floats,
                            tree.body_node, self._pose, self._jacobian)
            row = self._pose[tree.body_node[0]]
            return row[9:12], row[:9].reshape(3, 3), self._jacobian[0][:, ARM_SLICE]
        self._plant.SetPositions(self._context, q)
        X = self._frame.CalcPoseInWorld(self._context)
        J = self._plant.CalcJacobianSpatialVelocity(
            self._context, JacobianWrtVariable.kV, self._frame, np.zeros(3),
            self._plant.world_frame(), self._plant.world_frame())
        return X.translation(), X.rotation().matrix(), J[:, ARM_SLICE]

    def _take_pose(self, task: np.ndarray, x: np.ndarray) -> bool:
        """Takes the pose to hold (the peaks so far are kept)."""
        q = x[:self._nq]
        if not np.all(np.isfinite(q)):
            return False
        p, R, _ = self._pose_and_jacobian(q)
        task[TaskState.OFFSET:TaskState.OFFSET + 6] = 0.0
        task[TaskState.TAKEN] = 1.0
        task[TaskState.P0:TaskState.P0 + 3] = p
        task[TaskState.R0:TaskState.R0 + 9] = R.ravel()
        return True

    def _step(self, task: np.ndarray, tau: np.ndarray, x: np.ndarray, *,
              advance: bool) -> bool:
        """The tick's arm velocity into ``self._q_dot`` (and, ``advance``, the task's
        state); False when an input is not finite."""
        p, R, J = self._pose_and_jacobian(x[:self._nq])
        np.multiply(self._gain, tau[ARM_SLICE], out=self._q_dot_touch)
        if not advance:  # an output's state is read-only: the kernel gets one type
            task = task.copy()
        return task_step_kernel(p, np.ascontiguousarray(R), np.ascontiguousarray(J), task,
                                self._q_dot_touch, self._settings, self._v_max,
                                self._q_dot, advance)

    # ------------------------------------------------------------------ the stage

    def _held(self, inputs) -> bool:
        return self._holding is None or int(inputs[PORT_MODES_PHASE][0]) in self._holding

    def initialize(self, state, inputs) -> None:
        if self._held(inputs):
            self._take_pose(state["task"], inputs[PORT_ROBOT_STATE])

    def update(self, t, state, inputs):
        task = state["task"]
        x = inputs[PORT_ROBOT_STATE]
        if not self._held(inputs):
            if task[TaskState.TAKEN] < 0.5:
                return UNCHANGED
            task[TaskState.TAKEN] = 0.0  # let go; the next holding phase takes it anew
            return None
        if task[TaskState.TAKEN] < 0.5:
            return None if self._take_pose(task, x) else UNCHANGED
        advanced = self._step(task, inputs[PORT_JOINT_TORQUES], x, advance=True)
        return None if advanced else UNCHANGED  # bad input: the P-controller stops

    def _calc_torques(self, state, inputs, out: np.ndarray) -> None:
        tau = inputs[PORT_JOINT_TORQUES]
        out[:] = tau
        task = state["task"]
        if (task[TaskState.TAKEN] < 0.5 or not self._held(inputs)
                or not self._step(task, tau, inputs[PORT_ROBOT_STATE], advance=False)):
            return  # no pose yet, or bad input: the P-controller's own handling
        np.divide(self._q_dot, self._gain, out=out[ARM_SLICE])
        if self.config.hold_base:
            out[BASE_SLICE] = 0.0
