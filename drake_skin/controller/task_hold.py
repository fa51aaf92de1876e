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
the first tick with a finite one.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from pydrake.math import RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from drake_skin.controller.config import ControllerConfig, TaskConfig
from drake_skin.controller.jacobian_torque import resolve_model_instance
from drake_skin.controller.stage import UNCHANGED, Input, Output, Stage, Var
from drake_skin.errors import ConfigError
from drake_skin.signals import (
    ARM_SLICE,
    BASE_SLICE,
    NUM_ARM_JOINTS,
    PORT_JOINT_TORQUES,
    PORT_ROBOT_STATE,
    PORT_TASK_STATUS,
    PORT_TASK_TORQUES,
)

__all__ = ["NUM_TASK_STATE", "TaskHold", "TaskState", "damped_null_space_step"]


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


def damped_null_space_step(J: np.ndarray, x_dot: np.ndarray, q_dot_touch: np.ndarray,
                           damping: float) -> np.ndarray:
    """``J+ x_dot + (I - J+ J) q_dot_touch`` with ``J+ = J^T (J J^T + damping^2 I)^-1``."""
    JJt = J @ J.T
    JJt[np.diag_indices_from(JJt)] += damping * damping
    J_plus = J.T @ np.linalg.inv(JJt)
    return J_plus @ x_dot + q_dot_touch - J_plus @ (J @ q_dot_touch)


def _rotation_vector(R: np.ndarray) -> np.ndarray:
    """The rotation vector (axis times angle) of a rotation matrix."""
    angle_axis = RotationMatrix(R).ToAngleAxis()
    return angle_axis.angle() * angle_axis.axis()


def _rotation(vector: np.ndarray) -> np.ndarray:
    """The rotation matrix of a rotation vector (Rodrigues)."""
    angle = float(np.linalg.norm(vector))
    if angle < 1e-12:
        return np.eye(3)
    k = vector / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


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
                 controller: ControllerConfig, *, model_instance="robot"):
        self.config = config
        instance = resolve_model_instance(plant, model_instance)
        if not plant.HasBodyNamed(config.frame, instance):
            raise ConfigError(f"the robot has no body {config.frame!r}", item="task",
                              field="frame")
        self._plant = plant
        self._context = plant.CreateDefaultContext()
        self._frame = plant.GetBodyByName(config.frame, instance).body_frame()
        self._nq, self._nv = plant.num_positions(), plant.num_velocities()
        self._gain = np.broadcast_to(np.asarray(controller.arm_gain, float),
                                     (NUM_ARM_JOINTS,)).copy()
        self._v_max = np.broadcast_to(np.asarray(controller.arm_v_max, float),
                                      (NUM_ARM_JOINTS,)).copy()
        self.period = float(controller.period)
        self.inputs = (Input(PORT_JOINT_TORQUES, size=self._nv),
                       Input(PORT_ROBOT_STATE, size=self._nq + self._nv))
        self.state = (Var("task", np.zeros(NUM_TASK_STATE)),)
        self.outputs = (
            Output(PORT_TASK_TORQUES, size=self._nv, calc=self._calc_torques,
                   reads=(PORT_JOINT_TORQUES, PORT_ROBOT_STATE)),
            Output(PORT_TASK_STATUS, state="task"),
        )

    # ------------------------------------------------------------------ kinematics

    def _pose_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self._plant.SetPositions(self._context, q)
        X = self._frame.CalcPoseInWorld(self._context)
        J = self._plant.CalcJacobianSpatialVelocity(
            self._context, JacobianWrtVariable.kV, self._frame, np.zeros(3),
            self._plant.world_frame(), self._plant.world_frame())
        return X.translation(), X.rotation().matrix(), J[:, ARM_SLICE]

    def _take_pose(self, task: np.ndarray, x: np.ndarray) -> bool:
        q = x[:self._nq]
        if not np.all(np.isfinite(q)):
            return False
        p, R, _ = self._pose_and_jacobian(q)
        task[:] = 0.0
        task[TaskState.TAKEN] = 1.0
        task[TaskState.P0:TaskState.P0 + 3] = p
        task[TaskState.R0:TaskState.R0 + 9] = R.ravel()
        return True

    def _give_way(self, offset: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(feed, offset')``: the frame velocity let through of ``u`` and the offset
        after this tick (each part within its bound)."""
        c = self.config
        moved = offset + c.give_way * self.period * u
        for part, bound in ((slice(0, 3), c.max_angle), (slice(3, 6), c.max_offset)):
            size = float(np.linalg.norm(moved[part]))
            if size > bound:
                moved[part] *= bound / size
        return (moved - offset) / self.period, moved

    def _step(self, task: np.ndarray, tau: np.ndarray, x: np.ndarray):
        """``(q_dot, offset', e_p, e_angle, scaled, drift, drift_angle)`` at this tick:
        the arm's velocity, the give-way offset after the tick, the pose error
        against the target and the distance and angle from the start pose."""
        p, R, J = self._pose_and_jacobian(x[:self._nq])
        offset = task[TaskState.OFFSET:TaskState.OFFSET + 6]
        p0, R0 = task[TaskState.P0:TaskState.P0 + 3], task[TaskState.R0:TaskState.R0 + 9]
        R0 = R0.reshape(3, 3)
        e_R = _rotation_vector(_rotation(offset[:3]) @ R0 @ R.T)
        e_p = p0 + offset[3:] - p
        q_dot_touch = self._gain * tau[ARM_SLICE]
        feed, moved = self._give_way(offset, J @ q_dot_touch)
        x_dot = self.config.gain * np.concatenate([e_R, e_p]) + feed
        q_dot = damped_null_space_step(J, x_dot, q_dot_touch, self.config.damping)
        ratio = float(np.max(np.abs(q_dot) / self._v_max))
        scaled = ratio > 1.0
        if scaled:
            q_dot /= ratio
        drift = float(np.linalg.norm(p - p0))
        drift_angle = float(np.linalg.norm(_rotation_vector(R0 @ R.T)))
        return (q_dot, moved, float(np.linalg.norm(e_p)), float(np.linalg.norm(e_R)), scaled,
                drift, drift_angle)

    # ------------------------------------------------------------------ the stage

    def initialize(self, state, inputs) -> None:
        self._take_pose(state["task"], inputs[PORT_ROBOT_STATE])

    def update(self, t, state, inputs):
        task = state["task"]
        x = inputs[PORT_ROBOT_STATE]
        if task[TaskState.TAKEN] < 0.5:
            return None if self._take_pose(task, x) else UNCHANGED
        tau = inputs[PORT_JOINT_TORQUES]
        if not (np.all(np.isfinite(tau)) and np.all(np.isfinite(x))):
            return UNCHANGED  # the P-controller stops on these itself
        _, moved, e_p, e_angle, scaled, drift, drift_angle = self._step(task, tau, x)
        offset = task[TaskState.OFFSET:TaskState.OFFSET + 6]
        offset[:] = moved
        task[TaskState.PEAK_POSITION_ERROR] = max(task[TaskState.PEAK_POSITION_ERROR], e_p)
        task[TaskState.PEAK_ANGLE_ERROR] = max(task[TaskState.PEAK_ANGLE_ERROR], e_angle)
        task[TaskState.PEAK_OFFSET] = max(task[TaskState.PEAK_OFFSET],
                                          float(np.linalg.norm(offset[3:])))
        task[TaskState.PEAK_OFFSET_ANGLE] = max(task[TaskState.PEAK_OFFSET_ANGLE],
                                                float(np.linalg.norm(offset[:3])))
        task[TaskState.SCALED_TICKS] += scaled
        task[TaskState.PEAK_DRIFT] = max(task[TaskState.PEAK_DRIFT], drift)
        task[TaskState.PEAK_DRIFT_ANGLE] = max(task[TaskState.PEAK_DRIFT_ANGLE], drift_angle)
        return None

    def _calc_torques(self, state, inputs, out: np.ndarray) -> None:
        tau = inputs[PORT_JOINT_TORQUES]
        x = inputs[PORT_ROBOT_STATE]
        task = state["task"]
        out[:] = tau
        if task[TaskState.TAKEN] < 0.5 or not (np.all(np.isfinite(tau))
                                               and np.all(np.isfinite(x))):
            return  # no pose yet, or bad input: the P-controller's own handling
        q_dot = self._step(task, tau, x)[0]
        out[ARM_SLICE] = q_dot / self._gain
        if self.config.hold_base:
            out[BASE_SLICE] = 0.0
