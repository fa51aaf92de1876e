"""Obstacle Detection: the arm swings into a pillar, stops, reverses and pauses.

    python3 diagrams/obstacle.py [DURATION]
"""

import sys

from drake_skin import load_scenario, run_scenario

scenario = load_scenario("obstacle")
if len(sys.argv) > 1:
    scenario.duration = float(sys.argv[1])
summary = run_scenario(scenario)
for event in summary.get("autonomy_events", []):
    print(event)
print("peak force", summary["metrics"]["contact"]["peak_contact_force"])
