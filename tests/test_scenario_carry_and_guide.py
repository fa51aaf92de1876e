"""Touch in the null space of a task, end to end: carry_and_guide with and without the task.

With the task held, the elbow swings 10 cm away from the finger and the gripper
stays within 5 mm and 2 degrees (the scenario's declared checks, run in
tests/test_bundled_checks.py); without it the same push moves the gripper."""

import numpy as np
import pytest

from drake_skin.run.builder import make_controller_plant
from drake_skin.run.simulation import run_scenario
from drake_skin.scenario import load_scenario
from drake_skin.signals import ROBOT_JOINTS


def _gripper_pose(plant, configuration: dict):
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, [configuration[name] for name in ROBOT_JOINTS])
    return plant.GetBodyByName("gripper_palm").body_frame().CalcPoseInWorld(context)


@pytest.mark.slow
def test_without_the_task_the_same_push_moves_the_gripper():
    scenario = load_scenario("carry_and_guide", overrides="{task: {enabled: false}, checks: []}")
    summary = run_scenario(scenario)
    assert "task" not in summary["metrics"]
    plant = make_controller_plant(scenario)
    start = _gripper_pose(plant, dict(zip(ROBOT_JOINTS, np.concatenate([
        scenario.robot.base_pose, scenario.robot.arm_positions, [0.03, 0.03]]), strict=True)))
    end = _gripper_pose(plant, summary["final_configuration"])
    moved = np.linalg.norm(end.translation() - start.translation())
    assert moved > 0.02, moved  # the elbow's push carries the gripper with it
    assert summary["metrics"]["segment_motion"]["28"]["normal_displacement_m"] < -0.03


@pytest.mark.slow
def test_a_push_the_null_space_cannot_absorb_makes_the_task_give_way_within_its_bounds():
    """Near the wrist (segment 40, from above) the null space takes almost nothing:
    with give_way the gripper yields, no further than max_offset and max_angle
    (plus the tracking error), and no joint passes a limit."""
    summary = run_scenario(load_scenario("carry_and_guide", overrides=[
        """{duration: 2.5, checks: [], hand: {park: [0.45, -0.08, 1.12], script: [
            {action: approach, segment: 40, standoff: 0.02, duration: 0.4},
            {action: press, depth: 0.002, duration: 0.2},
            {action: advance, distance: 0.06, duration: 1.5},
            {action: hold, duration: 0.3}]}}""",
        "{task: {give_way: 0.5, max_offset: 0.03, max_angle: 0.1}}"]))
    task = summary["metrics"]["task"]
    assert task["max_offset_m"] == pytest.approx(0.03)  # it gave way as far as allowed
    assert task["max_drift_m"] < 0.03 + 0.005  # 3.1 cm measured
    assert task["max_drift_angle_rad"] < 0.1 + 0.035  # 0.058 rad measured
    limits = summary["metrics"]["joint_limits"]
    assert limits["position_violations"] == 0 and limits["velocity_violations"] == 0
