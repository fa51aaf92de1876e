"""Pull: segment 24 in Pull mode follows a slowly retracting finger.

    python3 diagrams/pull.py [DURATION]
"""

import sys

from drake_skin import load_scenario, run_scenario

scenario = load_scenario("pull")
if len(sys.argv) > 1:
    scenario.duration = float(sys.argv[1])
summary = run_scenario(scenario)
seg = summary["metrics"]["contact"]["segments"]["24"]
print(f"segment 24: in contact {seg['contact_time_s']:.2f} s, "
      f"peak pressure {seg['peak_pressure']:.2f} N")
