"""The package's data files: robot model, skin layout, alphabet, DBC, scenarios.

They live in ``drake_skin/models/`` of an installed package (package data; in
the repository that folder is a link to the top-level ``models/``) and are
found through :mod:`importlib.resources`, so a plain ``pip install`` works
from any folder.  This module imports nothing heavy.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Callable, Hashable
from importlib.resources import files
from pathlib import Path
from typing import TypeVar

__all__ = ["MODELS_DIR", "SCENARIOS_DIR", "built_from_files", "model_path"]

T = TypeVar("T")

#: The installed ``models/`` folder (``sdf/``, ``skin/``, ``can/``, ``scenarios/``).
MODELS_DIR: Path = Path(str(files("drake_skin") / "models"))
#: The bundled scenarios, one YAML file each.
SCENARIOS_DIR: Path = MODELS_DIR / "scenarios"


def model_path(*parts: str) -> Path:
    """A bundled data file, e.g. ``model_path("sdf", "robot.sdf")``."""
    return MODELS_DIR.joinpath(*parts)


#: How many values :func:`built_from_files` keeps (the least recently used goes first).
BUILT_CACHE_SIZE = 16
_built: OrderedDict[tuple, object] = OrderedDict()


def _file_state(path: str | Path) -> tuple:
    p = Path(path).resolve()
    try:
        content = p.read_bytes()
    except OSError:
        return (str(p), None)  # unreadable: never served from the cache (the build says why)
    return (str(p), hashlib.sha256(content).hexdigest())


def built_from_files(build: Callable[[], T], paths: tuple[str | Path, ...],
                     key: Hashable = ()) -> T:
    """``build()``, or the value an earlier call with the same ``build``
    function, ``key`` and unchanged files returned.

    For values that take a while to make from files and are never modified
    (a parsed skin layout, the controller's plant, the self-collision model):
    a process running one scenario after another (a sweep's worker) makes
    each once.  A file is unchanged while its path and content are (files it
    refers to, such as a model's meshes, are not looked at); with a file that
    cannot be read nothing is cached.
    """
    states = tuple(_file_state(p) for p in paths)
    cache_key = (getattr(build, "__qualname__", repr(build)), key, states)
    if any(state[1] is None for state in states):
        return build()
    if cache_key in _built:
        _built.move_to_end(cache_key)
        return _built[cache_key]  # type: ignore[return-value]
    value = build()
    _built[cache_key] = value
    while len(_built) > BUILT_CACHE_SIZE:
        _built.popitem(last=False)
    return value
