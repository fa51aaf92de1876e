"""The tactile alphabet: double taps switch segments to Push and Pull.

    python3 diagrams/alphabet.py [DURATION]
"""

import sys

from drake_skin import load_scenario, run_scenario

scenario = load_scenario("alphabet")
if len(sys.argv) > 1:
    scenario.duration = float(sys.argv[1])
for event in run_scenario(scenario)["mode_events"]:
    print(f"{event['time']:6.3f} s  {event['kind']:<8} {event['segments']} {event['detail']}")
