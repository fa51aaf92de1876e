"""Typed mode commands reach the mode manager."""

import io

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_skin.controller.modes import ModeManager, SetMode
from drake_skin.controller.stage import StageSystem
from drake_skin.run.keyboard import KeyboardCommands, parse_command
from drake_skin.signals import Mode, SkinContacts
from drake_skin.skin.layout import load_skin_layout


def test_parse_lines():
    assert parse_command("push all") == (SetMode(Mode.PUSH, segments="all"),)
    assert parse_command("Pull arm_link3") == (SetMode(Mode.PULL, link="arm_link3"),)
    assert parse_command("obstacle 4 5") == (SetMode(Mode.OBSTACLE, segments=(4, 5)),)
    assert parse_command("close") == ("gripper_close",)
    assert parse_command("   ") == () and parse_command("help") == ()
    for bad, why in (("jump", "unknown command"), ("push arm_link99", "unknown link"),
                     ("push 99", "no segment"), ("push a b", "one link")):
        with pytest.raises(ValueError, match=why):
            parse_command(bad, links=("arm_link3", "platform"), ids=range(1, 46))


def test_typed_commands_change_the_modes():
    layout = load_skin_layout()
    builder = DiagramBuilder()
    keys = builder.AddSystem(KeyboardCommands(
        io.StringIO("pull arm_link3\nnonsense\n"), links=layout.link_names, ids=layout.ids,
        echo=io.StringIO()))
    modes = builder.AddSystem(StageSystem(ModeManager(layout)))
    builder.Connect(keys.commands_output, modes.GetInputPort("modes.command"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    modes.GetInputPort("skin.contacts").FixValue(modes.GetMyContextFromRoot(context),
                                                 SkinContacts.zeros(layout.num_segments))
    simulator.AdvanceTo(0.1)
    keys.push_line("close")
    simulator.AdvanceTo(0.2)
    current = modes.GetOutputPort("skin.modes").Eval(modes.GetMyContextFromRoot(context))
    on_link3 = np.array([link == "arm_link3" for link in layout.links])
    assert np.all(current[on_link3] == Mode.PULL)
    assert np.all(current[~on_link3] != Mode.PULL)
    behaviour = modes.GetOutputPort("behaviour.command").Eval(modes.GetMyContextFromRoot(context))
    assert behaviour.latest is not None and behaviour.latest.name == "gripper_close"
