"""``drake-skin scenarios``: list the bundled scenarios, one line each."""

from __future__ import annotations


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser("scenarios", help="list the bundled scenarios",
                              description="List the scenarios shipped in models/scenarios/.")
    p.set_defaults(handler=run)


def run(args) -> int:
    from drake_skin.scenario import bundled_scenarios, load_scenario

    for name, path in bundled_scenarios().items():
        scenario = load_scenario(path)
        print(f"{name:<20} {scenario.description}")
    return 0
