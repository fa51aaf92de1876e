"""Scenario loading: layers, bundled names, and one-line errors naming the field."""

from pathlib import Path

import pytest
from support.refusal import assert_refused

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


def test_relative_paths_resolve_against_the_folder_of_the_layer_that_set_them(
        tmp_path, monkeypatch):
    from drake_skin.resources import MODELS_DIR
    from drake_skin.scenario import resolve_model_path

    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "robot.sdf").write_text((MODELS_DIR / "sdf" / "robot.sdf").read_text())
    (tmp_path / "layout.yaml").write_text((MODELS_DIR / "skin" / "layout.yaml").read_text())
    f = folder / "s.yaml"
    f.write_text("robot: {model: robot.sdf}\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    scenario = load_scenario(f)
    assert resolve_model_path(scenario.robot.model) == folder / "robot.sdf"
    # A path the file did not set keeps the embedded default: the bundled file.
    assert resolve_model_path(scenario.robot.skin_layout) == MODELS_DIR / "skin" / "layout.yaml"
    # Overrides resolve against the current folder.
    monkeypatch.chdir(tmp_path)
    scenario = load_scenario(f, overrides="{robot: {skin_layout: layout.yaml}}")
    assert resolve_model_path(scenario.robot.skin_layout) == tmp_path / "layout.yaml"
    assert resolve_model_path(scenario.robot.model) == folder / "robot.sdf"
    # The file's own folder, not the current one: the same name here is missing there.
    f.write_text("robot: {skin_layout: layout.yaml}\n")
    with pytest.raises(ConfigError, match="skin_layout"):
        load_scenario(f)


def test_bundled_data_comes_from_the_package():
    import drake_skin
    from drake_skin.resources import MODELS_DIR, SCENARIOS_DIR

    package = Path(drake_skin.__file__).resolve().parent
    assert MODELS_DIR.resolve().is_relative_to(package.parent)
    assert (MODELS_DIR / "sdf" / "robot.sdf").is_file()
    assert set(bundled_scenarios()) == {p.stem for p in SCENARIOS_DIR.glob("*.yaml")}
    assert "push" in bundled_scenarios()


@pytest.mark.parametrize("override, message", [
    ("{controller: {period: 0.0015}}",
     "controller.period: must be a whole multiple of plant_config.time_step (0.001 s)"),
    ("{controller: {period: 0.002}, mapper: {period: 0.001}}",
     "mapper.period: must be a whole multiple of controller.period (0.002 s)"),
    ("{autonomy: {environment: {update_period: 0.0125}}}",
     "autonomy.environment.update_period: must be a whole multiple of controller.period"),
    ("{self_collision: {query_period: 0.0005}}",
     "self_collision.query_period: must be a whole multiple of controller.period"),
    ("{sim_skin: {min_interval: 0.0105}}",
     "sim_skin.min_interval: must be a whole multiple of sim_skin.period (0.001 s)"),
    ("{hardware: {interface: {period: 0.0125}}}",
     "hardware.interface.period: must be a whole multiple of controller.period"),
])
def test_periods_are_whole_multiples_of_their_tick(override, message):
    assert assert_refused(override, message, "push").startswith(f"<overrides>: {message}")


def test_whole_multiples_pass():
    scenario = load_scenario("push", overrides=(
        "{controller: {period: 0.002}, mapper: {period: 0.004}, modes: {period: 0.002}, "
        "autonomy: {period: 0.002}, self_collision: {query_period: 0.002}}"))
    assert scenario.mapper.period == 0.004


@pytest.mark.parametrize("override, message", [
    ("{controller: {gripper_initial_gap: 0.5}}",
     "controller.gripper_initial_gap: must lie in [gripper_gap_min, gripper_gap_max]"),
    ("{controller: {gripper_gap_min: 0.2, gripper_gap_max: 0.1}}",
     "controller.gripper_gap_min: must be <= gripper_gap_max (0.1)"),
    ("{controller: {arm_gain: [1, 2]}}",
     "controller.arm_gain: needs 1 value (for every joint) or 8, got 2"),
    ("{mapper: {off_threshold: 2.0}}", "mapper.off_threshold: must be <= on_threshold"),
    ("{self_collision: {d_min: 0.1}}", "self_collision.d_min: must not exceed d_influence"),
])
def test_inconsistent_limits_are_refused_at_load(override, message):
    with pytest.raises(ConfigError) as info:
        load_scenario(None, overrides=override)
    assert str(info.value).startswith(f"<overrides>: {message}")


def test_a_validation_error_names_the_layer_that_set_the_field(tmp_path):
    layers = ["{duration: 1}", "{controller: {arm_gain: [-5]}}", "{mapper: {period: 0.002}}"]
    with pytest.raises(ConfigError, match=r"^<overrides 2>: controller\.arm_gain\[0\]: "):
        load_scenario("push", overrides=layers)
    with pytest.raises(ConfigError, match=r"^--set 2: controller\.arm_gain\[0\]: "):
        load_scenario("push", overrides=layers, override_names=["--set 1", "--set 2",
                                                                "--set 3"])
    # A later layer that sets the field again takes the blame; a list counts as a whole.
    with pytest.raises(ConfigError, match=r"^<overrides 2>: obstacles\[0\]\.size\[2\]: must be "):
        load_scenario(None, overrides=["{obstacles: [{size: [1, 1, 1]}]}",
                                       "{obstacles: [{size: [1, 1, -1]}]}", "{duration: 2}"])
    # A field no override touched: the file is named.
    f = tmp_path / "mine.yaml"
    f.write_text("controller: {gripper_initial_gap: 0.5}\n")
    with pytest.raises(ConfigError, match=rf"^{f}: controller\.gripper_initial_gap: "):
        load_scenario(f, overrides=["{duration: 1}"])
