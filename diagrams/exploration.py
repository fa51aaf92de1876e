"""Exploration: the forearm probes a box; the contacts build a surface model.

    python3 diagrams/exploration.py [DURATION] [OUT_DIR]
"""

import sys

from drake_skin import load_scenario, run_scenario

scenario = load_scenario("exploration")
if len(sys.argv) > 1:
    scenario.duration = float(sys.argv[1])
out = sys.argv[2] if len(sys.argv) > 2 else "out/exploration"
summary = run_scenario(scenario, out)
print(summary["environment_model"], "->", [f for f in summary["files"] if f.endswith(".ply")])
