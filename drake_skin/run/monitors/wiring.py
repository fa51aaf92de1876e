"""The standard monitors of a run, wired into a diagram: :func:`add_monitors`.

Which monitors a run gets, which station or controller output feeds each input,
and which of them one :class:`~drake_skin.run.monitors.sampler.MonitorSampler`
samples (the others are systems of their own);
``BuiltDiagram.collect_metrics`` gathers their metrics for ``summary.json``.
The same monitors run on the simulated and on the hardware station; on the
latter, which has no simulated skin, the contact and segment-motion monitors
take the touch from the mapper (``truth=False``).
"""

from __future__ import annotations

from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

from drake_skin.run.monitors.base_motion import BaseMotionMonitor
from drake_skin.run.monitors.contact import ContactMonitor
from drake_skin.run.monitors.counters import CounterMonitor
from drake_skin.run.monitors.joint_limits import JointLimitMonitor
from drake_skin.run.monitors.monitor import Monitor
from drake_skin.run.monitors.sampler import MonitorSampler
from drake_skin.run.monitors.segment_motion import SegmentMotionMonitor, hand_spots
from drake_skin.run.monitors.self_collision import SelfCollisionMonitor
from drake_skin.run.monitors.task import TaskMonitor
from drake_skin.signals import (
    PORT_CONTROLLER_STATUS,
    PORT_ROBOT_STATE,
    PORT_SELF_COLLISION_STATUS,
    PORT_SIM_BODY_POSES,
    PORT_SKIN_CONTACTS,
    PORT_SKIN_DIAGNOSTICS,
    PORT_SKIN_STATE,
    PORT_SKIN_TRUTH,
    PORT_TASK_STATUS,
)
from drake_skin.skin.layout import SkinLayout
from drake_skin.station.sim_skin import truth_offsets

__all__ = ["add_monitors"]


def add_monitors(builder: DiagramBuilder, *, station: Diagram, controller: Diagram,
                 plant: MultibodyPlant, layout: SkinLayout, scenario) -> dict[str, Monitor]:
    """Add the standard monitors of a run to ``builder``; return them by name.

    ``station`` and ``controller`` are subsystems already in ``builder``;
    ``plant`` is a plant of the robot (the station's, or the controller's on
    hardware): the joint limits and the segment links' kinematics.  A station
    without ``sim.skin_truth`` (the hardware station) gets the contact and
    segment-motion monitors with ``truth=False``: the touch is the mapper's
    ``skin.contacts``, and the contact metrics have no true force.  A monitor
    whose inputs the station does not export is left out.
    The monitors sample every control period, all in one :class:`MonitorSampler`
    (system ``monitor_sampler``); the counters and the self-collision monitor
    (the latter when the controller has the guard) are systems of their own
    (``monitor_counters``, ``monitor_self_collision``, ``monitor_task``, no event).  The
    segment-motion monitor tracks the spots the scenario's hand script touches
    (:func:`hand_spots`); if the compiled kinematics cannot follow its links it
    samples itself from ``sim.body_poses`` (system ``monitor_segment_motion``).
    """
    period = float(scenario.controller.period)
    truth = station.HasOutputPort(PORT_SKIN_TRUTH)
    monitors: dict[str, Monitor] = {
        "contact": ContactMonitor(layout, period=period, truth=truth),
        "joint_limits": JointLimitMonitor.from_plant(plant, period=period),
        "base": BaseMotionMonitor(period=period),
        "counters": CounterMonitor(layout.num_segments),
        "self_collision": SelfCollisionMonitor(),
        "task": TaskMonitor(),
    }
    spots = hand_spots(scenario.hand)
    if spots:
        monitors["segment_motion"] = SegmentMotionMonitor(plant, layout, spots, period=period,
                                                          truth=truth)
    sources = {PORT_SKIN_TRUTH: station, PORT_SIM_BODY_POSES: station, PORT_ROBOT_STATE: station,
               PORT_SKIN_CONTACTS: controller, PORT_SKIN_DIAGNOSTICS: controller,
               PORT_CONTROLLER_STATUS: controller, PORT_SELF_COLLISION_STATUS: controller,
               PORT_TASK_STATUS: controller}

    def connect(system: LeafSystem) -> None:
        for i in range(system.num_input_ports()):
            port = system.get_input_port(i)
            builder.Connect(sources[port.get_name()].GetOutputPort(port.get_name()), port)

    def available(names) -> bool:
        return all(sources[name].HasOutputPort(name) for name in names)

    added: dict[str, Monitor] = {}
    sampled: list[Monitor] = []
    for name, monitor in monitors.items():
        inputs = [monitor.get_input_port(i).get_name() for i in range(monitor.num_input_ports())]
        alone = isinstance(monitor, CounterMonitor | SelfCollisionMonitor | TaskMonitor) or (
            isinstance(monitor, SegmentMotionMonitor)
            and (monitor.tree is None or not available([PORT_ROBOT_STATE])))
        if isinstance(monitor, SegmentMotionMonitor) and not alone:
            # Sampled, it computes the link poses from the robot's q: no sim.body_poses.
            inputs = [PORT_ROBOT_STATE if n == PORT_SIM_BODY_POSES else n for n in inputs]
        if not available(inputs):
            continue  # e.g. a station without the sim.* ports: skip what it cannot feed
        added[name] = monitor
        if alone:
            builder.AddNamedSystem(f"monitor_{name}", monitor)
            connect(monitor)
        else:
            sampled.append(monitor)
    if sampled:
        # The skin truth as numbers when the station has them (no Python object a tick).
        skin_state = None
        if station.HasOutputPort(PORT_SKIN_STATE):
            skin_state = (station.GetOutputPort(PORT_SKIN_STATE).size(),
                          truth_offsets(layout.num_segments))
            sources[PORT_SKIN_STATE] = station
        connect(builder.AddNamedSystem("monitor_sampler", MonitorSampler(
            sampled, period=period, skin_state=skin_state)))
    return added
