"""The whole diagram: station + controller (+ sim hand, obstacles, visualization).

``build_diagram(scenario)`` is the one call a user needs; it returns a
:class:`BuiltDiagram` with the diagram and handles to its main parts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_skin.scenario import Scenario
from drake_skin.signals import (
    ARM_SLICE,
    PORT_ARM_DESIRED_STATE,
    PORT_BASE_TWIST,
    PORT_GRIPPER_COMMAND,
    PORT_ROBOT_STATE,
)
from drake_skin.station import build_station, initial_robot_positions, station_plant


@dataclass
class BuiltDiagram:
    """A built diagram and the handles a user or a test needs."""

    diagram: Diagram
    station: Diagram
    plant: MultibodyPlant
    scenario: Scenario
    monitors: dict = field(default_factory=dict)

    def collect_metrics(self, context: Context) -> dict:
        """Outcome metrics gathered by the diagram's monitors (for summary.json)."""
        metrics = {}
        for name, monitor in self.monitors.items():
            metrics[name] = monitor.metrics(monitor.GetMyContextFromRoot(context))
        return metrics


def build_diagram(scenario: Scenario, *, meshcat=None) -> BuiltDiagram:
    """Station plus a command source that holds the initial pose."""
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", build_station(scenario, meshcat=meshcat))
    q0 = initial_robot_positions(scenario)
    hold_arm = builder.AddNamedSystem(
        "hold_arm", ConstantVectorSource(np.concatenate([q0[ARM_SLICE], np.zeros(8)])))
    hold_base = builder.AddNamedSystem("hold_base", ConstantVectorSource(np.zeros(2)))
    hold_gripper = builder.AddNamedSystem(
        "hold_gripper", ConstantVectorSource([scenario.robot.gripper_opening]))
    builder.Connect(hold_arm.get_output_port(), station.GetInputPort(PORT_ARM_DESIRED_STATE))
    builder.Connect(hold_base.get_output_port(), station.GetInputPort(PORT_BASE_TWIST))
    builder.Connect(hold_gripper.get_output_port(), station.GetInputPort(PORT_GRIPPER_COMMAND))
    builder.ExportOutput(station.GetOutputPort(PORT_ROBOT_STATE), PORT_ROBOT_STATE)
    diagram = builder.Build()
    diagram.set_name("drake_skin")
    return BuiltDiagram(diagram=diagram, station=station, plant=station_plant(station),
                        scenario=scenario)
