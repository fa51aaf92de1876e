"""The stage protocol's adapter (StageSystem) and stage tables, on small stages."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_skin.controller.stage import (
    UNCHANGED,
    Input,
    Output,
    Stage,
    StageSystem,
    StageTable,
    Var,
    build_stage_diagram,
)


class Counter(Stage):
    """A numeric stage: counts ticks and sums its input; an output that reads it."""

    name = "counter"

    def __init__(self, period=0.1):
        self.period = period
        self.inputs = (Input("u", size=2), Input("gain", size=1, optional=True))
        self.state = (Var("count", np.zeros(1)), Var("sum", np.zeros(2)))
        self.outputs = (Output("count", state="count"),
                        Output("scaled", size=2, reads=("u", "gain"), calc=self._scaled),
                        Output("sum", size=2, calc=lambda state, inputs, out: state["sum"]))
        self.updates = 0

    def _scaled(self, state, inputs, out):
        gain = inputs["gain"]
        out[:] = inputs["u"] * (1.0 if gain is None else gain[0])

    def update(self, t, state, inputs):
        self.updates += 1
        state["count"][0] += 1.0
        state["sum"] = state["sum"] + inputs["u"]


class Log(Stage):
    """An object stage: keeps a tuple of the counts it saw (copy-on-write)."""

    name = "log"
    period = 0.1

    def __init__(self):
        self.inputs = (Input("count", size=1),)
        self.state = (Var("seen", ()), Var("ticks", np.zeros(1)))
        self.outputs = (Output("seen", model=(), calc=lambda state, inputs, out: state["seen"]),
                        Output("ticks", state="ticks"))

    def update(self, t, state, inputs):
        count = float(inputs["count"][0])
        if count > 3:
            return UNCHANGED
        state["seen"] = (*state["seen"], count)
        state["ticks"][0] += 1.0
        return None

    def initialize(self, state, inputs):
        state["seen"] = (-1.0,)


def test_a_numeric_stage_gets_a_discrete_update_and_its_ports():
    system = StageSystem(Counter())
    assert system.get_name() == "counter"
    assert system.num_input_ports() == 2 and system.num_output_ports() == 3
    context = system.CreateDefaultContext()
    assert context.num_abstract_states() == 0 and context.num_discrete_state_groups() == 2
    system.GetInputPort("u").FixValue(context, [1.0, 2.0])
    update = system.EvalUniquePeriodicDiscreteUpdate(context)
    np.testing.assert_array_equal(update.get_vector(0).value(), [1.0])
    np.testing.assert_array_equal(update.get_vector(1).value(), [1.0, 2.0])
    # The optional input unconnected reads None; connected, it is used.
    np.testing.assert_array_equal(system.GetOutputPort("scaled").Eval(context), [1.0, 2.0])
    system.GetInputPort("gain").FixValue(context, [3.0])
    np.testing.assert_array_equal(system.GetOutputPort("scaled").Eval(context), [3.0, 6.0])


def test_outputs_feed_through_only_the_inputs_they_read():
    system = StageSystem(Counter())
    u = system.GetInputPort("u").get_index()
    scaled = system.GetOutputPort("scaled").get_index()
    assert system.HasDirectFeedthrough(u, scaled)
    for name in ("count", "sum"):
        assert not system.HasDirectFeedthrough(u, system.GetOutputPort(name).get_index())


def test_an_object_stage_gets_an_unrestricted_update_and_initialization():
    builder = DiagramBuilder()
    counter = builder.AddSystem(StageSystem(Counter()))
    log = builder.AddSystem(StageSystem(Log()))
    source = builder.AddSystem(ConstantVectorSource([1.0, 0.5]))
    builder.Connect(source.get_output_port(), counter.GetInputPort("u"))
    builder.Connect(counter.GetOutputPort("count"), log.GetInputPort("count"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(0.75)  # ticks at 0, 0.1, ..., 0.7: 8
    root = simulator.get_context()
    state = counter.state_of(root)
    assert state["count"][0] == 8.0
    np.testing.assert_allclose(state["sum"], [8.0, 4.0])
    # The log saw the counts of the ticks before its own (both update at once),
    # after its initialization, and stopped storing once past 3 (UNCHANGED).
    seen = log.GetOutputPort("seen").Eval(log.GetMyContextFromRoot(root))
    assert seen == (-1.0, 0.0, 1.0, 2.0, 3.0)
    assert log.state_of(root)["ticks"][0] == 4.0


def test_a_stage_with_a_period_must_have_an_update():
    class NoUpdate(Stage):
        period = 0.1
        state = (Var("x", np.zeros(1)),)

    system = StageSystem(NoUpdate())
    with pytest.raises(NotImplementedError, match="NoUpdate has a period but no update"):
        system.EvalUniquePeriodicDiscreteUpdate(system.CreateDefaultContext())


def test_a_table_builds_the_diagram_it_lists():
    table = StageTable()
    counter = table.add(Counter())
    log = table.add(Log(), name="the_log")
    table.connect(counter, "count", log)
    table.export_input("u", (counter, "u"))
    table.export_output(counter, "scaled", "scaled_u")
    table.export_all_outputs(log)
    diagram = build_stage_diagram(table, "toy")
    assert diagram.get_name() == "toy"
    assert [diagram.get_input_port(i).get_name()
            for i in range(diagram.num_input_ports())] == ["u"]
    assert [diagram.get_output_port(i).get_name()
            for i in range(diagram.num_output_ports())] == ["scaled_u", "seen", "ticks"]
    assert diagram.GetSubsystemByName("the_log").stage is table.systems["the_log"]
    with pytest.raises(ValueError, match="two systems named 'counter'"):
        table.add(Counter())
