"""The controller's stage table and the diagram built from it (one LeafSystem per stage)."""

from __future__ import annotations

import pytest
from pydrake.systems.framework import Diagram

from drake_skin.controller.pipeline import controller_table
from drake_skin.controller.stage import Stage, StageSystem
from drake_skin.errors import ConfigError
from drake_skin.run.builder import build_controller, make_controller_plant
from drake_skin.scenario import load_layout, load_scenario
from drake_skin.signals import (
    PORT_ARM_DESIRED_STATE,
    PORT_BASE_TWIST,
    PORT_GRIPPER_COMMAND,
    PORT_MODES_COMMAND,
    PORT_ROBOT_STATE,
    PORT_SKIN_FRAMES,
)

#: The stages every controller has, in the table's order.
CORE = ["segment_mapper", "mode_manager", "wrench_aggregator", "jacobian_transpose",
        "autonomous_motion", "environment_model", "reactive_controller", "gripper_behaviour"]
#: ... and the self-collision ones (on by default), where they stand.
DEFAULT = [*CORE[:3], "self_collision_wrenches", *CORE[3:], "self_collision_guard"]
#: Without self-collision avoidance.
NO_SELF_COLLISION = "{self_collision: {enabled: false}}"


def _subsystems(diagram: Diagram) -> dict:
    return {system.get_name(): system for system in diagram.GetSystems()}


def test_the_default_controller_is_one_leaf_system_per_stage():
    scenario = load_scenario("push")
    controller = build_controller(scenario)
    systems = _subsystems(controller)
    assert list(systems) == DEFAULT
    assert all(isinstance(system, StageSystem) for system in systems.values())
    assert [controller.get_input_port(i).get_name()
            for i in range(controller.num_input_ports())] == [
        PORT_SKIN_FRAMES, PORT_ROBOT_STATE, PORT_MODES_COMMAND]
    outputs = {controller.get_output_port(i).get_name()
               for i in range(controller.num_output_ports())}
    assert {PORT_ARM_DESIRED_STATE, PORT_BASE_TWIST, PORT_GRIPPER_COMMAND} <= outputs
    assert "gripper.request" not in outputs and "modes.motion" not in outputs


def test_self_collision_and_the_handover_add_their_stages():
    assert list(_subsystems(build_controller(load_scenario(
        "push", overrides=NO_SELF_COLLISION)))) == CORE
    scenario = load_scenario("push", overrides="{autonomy: {handover: {enabled: true}}}")
    controller = build_controller(scenario)
    systems = _subsystems(controller)
    assert set(systems) == {*CORE, "self_collision_wrenches", "self_collision_guard",
                            "handover", "autonomy_sum"}
    assert all(isinstance(system, StageSystem) for system in systems.values())
    # The controller's autonomy velocity is the sum of the autonomy's and the hand-over's.
    assert systems["autonomy_sum"].stage.inputs[0].size == 10
    # The guard's commands leave the controller, not the P-controller's.
    guard = systems["self_collision_guard"]
    ctrl = systems["reactive_controller"]
    assert guard.HasInputPort(PORT_ARM_DESIRED_STATE) and ctrl.HasOutputPort(PORT_BASE_TWIST)
    assert controller.HasOutputPort("self_collision.status")
    assert controller.HasOutputPort("self_collision.distance")


def test_the_table_lists_stages_with_their_connections():
    scenario = load_scenario("push", overrides=NO_SELF_COLLISION)
    table = controller_table(scenario, load_layout(scenario), make_controller_plant(scenario))
    assert list(table.systems) == CORE
    assert all(isinstance(stage, Stage) for stage in table.systems.values())
    for source, output, destination, input_name in table.connections:
        assert any(spec.name == output for spec in table.systems[source].outputs), output
        assert any(spec.name == input_name for spec in table.systems[destination].inputs)
    # Every stage input is connected, exported or optional.
    fed = {(d, i) for _, _, d, i in table.connections}
    fed |= {port for ports in table.inputs.values() for port in ports}
    for name, stage in table.systems.items():
        for spec in stage.inputs:
            assert spec.optional or (name, spec.name) in fed, (name, spec.name)


def test_the_table_needs_a_collision_model_when_self_collision_is_on():
    scenario = load_scenario("push")
    with pytest.raises(ValueError, match="collision_model"):
        controller_table(scenario, load_layout(scenario), make_controller_plant(scenario))


def test_a_phase_naming_an_unknown_motion_is_refused():
    scenario = load_scenario("push", overrides=(
        "{modes: {phases: [{name: go, start: 0.0, motion: nowhere}]}}"))
    with pytest.raises(ConfigError, match="names motion 'nowhere'"):
        build_controller(scenario)
