"""Scenario loading: layers, bundled names, and one-line errors naming the field."""

import pytest

from drake_skin.errors import ConfigError
from drake_skin.scenario import Scenario, bundled_scenarios, load_scenario


def test_defaults_load_without_a_file():
    scenario = load_scenario()
    assert scenario.plant_config.time_step == pytest.approx(1e-3)
    assert scenario.plant_config.discrete_contact_approximation == "lagged"
    assert len(scenario.robot.arm_positions) == 8


def test_overrides_apply_last_and_do_not_mutate_defaults(tmp_path):
    base = Scenario()
    f = tmp_path / "s.yaml"
    f.write_text("name: mine\nduration: 3.0\nrobot: {gripper_opening: 0.04}\n")
    scenario = load_scenario(f, overrides="{duration: 0.5}", defaults=base)
    assert scenario.name == "mine"
    assert scenario.duration == 0.5
    assert scenario.robot.gripper_opening == 0.04
    assert base.duration == Scenario().duration and base.robot.gripper_opening == 0.06


def test_named_child_scenario(tmp_path):
    f = tmp_path / "many.yaml"
    f.write_text("a: {duration: 1.5}\nb: {duration: 2.5}\n")
    assert load_scenario(f, scenario_name="b").duration == 2.5
    with pytest.raises(ConfigError, match="no scenario named 'c'"):
        load_scenario(f, scenario_name="c")


@pytest.mark.parametrize("text, field", [
    ("bogus: 1\n", "bogus"),
    ("duration: -2\n", "duration"),
    ("robot: {arm_positions: [0, 1]}\n", "arm_positions"),
    ("robot: {base_pose: [0, 0]}\n", "base_pose"),
    ("plant_config: {time_step: 0.0}\n", "time_step"),
    ("plant_config: {discrete_contact_approximation: tamsi}\n", "discrete_contact_approximation"),
    ("obstacles: [{name: a, size: [1, 2]}]\n", "size"),
    ("obstacles: [{name: a}, {name: a}]\n", "name"),
    ("robot: {model: missing.sdf}\n", "model"),
])
def test_bad_files_name_file_and_field(tmp_path, text, field):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_scenario(f)
    message = str(info.value)
    assert str(f) in message and field in message
    assert "\n" not in message


def test_missing_file_is_a_config_error():
    with pytest.raises(ConfigError, match="file not found"):
        load_scenario("/nonexistent/scenario.yaml")


def test_bundled_scenarios_all_load():
    for name, path in bundled_scenarios().items():
        scenario = load_scenario(path)
        assert scenario.description, name
        assert load_scenario(name).name == scenario.name
