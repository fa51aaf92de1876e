"""The package's layers (docs/architecture.md): no module imports a higher layer, no cycle.

Every ``import`` counts, at module level or inside a function; only
``if TYPE_CHECKING:`` blocks are left out (annotations do not run).
"""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "drake_skin"

#: Layer of each top-level part of the package, bottom (0) to top.  scenario.py
#: sits above the controller's stages and below the station, which reads it.
LAYERS = {
    "errors": 0, "signals": 0, "jit": 0, "resources": 0, "checks": 0, "iso15066": 0,
    "expectations": 0,
    "model": 1, "skin": 2, "bus": 3, "controller": 4, "scenario": 5, "scenario_reference": 5,
    "station": 6, "visualization": 7, "calibration": 8, "run": 8, "sweep": 9, "cli": 10,
    "__init__": 11, "__main__": 11,
}


def _modules() -> dict[str, Path]:
    found = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        if "models" in parts:
            continue
        name = ".".join(("drake_skin", *parts)).removesuffix(".__init__")
        found[name] = path
    return found


def _imports(path: Path, known: set[str]) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    skipped = {id(n) for node in ast.walk(tree)
               if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
               for n in ast.walk(node)}
    out = set()
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        out |= {n for n in names if n in known}
    return out


def _layer(module: str) -> int:
    parts = module.split(".")
    return LAYERS[parts[1] if len(parts) > 1 else "__init__"]


def _is_config(module: str) -> bool:
    """A settings module (``config.py``, ``*_config.py``): dataclasses that import no systems."""
    last = module.rsplit(".", 1)[-1]
    return last == "config" or last.endswith("_config")


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {m: _imports(p, set(modules)) - {m} for m, p in modules.items()}


def test_every_part_of_the_package_has_a_layer():
    assert {m.split(".")[1] for m in _modules() if m != "drake_skin"} <= set(LAYERS)


def test_no_module_imports_a_higher_layer():
    # scenario.py composes the stages' settings: it may import any settings module.
    upward = [f"{m} imports {t}" for m, targets in sorted(_graph().items())
              for t in sorted(targets) if _layer(t) > _layer(m)
              and not (m == "drake_skin.scenario" and _is_config(t))]
    assert upward == []


def test_no_import_cycle():
    graph = _graph()
    cycles, state = [], {}

    def visit(node, path):
        state[node] = "open"
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                cycles.append(" -> ".join(path[path.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert cycles == []


#: Drake calls whose port-name argument must be a drake_skin.signals PORT_ constant.
_PORT_CALLS = {"DeclareVectorInputPort": 0, "DeclareVectorOutputPort": 0,
               "DeclareAbstractInputPort": 0, "DeclareAbstractOutputPort": 0,
               "GetInputPort": 0, "GetOutputPort": 0, "ExportInput": 1, "ExportOutput": 1}


def test_port_names_are_signals_constants():
    # The name argument of ExportInput / ExportOutput is the second; of the others the first.
    bare = set()
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr in _PORT_CALLS
                    and len(node.args) > _PORT_CALLS[node.func.attr]):
                name = node.args[_PORT_CALLS[node.func.attr]]
                if (isinstance(name, ast.Constant) and isinstance(name.value, str)
                        and "." in name.value):
                    bare.add((path.relative_to(PACKAGE).as_posix(), name.value))
    assert bare == set()
