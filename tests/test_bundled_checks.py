"""Every bundled scenario does what it is for: its declared checks pass on a full run.

Each scenario in models/scenarios declares ``checks:`` (docs/report.md); a full
run of it (``run_scenario`` without outputs: summary and verdicts only) must
pass every one.  A failure lists each failed check with the run's reason.
"""

import pytest

from drake_skin.run.simulation import run_scenario
from drake_skin.scenario import bundled_scenarios, load_scenario


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(bundled_scenarios()))
def test_the_bundled_scenario_passes_its_declared_checks(name):
    scenario = load_scenario(name)
    assert len(scenario.checks) >= 3, f"{name} declares only {len(scenario.checks)} checks"
    summary = run_scenario(scenario)
    failed = [f"{v['name']}: {v['reason']}" for v in summary["checks"] if not v["passed"]]
    assert not failed, f"{name}: " + "; ".join(failed)
    assert summary["checks_failed"] == 0
    assert len(summary["checks"]) == len(scenario.checks)
