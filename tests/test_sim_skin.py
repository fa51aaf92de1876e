"""End to end in simulation: the hand presses a segment; the mapper finds the touch.

hand → plant contact → simulated skin (true quad, noise, ADC) → CAN frames →
segment mapper (calibration) → contact point and force.
"""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_skin.scenario import load_scenario
from drake_skin.segment_mapper import SegmentMapper
from drake_skin.segments import contact_points
from drake_skin.signals import (
    ARM_SLICE,
    PORT_ARM_DESIRED_STATE,
    PORT_BASE_TWIST,
    PORT_GRIPPER_COMMAND,
    PORT_SKIN_FRAMES,
)
from drake_skin.sim_skin import SimSkinConfig, distort_quads
from drake_skin.skin_layout import SkinLayout
from drake_skin.station import build_station, initial_robot_positions, load_layout

SPOT = (0.4, 0.6)


def _press(segment_id: int, distortion: float, *, true_calibration: bool):
    scenario = load_scenario(overrides=f"""{{
        hand: {{enabled: true, script: [
            {{action: approach, segment: {segment_id}, lam: {SPOT[0]}, alpha: {SPOT[1]},
              duration: 0.3}},
            {{action: press, depth: 0.003, duration: 0.15}},
            {{action: hold, duration: 0.5}}]}},
        sim_skin: {{quad_distortion: {distortion}}}}}""")
    builder = DiagramBuilder()
    station = builder.AddSystem(build_station(scenario))
    q0 = initial_robot_positions(scenario)
    for port, value in ((PORT_ARM_DESIRED_STATE, np.concatenate([q0[ARM_SLICE], np.zeros(8)])),
                        (PORT_BASE_TWIST, np.zeros(2)), (PORT_GRIPPER_COMMAND, [0.06])):
        source = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(source.get_output_port(), station.GetInputPort(port))
    layout = load_layout(scenario)
    skin = station.GetSubsystemByName("sim_skin")
    if true_calibration:  # the mapper knows the skin's true voltage quads
        layout = SkinLayout(**{**layout.__dict__, "voltages": skin.true_voltages})
    mapper = builder.AddSystem(SegmentMapper(layout))
    builder.Connect(station.GetOutputPort(PORT_SKIN_FRAMES), mapper.frames_input)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.8)
    context = simulator.get_context()
    contacts = mapper.contacts_output.Eval(mapper.GetMyContextFromRoot(context))
    i = layout.index_of_id(segment_id)
    true_point, true_normal = contact_points(layout.corners[i], layout.normals[i], *SPOT,
                                             layout.bulge[i])
    return layout, i, contacts, true_point, true_normal


# A flat platform side, a curved upper-arm sector, a curved forearm sector, a gripper pad.
@pytest.mark.parametrize("segment_id", [3, 21, 33, 44])
def test_press_is_located_on_the_right_segment(segment_id):
    layout, i, contacts, true_point, true_normal = _press(segment_id, 0.15,
                                                          true_calibration=True)
    assert np.flatnonzero(contacts.active).tolist() == [i]  # that segment, and no other
    error = np.linalg.norm(contacts.point[i] - true_point)
    assert error < 5e-3
    force_dir = -contacts.force[i] / np.linalg.norm(contacts.force[i])
    angle = np.degrees(np.arccos(np.clip(force_dir @ true_normal, -1, 1)))
    assert angle < 10.0
    assert 1.0 < contacts.pressure[i] < 50.0


def test_nominal_calibration_of_a_distorted_skin_is_worse():
    # Recorded for the calibration issue: the error it must shrink.
    errors = {}
    for true_calibration in (True, False):
        layout, i, contacts, true_point, _ = _press(21, 0.15,
                                                    true_calibration=true_calibration)
        errors[true_calibration] = np.linalg.norm(contacts.point[i] - true_point)
    assert errors[True] < 2e-3
    assert errors[False] > 2 * errors[True]


def test_distorted_quads_are_valid_and_seeded():
    nominal = load_layout(load_scenario()).voltages
    a = distort_quads(nominal, 0.15, np.random.default_rng(3))
    b = distort_quads(nominal, 0.15, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    assert 0.05 < np.std(a - nominal) < 0.25
    assert SimSkinConfig().quad_distortion > 0
