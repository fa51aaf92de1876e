"""Grasp and hand-over: taps on the pads close the gripper on a bar; the robot
wriggles it; the user wriggles it back; the gripper opens.

    python3 diagrams/grasp_handover.py [DURATION]
"""

import sys

from drake_skin import load_scenario, run_scenario

scenario = load_scenario("grasp_handover")
if len(sys.argv) > 1:
    scenario.duration = float(sys.argv[1])
summary = run_scenario(scenario)
for event in summary.get("handover_events", []):
    print(event)
