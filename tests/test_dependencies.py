"""Every third-party module the code imports is declared in pyproject.toml.

The package's imports (at module level and inside functions) must come from
``[project] dependencies``; the tests', benchmarks' and examples' may also use
the ``test`` extra.  A module is mapped to the distribution that installs it
with ``importlib.metadata``, so ``import can`` needs ``python-can`` and
``import pydrake`` needs ``drake``.
"""

import ast
import importlib.metadata
import re
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _requirement_name(spec: str) -> str:
    return re.split(r"[\s<>=!~;\[]", spec, maxsplit=1)[0]


def _normalised(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _declared(*extras: str) -> set[str]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    specs = list(project["dependencies"])
    for extra in extras:
        specs += project["optional-dependencies"][extra]
    return {_normalised(_requirement_name(s)) for s in specs}


def _imported_modules(folder: Path) -> dict[str, str]:
    """Top-level module → the first file importing it (absolute imports only)."""
    found: dict[str, str] = {}
    for path in sorted(folder.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                found.setdefault(name.split(".")[0], str(path.relative_to(ROOT)))
    return found


def _undeclared(folder: str, declared: set[str], own: set[str]) -> list[str]:
    distributions = importlib.metadata.packages_distributions()
    problems = []
    for module, where in sorted(_imported_modules(ROOT / folder).items()):
        if module in sys.stdlib_module_names or module in own or module == "__future__":
            continue
        provided_by = {_normalised(d) for d in distributions.get(module, [])}
        if not provided_by & declared:
            problems.append(f"{where}: imports {module!r}, installed by "
                            f"{sorted(provided_by) or 'no distribution'}, not declared")
    return problems


#: Optional extras the package imports behind a one-line error when they are
#: missing (`drake-skin sweep --ray`).
OPTIONAL_EXTRAS = ("ray",)


def test_the_package_imports_only_declared_dependencies():
    assert _undeclared("drake_skin", _declared(*OPTIONAL_EXTRAS), {"drake_skin"}) == []


@pytest.mark.parametrize("folder", ["tests", "benchmarks", "diagrams"])
def test_tests_benchmarks_and_examples_import_only_declared_dependencies(folder):
    own = {"drake_skin", "benchmarks", "tests", "conftest"}
    own |= {p.stem for p in (ROOT / folder).rglob("*.py")}  # siblings imported by name
    own |= {p.name for p in (ROOT / folder).iterdir() if (p / "__init__.py").exists()}
    assert _undeclared(folder, _declared("test", *OPTIONAL_EXTRAS), own) == []


def test_the_check_sees_an_undeclared_import(tmp_path, monkeypatch):
    module = ROOT / "drake_skin"
    found = _imported_modules(module)
    assert {"pydrake", "numpy", "can", "scipy"} <= set(found)
    assert _undeclared("drake_skin", _declared(*OPTIONAL_EXTRAS) - {"scipy"},
                       {"drake_skin"}) == [
        f"{found['scipy']}: imports 'scipy', installed by ['scipy'], not declared"]
