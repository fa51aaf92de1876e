"""``drake-skin diagram [SCENARIO] --out FILE.svg``: render a diagram with Graphviz."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from drake_skin.errors import ConfigError


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "diagram", help="render the diagram of a scenario as SVG (needs Graphviz dot)",
        description="Build a scenario's diagram and render it with Graphviz.")
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario YAML file or bundled name (default: embedded)")
    p.add_argument("--out", type=Path, required=True, help="output file (.svg, .png or .dot)")
    p.add_argument("--part", choices=("all", "controller", "station"), default="all",
                   help="which diagram to draw (default: the whole one)")
    p.add_argument("--depth", type=int, default=1,
                   help="how many levels of sub-diagrams to expand (default: 1)")
    p.set_defaults(handler=run)


def render(diagram, out: Path, *, depth: int = 1) -> Path:
    """Write ``diagram`` to ``out`` (format from its suffix: svg, png, or dot)."""
    dot_text = diagram.GetGraphvizString(max_depth=depth)
    out.parent.mkdir(parents=True, exist_ok=True)
    fmt = out.suffix.lstrip(".").lower()
    if fmt == "dot":
        out.write_text(dot_text)
        return out
    if fmt not in ("svg", "png", "pdf"):
        raise ConfigError("the output must end in .svg, .png, .pdf or .dot", where=str(out))
    dot = shutil.which("dot")
    if dot is None:
        raise ConfigError("Graphviz 'dot' is not installed (apt-get install graphviz)",
                          where=str(out))
    subprocess.run([dot, f"-T{fmt}", "-o", str(out)], input=dot_text.encode(), check=True)
    return out


def run(args) -> int:
    from drake_skin.run.builder import build_controller, build_diagram
    from drake_skin.scenario import load_scenario
    from drake_skin.station.build import build_station

    if args.out.suffix.lower() not in (".svg", ".png", ".pdf", ".dot"):
        raise ConfigError("the output must end in .svg, .png, .pdf or .dot", where=str(args.out))
    scenario = load_scenario(args.scenario)
    if args.part == "controller":
        diagram = build_controller(scenario)
    elif args.part == "station":
        diagram = build_station(scenario)
    else:
        diagram = build_diagram(scenario).diagram
    print(f"wrote {render(diagram, args.out, depth=args.depth)}")
    return 0
