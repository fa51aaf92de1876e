"""FusedStages: the stage table in one LeafSystem gives the stage diagram's numbers.

Each check runs against both forms of the same table, as one suite: the small
stages of ``test_stage``, and closed-loop scenarios in which every exported
output of the controller must agree bit for bit at every sampled tick.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource
from test_stage import Counter, Log

from drake_skin.controller.fused import FusedStages
from drake_skin.controller.stage import StageSystem, StageTable, build_stage_diagram
from drake_skin.run.builder import build_controller, build_diagram
from drake_skin.scenario import load_scenario

FORMS = ("stages", "fused")


def _toy_table() -> StageTable:
    table = StageTable()
    counter = table.add(Counter())
    log = table.add(Log())
    table.connect(counter, "count", log)
    table.export_input("u", (counter, "u"))
    table.export_input("gain", (counter, "gain"))
    for name in ("count", "scaled", "sum"):
        table.export_output(counter, name)
    table.export_all_outputs(log)
    return table


def _toy(form: str):
    table = _toy_table()
    if form == "stages":
        return build_stage_diagram(table, "toy")
    return FusedStages(table, name="toy")


@pytest.mark.parametrize("form", FORMS)
def test_the_small_stages_run_the_same_in_both_forms(form):
    builder = DiagramBuilder()
    toy = builder.AddSystem(_toy(form))
    source = builder.AddSystem(ConstantVectorSource([1.0, 0.5]))
    builder.Connect(source.get_output_port(), toy.GetInputPort("u"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(0.75)
    context = toy.GetMyContextFromRoot(simulator.get_context())
    assert toy.GetOutputPort("count").Eval(context)[0] == 8.0
    np.testing.assert_allclose(toy.GetOutputPort("sum").Eval(context), [8.0, 4.0])
    np.testing.assert_allclose(toy.GetOutputPort("scaled").Eval(context), [1.0, 0.5])
    assert toy.GetOutputPort("seen").Eval(context) == (-1.0, 0.0, 1.0, 2.0, 3.0)
    assert toy.GetOutputPort("ticks").Eval(context)[0] == 4.0
    # Only the output that reads an input feeds it through.
    u = toy.GetInputPort("u").get_index()
    assert toy.HasDirectFeedthrough(u, toy.GetOutputPort("scaled").get_index())
    assert not toy.HasDirectFeedthrough(u, toy.GetOutputPort("sum").get_index())


def test_the_fused_form_runs_stages_only():
    table = _toy_table()
    table.add(ConstantVectorSource([1.0]), name="source")
    with pytest.raises(TypeError, match="'source' is a ConstantVectorSource"):
        FusedStages(table)


def test_the_fused_form_is_one_leaf_system():
    controller = build_controller(load_scenario("push"), fused=True)
    assert [system.get_name() for system in controller.GetSystems()] == ["fused_stages"]
    stages = build_controller(load_scenario("push"))
    assert not any(isinstance(system, FusedStages) for system in stages.GetSystems())
    assert all(isinstance(system, StageSystem) for system in stages.GetSystems())
    names = [{p.get_name() for p in (c.get_output_port(i) for i in range(c.num_output_ports()))}
             for c in (controller, stages)]
    assert names[0] == names[1]


def _trace(scenario_name: str, form: str, duration: float) -> list[dict]:
    """Every exported controller output, sampled every 10 ms of a closed-loop run
    (numeric values as arrays, the others pickled: equal bits, equal bytes)."""
    fused = "true" if form == "fused" else "false"
    scenario = load_scenario(scenario_name, overrides=f"{{controller: {{fused: {fused}}}}}")
    built = build_diagram(scenario, monitors=False)
    controller = built.controller
    simulator = Simulator(built.diagram)
    simulator.Initialize()
    context = controller.GetMyContextFromRoot(simulator.get_context())
    samples = []
    for k in range(1, round(duration / 0.01) + 1):
        simulator.AdvanceTo(k * 0.01)
        sample = {}
        for i in range(controller.num_output_ports()):
            port = controller.get_output_port(i)
            value = port.Eval(context)
            sample[port.get_name()] = (value.copy() if isinstance(value, np.ndarray)
                                       else pickle.dumps(value))
        samples.append(sample)
    return samples


#: scenario, duration [s]: Push (self-collision on), the alphabet's taps, the
#: hand-over (the velocity sum), an autonomous motion with obstacle stop.
CLOSED_LOOPS = [
    pytest.param("push", 1.0, id="push"),
    pytest.param("alphabet", 2.0, id="alphabet", marks=pytest.mark.slow),
    pytest.param("grasp_handover", 5.0, id="grasp_handover", marks=pytest.mark.slow),
    pytest.param("obstacle", 1.0, id="obstacle"),
]


@pytest.mark.parametrize("name, duration", CLOSED_LOOPS)
def test_both_forms_give_the_same_numbers_in_closed_loop(name, duration):
    stages = _trace(name, "stages", duration)
    fused = _trace(name, "fused", duration)
    assert len(stages) == len(fused) and stages
    moved = False
    for k, (a, b) in enumerate(zip(stages, fused, strict=True)):
        assert a.keys() == b.keys()
        for port in a:
            if isinstance(a[port], np.ndarray):
                np.testing.assert_array_equal(a[port], b[port], err_msg=f"{port} at {k}")
            else:
                assert a[port] == b[port], f"{port} at sample {k}"
        moved |= bool(np.any(a["arm.desired_state"][8:] != 0.0))
        for port in ("skin.modes", "gripper.position_command"):
            moved |= bool(np.any(a[port] != stages[0][port]))
    assert moved, "the arm never moved and no mode changed: nothing was compared"
