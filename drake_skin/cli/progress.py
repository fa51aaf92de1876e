"""What the long commands say while they run: one progress line, info lines, ``--quiet``.

:class:`Progress` is one line on stderr with an ETA (tqdm), redrawn in place
when stderr is a terminal.  When it is not (a pipe, a file, CI), the line is
not drawn; a task that has run for :data:`PLAIN_AFTER_S` seconds writes one
plain line at each quarter instead, at most three.  The line's clock starts at
its first :meth:`~Progress.update`, so set-up and compiling before it do not
skew the ETA.  ``simulate``, ``replay``, ``calibrate`` and ``bench`` use it,
and so can any command over many runs (one line, ``update(k)`` per run)::

    console = Console.of(args)  # after add_output_options(parser)
    with console.progress("sweep", total=len(runs), unit="runs") as bar:
        for k, run in enumerate(runs, 1):
            ...
            bar.update(k, note=run.name)

:class:`Console` holds a command's ``--quiet``, ``--no-progress`` and
``--verbose``: its :meth:`~Console.info` lines go to stderr unless quiet, its
:meth:`~Console.say` lines (what the user must act on) always, both above a
drawn progress line, which is then redrawn.  Errors are not its business
(``drake_skin.cli`` prints them, quiet or not).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import TextIO

from tqdm import tqdm

__all__ = ["PLAIN_AFTER_S", "Console", "Progress", "add_output_options"]

#: Seconds a task runs before a non-terminal gets its plain quarter lines.
PLAIN_AFTER_S = 30.0


def add_output_options(p) -> None:
    """``-q/--quiet``, ``--no-progress`` and ``-v/--verbose`` of a long command."""
    p.add_argument("-q", "--quiet", action="store_true",
                   help="print no progress and no informational lines (errors still print)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress line (the informational lines stay)")
    # The same count as the top-level option (`drake-skin -v CMD`): given here, it wins.
    p.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                   help="more detail (-v info, -vv debug)")


def _is_terminal(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # no isatty, or closed
        return False


def _columns(stream: TextIO) -> int:
    try:
        return os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, OSError, ValueError):
        return 0


class Progress:
    """One progress line with an ETA on ``stream`` (default stderr).

    ``total`` is the amount of work (seconds, points, cases); ``counts`` formats
    the done and total amounts (``"{n:.2f} / {total:.2f} s"``, ``n`` and
    ``total`` being the numbers).  ``enabled=False`` draws nothing and writes
    nothing.  Use as a context manager or call :meth:`close`.
    """

    def __init__(self, desc: str, *, total: float, counts: str = "{n:.0f}/{total:.0f}",
                 unit: str = "", enabled: bool = True, stream: TextIO | None = None):
        self.desc = desc
        self.total = float(total)
        self.counts = counts + (f" {unit}" if unit and counts else "")
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.terminal = _is_terminal(self.stream)
        self.n = 0.0
        self._bar: tqdm | None = None
        self._start: float | None = None  # the clock and the work done at the first update
        self._n0 = 0.0
        self._quarters_told = 0

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def update(self, n: float, *, note: str = "", total: float | None = None) -> None:
        """The work done is now ``n`` (of ``total``, when it changed); ``note`` follows the ETA."""
        if total is not None:
            self.total = float(total)
        self.n = min(float(n), self.total) if self.total > 0 else float(n)
        if not self.enabled:
            return
        if self._start is None:
            self._start, self._n0 = time.perf_counter(), self.n
        if self.terminal:
            self._draw(note)
        else:
            self._plain(note)

    def write(self, line: str) -> None:
        """A line above the progress line (plain when none is drawn)."""
        if self._bar is not None:
            self._bar.write(line, file=self.stream)
        else:
            self.stream.write(line + "\n")
            self.stream.flush()

    def close(self) -> None:
        """Clear the progress line (a terminal's); the informational lines stay."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    # ------------------------------------------------------------------ drawing

    def _draw(self, note: str) -> None:
        if self._bar is None:
            # A new pseudo-terminal may say 0 x 0 (then tqdm would draw nothing): 80 x 24.
            sized = _columns(self.stream) > 0
            self._bar = tqdm(
                desc=self.desc, total=self.total, initial=self.n, file=self.stream,
                leave=False, dynamic_ncols=sized, ncols=None if sized else 80,
                nrows=None if sized else 24, smoothing=0.1,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| "
                           + (self.counts + " " if self.counts else "")
                           + "[{elapsed}<{remaining}{postfix}]", postfix=note or None)
            return  # tqdm draws it as it starts
        self._bar.total = self.total
        if note:
            self._bar.set_postfix_str(note, refresh=False)
        if self.n > self._bar.n:
            self._bar.update(self.n - self._bar.n)  # redraws at most every 0.1 s
        else:
            self._bar.refresh()  # the note alone changed

    def _plain(self, note: str) -> None:
        elapsed = time.perf_counter() - self._start
        quarter = int(4 * self.n / self.total) if self.total > 0 else 0
        if elapsed < PLAIN_AFTER_S or quarter <= self._quarters_told or quarter >= 4:
            return
        self._quarters_told = quarter
        done = self.n / self.total
        rate = (self.n - self._n0) / elapsed
        left = f"about {tqdm.format_interval((self.total - self.n) / rate)} left" \
            if rate > 0 else "time left unknown"
        counts = f" ({self.counts.format(n=self.n, total=self.total)})" if self.counts else ""
        self.write(f"{self.desc}: {100 * done:.0f}%{counts}, {left}"
                   + (f"; {note}" if note else ""))


class Console:
    """A command's output choice: ``quiet`` and whether to show progress.

    ``Console.of(args)`` reads ``--quiet`` and ``--no-progress`` (absent: off).
    """

    def __init__(self, *, quiet: bool = False, progress: bool = True, verbose: int = 0,
                 stream: TextIO | None = None):
        self.quiet = quiet
        self.show_progress = progress and not quiet
        self.verbose = verbose
        self.stream = stream if stream is not None else sys.stderr
        self._bar: Progress | None = None

    @classmethod
    def of(cls, args) -> Console:
        return cls(quiet=getattr(args, "quiet", False),
                   progress=not getattr(args, "no_progress", False),
                   verbose=getattr(args, "verbose", 0) or 0)

    def tell_compiles(self) -> None:
        """Announce the one-time kernel compile (:mod:`drake_skin.jit`) unless quiet."""
        from drake_skin.jit import announce_compiles

        announce_compiles(not self.quiet)

    def progress(self, desc: str, *, total: float, counts: str = "{n:.0f}/{total:.0f}",
                 unit: str = "") -> Progress:
        """A :class:`Progress` on this console (drawing nothing when quiet or turned off)."""
        self._bar = Progress(desc, total=total, counts=counts, unit=unit,
                             enabled=self.show_progress, stream=self.stream)
        return self._bar

    def info(self, line: str) -> None:
        """An informational line on stderr (none when quiet), above any progress line."""
        if not self.quiet:
            self.say(line)

    def say(self, line: str) -> None:
        """A line on stderr even when quiet (a warning, something the user must act on)."""
        if self._bar is not None:
            self._bar.write(line)
        else:
            self.stream.write(line + "\n")
            self.stream.flush()
