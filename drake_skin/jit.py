"""Compiled per-segment kernels: numba's ``njit`` with the project's settings.

The stages keep their math in small array functions; the ones that run every
control tick over all segments (or all links) are compiled with :func:`kernel`
so that a tick costs microseconds instead of numpy's per-call overhead on
45-element arrays.  Kernels are cached on disk after their first compilation,
so only the first process pays the compile time (about 30 s for a run here).
A process that compiles says so once on stderr (``drake_skin: compiling the
control kernels once (about N s); later runs start at once``; nothing when
every kernel comes from the cache; :func:`announce_compiles` turns it off, as
``--quiet`` does), and :func:`compile_seconds` tells how long it spent
compiling, so that a run can keep that out of its wall time
(``drake_skin.run.simulation``).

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
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

import numba
from numba import njit
from numba.core import event

__all__ = ["FULL_COMPILE_SECONDS", "announce_compiles", "cache_dir", "cache_is_cold",
           "compile_seconds", "kernel"]

_logger = logging.getLogger(__name__)

#: What compiling the kernels of a run takes on this project's machine (2-core VM:
#: 31 s for the default scenario, benchmarks/bench_startup.py), the announcement's
#: estimate when nothing is cached (scaled by the share of kernels not cached yet).
FULL_COMPILE_SECONDS = 30.0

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


class _CompileClock(event.Listener):
    """Times numba's compiles and announces the first one on stderr.

    numba fires ``"numba:compile"`` only when it compiles, i.e. when a kernel
    (for these argument types) is not in the cache; a kernel's compile includes
    its callees', so only the outermost ones are timed.
    """

    def __init__(self):
        self.seconds = 0.0
        self.announced = False
        self.enabled = True  # announce_compiles()
        self._depth = 0
        self._start: float | None = None  # None: the outermost compile is not ours

    def on_start(self, ev) -> None:
        if self._depth == 0 and getattr(ev.data["dispatcher"], "py_func", None) in _kernels:
            if not self.announced:
                self.announced = True
                if self.enabled:
                    self._announce()
            self._start = time.perf_counter()
        self._depth += 1

    def on_end(self, ev) -> None:
        self._depth -= 1
        if self._depth == 0 and self._start is not None:
            self.seconds += time.perf_counter() - self._start
            self._start = None

    @staticmethod
    def _announce() -> None:
        where = cache_dir()
        estimate = max(1.0, FULL_COMPILE_SECONDS * _uncached_share(where))
        _logger.info("kernel cache: %s", where if where is not None else "numba's default place")
        sys.stderr.write(f"drake_skin: compiling the control kernels once (about "
                         f"{estimate:.0f} s); later runs start at once\n")
        sys.stderr.flush()


def _uncached_share(where: str | None) -> float:
    """The share of our kernels without an entry in the cache (1 when unknown)."""
    if where is None or not _kernels:
        return 1.0
    cached = {p.name.split("-")[0] for p in Path(where).rglob("*.nbi")}
    missing = sum(1 for f in _kernels if f"{f.__module__.rsplit('.', 1)[-1]}.{f.__name__}"
                  not in cached)
    return missing / len(_kernels)


_kernels: set = set()  # the Python functions of every kernel made by kernel()
_clock = _CompileClock()
event.register("numba:compile", _clock)


def announce_compiles(enabled: bool = True) -> None:
    """Whether this process's first compile is announced on stderr (default: it is)."""
    _clock.enabled = bool(enabled)


def cache_is_cold() -> bool:
    """True when our kernel cache holds no kernel at all (every kernel will compile,
    about :data:`FULL_COMPILE_SECONDS`); False also when unknown."""
    where = cache_dir()
    return where is not None and next(Path(where).rglob("*.nbi"), None) is None


def compile_seconds() -> float:
    """Wall seconds this process has spent compiling kernels (cache misses) so far."""
    return _clock.seconds


def kernel(function=None, **options):
    """``numba.njit`` with ``cache=True`` and ``error_model="numpy"`` (no ZeroDivisionError
    checks: a division by zero gives inf/nan as in numpy), usable bare or with options."""
    settings = {"cache": True, "error_model": "numpy", "nogil": True, **options}

    def compile_(f):
        _kernels.add(f)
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
