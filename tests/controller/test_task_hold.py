"""Tests of drake_skin.controller.task_hold: the skin's motion in the null space of a task."""

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable

from drake_skin.controller.config import ControllerConfig, TaskConfig
from drake_skin.controller.task_hold import (
    TaskHold,
    TaskState,
    damped_null_space_step,
    rotation_matrix,
    rotation_vector,
)
from drake_skin.errors import ConfigError
from drake_skin.run.builder import make_controller_plant
from drake_skin.scenario import load_scenario
from drake_skin.signals import ARM_SLICE, BASE_SLICE, PORT_JOINT_TORQUES, PORT_ROBOT_STATE

ARM = [-0.48, -0.28, -0.04, 1.91, 1.1, -0.76, -0.92, 0.0]  # carry_and_guide's start


def test_the_damped_step_keeps_the_touch_out_of_the_task_and_tracks_the_task():
    rng = np.random.default_rng(3)
    for _ in range(20):
        J = rng.normal(size=(6, 8))
        x_dot, q_dot_touch = rng.normal(size=6), rng.normal(size=8)
        q_dot = np.empty(8)
        damped_null_space_step(J, x_dot, q_dot_touch, 1e-4, q_dot)
        np.testing.assert_allclose(J @ q_dot, x_dot, atol=1e-6)  # the task's, exactly
        # The touch's part is its projection on the null space (the nearest motion).
        N = np.eye(8) - np.linalg.pinv(J) @ J
        np.testing.assert_allclose(q_dot - np.linalg.pinv(J) @ x_dot, N @ q_dot_touch,
                                   atol=1e-6)


def test_the_damping_bounds_the_step_at_a_singularity():
    J = np.zeros((6, 8))
    J[:, :5] = np.eye(6)[:, :5]  # rank 5: one task direction the arm cannot move
    q_dot = np.empty(8)
    damped_null_space_step(J, np.ones(6), np.zeros(8), 0.02, q_dot)
    assert np.all(np.isfinite(q_dot)) and np.linalg.norm(q_dot) < 3.0


def test_the_damped_step_is_the_pseudo_inverse_formula():
    rng = np.random.default_rng(5)
    J, x_dot, touch = rng.normal(size=(6, 8)), rng.normal(size=6), rng.normal(size=8)
    J_plus = J.T @ np.linalg.inv(J @ J.T + 0.3 ** 2 * np.eye(6))
    q_dot = np.empty(8)
    damped_null_space_step(J, x_dot, touch, 0.3, q_dot)
    np.testing.assert_allclose(q_dot, J_plus @ x_dot + touch - J_plus @ J @ touch, atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-8, 0.3, 2.0, np.pi - 1e-7, np.pi])
def test_rotation_vector_and_matrix_invert_each_other(angle):
    from pydrake.common.eigen_geometry import AngleAxis
    from pydrake.math import RotationMatrix

    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    R = RotationMatrix(AngleAxis(angle, axis)).matrix()
    v = np.empty(3)
    rotation_vector(R, v)
    back = np.empty((3, 3))
    rotation_matrix(v, back)
    np.testing.assert_allclose(back, R, atol=1e-6)
    assert np.linalg.norm(v) == pytest.approx(angle, abs=1e-6)


@pytest.fixture(scope="module")
def plant():
    return make_controller_plant(load_scenario())


def _state(q_arm=ARM):
    q = np.zeros(13)
    q[ARM_SLICE] = q_arm
    q[11:] = 0.03
    return np.concatenate([q, np.zeros(13)])


def _frame_velocity(plant, x, q_dot_arm):
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, x[:13])
    frame = plant.GetBodyByName("gripper_palm").body_frame()
    J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame, np.zeros(3),
                                          plant.world_frame(), plant.world_frame())
    return J[:, ARM_SLICE] @ q_dot_arm


def _stage(plant, **task):
    controller = ControllerConfig(arm_gain=[2.0])
    stage = TaskHold(plant, TaskConfig(enabled=True, **task), controller)
    state = {"task": np.zeros(stage.state[0].initial.size)}
    return stage, state


def test_the_stage_passes_a_touch_in_the_null_space_only_and_stops_the_base(plant):
    stage, state = _stage(plant)
    x = _state()
    stage.initialize(state, {PORT_ROBOT_STATE: x})
    assert state["task"][TaskState.TAKEN] == 1.0
    tau = np.random.default_rng(4).normal(size=13)
    out = np.zeros(13)
    stage._calc_torques(state, {PORT_JOINT_TORQUES: tau, PORT_ROBOT_STATE: x}, out)
    q_dot = 2.0 * out[ARM_SLICE]  # what the P-controller makes of it
    # The gripper does not move (the damping leaks less than 2 % of the touch).
    leak = np.linalg.norm(_frame_velocity(plant, x, q_dot))
    assert leak < 0.02 * np.linalg.norm(_frame_velocity(plant, x, 2.0 * tau[ARM_SLICE]))
    assert np.all(out[BASE_SLICE] == 0.0)
    np.testing.assert_array_equal(out[11:], tau[11:])  # the gripper's pass
    # No touch, no error: no motion.
    stage._calc_torques(state, {PORT_JOINT_TORQUES: np.zeros(13), PORT_ROBOT_STATE: x}, out)
    np.testing.assert_allclose(out, 0.0, atol=1e-12)


def test_giving_way_moves_the_target_with_the_touch_within_its_bounds(plant):
    stage, state = _stage(plant, give_way=0.5, max_offset=0.01, max_angle=0.02)
    x = _state()
    stage.initialize(state, {PORT_ROBOT_STATE: x})
    tau = np.zeros(13)
    tau[ARM_SLICE] = [0.0, 0.5, 0.0, -0.5, 0.0, 0.5, 0.0, 0.0]  # moves the gripper
    u = _frame_velocity(plant, x, 2.0 * tau[ARM_SLICE])
    stage.update(0.0, state, {PORT_JOINT_TORQUES: tau, PORT_ROBOT_STATE: x})
    offset = state["task"][TaskState.OFFSET:TaskState.OFFSET + 6]
    np.testing.assert_allclose(offset, 0.5 * stage.period * u, rtol=1e-9)  # one tick
    for _ in range(2000):  # the same touch for 2 s: the offset stops at its bounds
        stage.update(0.0, state, {PORT_JOINT_TORQUES: tau, PORT_ROBOT_STATE: x})
    assert np.linalg.norm(offset[3:]) == pytest.approx(0.01)
    assert np.linalg.norm(offset[:3]) == pytest.approx(0.02)
    assert state["task"][TaskState.PEAK_OFFSET] == pytest.approx(0.01)
    # Nothing more is let through at the bounds: the gripper only makes for the
    # moved target (the pose error is the offset: gain 10 / s times it).
    out = np.zeros(13)
    stage._calc_torques(state, {PORT_JOINT_TORQUES: tau, PORT_ROBOT_STATE: x}, out)
    np.testing.assert_allclose(_frame_velocity(plant, x, 2.0 * out[ARM_SLICE]), 10.0 * offset,
                               atol=0.02 * np.linalg.norm(u))


def test_bad_input_is_passed_to_the_controller_and_an_unknown_frame_refused(plant):
    stage, state = _stage(plant)
    x = _state()
    stage.initialize(state, {PORT_ROBOT_STATE: x})
    tau = np.full(13, np.nan)
    out = np.zeros(13)
    stage._calc_torques(state, {PORT_JOINT_TORQUES: tau, PORT_ROBOT_STATE: x}, out)
    assert np.all(np.isnan(out))  # the P-controller's fault stop sees it
    before = state["task"].copy()
    stage.update(0.0, state, {PORT_JOINT_TORQUES: tau, PORT_ROBOT_STATE: x})
    np.testing.assert_array_equal(state["task"], before)
    with pytest.raises(ConfigError, match="task: frame: the robot has no body 'palm'"):
        TaskHold(plant, TaskConfig(enabled=True, frame="palm"), ControllerConfig())


def test_the_compiled_kinematics_give_drakes_pose_and_jacobian(plant):
    stage, _ = _stage(plant)
    assert stage._tree is not None
    q = _state()[:13]
    p, R, J = stage._pose_and_jacobian(q)
    stage._tree = None  # Drake's own calls
    p_d, R_d, J_d = stage._pose_and_jacobian(q)
    np.testing.assert_allclose(p, p_d, atol=1e-12)
    np.testing.assert_allclose(R, R_d, atol=1e-12)
    np.testing.assert_allclose(J, J_d, atol=1e-12)


def test_the_task_is_held_only_in_its_phases(plant):
    from drake_skin.signals import PORT_MODES_PHASE

    stage = TaskHold(plant, TaskConfig(enabled=True, phases=["carry"]),
                     ControllerConfig(arm_gain=[2.0]), phase_names=("approach", "carry", "rest"))
    state = {"task": np.zeros(stage.state[0].initial.size)}
    x = _state()
    tau = np.random.default_rng(6).normal(size=13)
    out = np.zeros(13)

    def tick(phase: int) -> None:
        inputs = {PORT_JOINT_TORQUES: tau, PORT_ROBOT_STATE: x, PORT_MODES_PHASE: [phase]}
        stage._calc_torques(state, inputs, out)
        stage.update(0.0, state, inputs)

    stage.initialize(state, {PORT_ROBOT_STATE: x, PORT_MODES_PHASE: [0]})
    tick(0)  # not a holding phase: the torques pass, no pose is taken
    np.testing.assert_array_equal(out, tau)
    assert state["task"][TaskState.TAKEN] == 0.0
    tick(1)  # carry starts: the pose is taken at its first tick ...
    assert state["task"][TaskState.TAKEN] == 1.0
    tick(1)  # ... and held
    assert np.all(out[BASE_SLICE] == 0.0) and not np.array_equal(out, tau)
    tick(2)  # carry ended: let go
    np.testing.assert_array_equal(out, tau)
    assert state["task"][TaskState.TAKEN] == 0.0
    with pytest.raises(ConfigError, match="task: phases: names phases that modes.phases "
                                          "does not define: lift"):
        TaskHold(plant, TaskConfig(enabled=True, phases=["lift"]), ControllerConfig(),
                 phase_names=("carry",))
