"""``drake-skin scenarios [show NAME]``: list the bundled scenarios, or print one merged.

``scenarios`` lists the bundled scenarios, one line each.  ``scenarios show
NAME [--set YAML ...] [--scenario-name N] [--duration S] [--seed N]`` prints
the scenario a ``simulate`` with the same options would run: every layer
applied (the defaults, the file, the overrides, the options) and validated,
every field written out and file names made absolute, so the text loads back
to the same scenario (``load_scenario(FILE)``, or ``--set "$(...)"``).  Each run
keeps the same text as ``scenario.yaml`` in its output folder.
"""

from __future__ import annotations

import sys

from drake_skin.cli.simulate import add_scenario_options


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "scenarios", help="list the bundled scenarios, or show one with every layer applied",
        description="List the scenarios shipped in models/scenarios/; 'scenarios show NAME' "
                    "prints the merged scenario a run would use, as YAML.")
    p.set_defaults(handler=run_list)
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    show = actions.add_parser(
        "show", help="print the merged scenario (YAML) a run with these options would use",
        description="Print the scenario a 'drake-skin simulate' with these options would "
                    "run: every layer applied and validated, as YAML that loads back to it.")
    show.add_argument("scenario", nargs="?", default=None,
                      help="scenario YAML file or bundled name (default: embedded)")
    add_scenario_options(show)
    show.set_defaults(handler=run_show)


def run_list(args) -> int:
    from drake_skin.scenario import bundled_scenarios, load_scenario

    for name, path in bundled_scenarios().items():
        scenario = load_scenario(path)
        print(f"{name:<20} {scenario.description}")
    return 0


def run_show(args) -> int:
    from drake_skin.cli.simulate import load_for_run
    from drake_skin.run.scenario_yaml import scenario_yaml

    sys.stdout.write(scenario_yaml(load_for_run(args)))
    return 0
