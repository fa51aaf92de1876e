"""Compiled per-segment kernels: numba's ``njit`` with the project's settings.

The stages keep their math in small array functions; the ones that run every
control tick over all segments (or all links) are compiled with :func:`kernel`
so that a tick costs microseconds instead of numpy's per-call overhead on
45-element arrays.  Kernels are cached on disk after their first compilation,
so only the first process pays the compile time (about 0.5 s per kernel).

The cache lives in ``$XDG_CACHE_HOME/drake_skin/numba/<key>`` (default
``~/.cache``), where the key hashes every source file of the package: numba
checks only the timestamp of the file that defines a kernel, so a kernel that
inlines a helper from another module would otherwise keep its stale compiled
code after that helper changed.  Set ``NUMBA_CACHE_DIR`` to choose the place
yourself (numba's own rule then applies).

Write kernels on float64/int64/bool arrays with explicit loops; call them with
arrays of those dtypes (another dtype compiles another specialisation).
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
from pathlib import Path

import numba
from numba import njit

__all__ = ["cache_dir", "kernel"]

_PACKAGE = Path(__file__).resolve().parent
_cache_dir: str | None | bool = False  # False: not decided yet


def _source_key() -> str:
    digest = hashlib.sha1()
    for path in sorted(_PACKAGE.rglob("*.py")):
        digest.update(str(path.relative_to(_PACKAGE)).encode())
        digest.update(path.read_bytes())
    return (f"py{sys.version_info[0]}{sys.version_info[1]}-numba{numba.__version__}-"
            f"{digest.hexdigest()[:16]}")


def cache_dir() -> str | None:
    """The directory our kernels are cached in (None: numba's default place)."""
    global _cache_dir
    if _cache_dir is False:
        _cache_dir = None
        if not os.environ.get("NUMBA_CACHE_DIR"):
            base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
            path = base / "drake_skin" / "numba" / _source_key()
            try:
                fresh = not path.exists()
                path.mkdir(parents=True, exist_ok=True)
                with tempfile.TemporaryFile(dir=path):
                    pass
                _cache_dir = str(path)
                if fresh:
                    _prune(path.parent, keep=path)
            except OSError:
                pass  # not writable: numba's default (beside the sources, or none)
    return _cache_dir


def _prune(parent: Path, *, keep: Path, count: int = 4) -> None:
    """Removes all but the ``count`` newest caches (those of older sources)."""
    import shutil

    others = sorted((p for p in parent.iterdir() if p.is_dir() and p != keep),
                    key=lambda p: p.stat().st_mtime, reverse=True)
    for old in others[count - 1:]:
        shutil.rmtree(old, ignore_errors=True)


def kernel(function=None, **options):
    """``numba.njit`` with ``cache=True`` and ``error_model="numpy"`` (no ZeroDivisionError
    checks: a division by zero gives inf/nan as in numpy), usable bare or with options."""
    settings = {"cache": True, "error_model": "numpy", "nogil": True, **options}

    def compile_(f):
        where = cache_dir()
        if where is None:
            return njit(**settings)(f)
        # numba reads its cache directory when a function is decorated.
        saved = numba.config.CACHE_DIR
        numba.config.CACHE_DIR = where
        try:
            return njit(**settings)(f)
        finally:
            numba.config.CACHE_DIR = saved

    return compile_ if function is None else compile_(function)
