"""builder.py: what consecutive builds in one process share (a sweep's worker builds
one diagram a variant)."""

import shutil

from drake_skin.controller.self_collision.model import make_self_collision_model
from drake_skin.resources import model_path
from drake_skin.run.builder import make_controller_plant
from drake_skin.scenario import load_scenario, resolve_model_path


def test_the_controller_plant_and_collision_model_are_made_once_per_robot_file(tmp_path):
    scenario = load_scenario("push")
    model = resolve_model_path(scenario.robot.model)
    plant = make_controller_plant(scenario)
    collision = make_self_collision_model(model, scenario.self_collision)
    assert make_controller_plant(load_scenario("push")) is plant
    assert make_self_collision_model(model, load_scenario("push").self_collision) is collision
    # Other settings, another model.
    detailed = load_scenario("push", overrides="{self_collision: {link_hulls: false}}")
    assert make_self_collision_model(model, detailed.self_collision) is not collision
    finer = load_scenario("push", overrides="{plant_config: {time_step: 0.0005}}")
    assert make_controller_plant(finer) is not plant
    # Another robot file (the same robot, edited): built anew.
    shutil.copytree(model_path("sdf"), tmp_path / "sdf")
    edited = tmp_path / "sdf" / "robot.sdf"
    edited.write_text(edited.read_text() + "<!-- edited -->\n")
    other = load_scenario("push", overrides=f"{{robot: {{model: {edited}}}}}")
    assert make_controller_plant(other) is not plant
    assert make_self_collision_model(edited, other.self_collision) is not collision
    assert make_controller_plant(other).num_positions() == plant.num_positions()
