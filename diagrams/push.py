"""Push: a finger presses the upper arm from the side and advances; the arm evades.

    python3 diagrams/push.py [DURATION]
"""

import sys

import numpy as np
from pydrake.systems.analysis import Simulator

from drake_skin import build_diagram, load_scenario

scenario = load_scenario("push")
if len(sys.argv) > 1:
    scenario.duration = float(sys.argv[1])
built = build_diagram(scenario)
simulator = Simulator(built.diagram)
peak = 0.0
for t in np.arange(0.05, scenario.duration + 1e-9, 0.05):
    simulator.AdvanceTo(t)
    contacts = built.diagram.GetOutputPort("skin.contacts").Eval(simulator.get_context())
    peak = max(peak, contacts.pressure.max())
q = built.diagram.GetOutputPort("robot.state_measured").Eval(simulator.get_context())
print(f"peak pressure {peak:.1f} N; arm_joint1 {q[3]:+.3f} rad, base yaw {q[2]:+.3f} rad")
