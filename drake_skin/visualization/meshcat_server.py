"""Meshcat on localhost, and its recordings written as self-contained HTML.

:func:`start_meshcat` starts a live server bound to 127.0.0.1 (Meshcat's
default host is all interfaces) for a person to open; :func:`recording_meshcat`
starts one only to record a run: Drake's Meshcat always serves (it has no
server-less mode), so that one listens on 127.0.0.1 on an ephemeral port that
nobody is told of and that leaves 7000 free.  Neither lets Drake log its
"Meshcat listening for connections at ..." line: the caller prints the URL when
a person should open it.  :func:`start_recording`, :func:`record_html` and the
:func:`recording` context manager record transforms and properties into
Meshcat's animation and write it (``StaticHtml``) to a file that opens from
disk without a server.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from pathlib import Path

from pydrake.geometry import Meshcat, MeshcatParams

__all__ = ["record_html", "recording", "recording_meshcat", "start_meshcat", "start_recording"]

#: The start of the line Drake logs (INFO, logger "drake") when a Meshcat starts.
LISTENING = "Meshcat listening for connections at"


class _NotListening(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith(LISTENING)


def start_meshcat(port: int | None = None) -> Meshcat:
    """A live Meshcat server on 127.0.0.1 (``port``, else the first free one from 7000).

    Its URL is ``meshcat.web_url()``; Drake's own "listening" log line is left out.
    """
    params = MeshcatParams()
    params.host = "localhost"
    if port is not None:
        params.port = port
    drake_log = logging.getLogger("drake")
    quiet = _NotListening()
    drake_log.addFilter(quiet)  # Drake logs it from the constructor, on this thread
    try:
        return Meshcat(params)
    finally:
        drake_log.removeFilter(quiet)


def recording_meshcat() -> Meshcat:
    """A Meshcat to record a run into HTML, not to be watched: 127.0.0.1, an ephemeral port."""
    return start_meshcat(port=0)


def start_recording(meshcat: Meshcat, frames_per_second: float = 64.0) -> None:
    """Start recording transforms and properties into Meshcat's animation.

    Everything published stays visible live while recording.  Finish with
    :func:`record_html` (or use :func:`recording`).
    """
    meshcat.StartRecording(frames_per_second=frames_per_second,
                           set_visualizations_while_recording=True)


def record_html(meshcat: Meshcat, path: str | Path) -> Path:
    """Stop recording, publish the animation and write a self-contained HTML file.

    The file (``StaticHtml``: the scene, the animation and Meshcat's JavaScript,
    about 2–3 MB) opens from disk in any browser without a server; the
    animation plays once and stays on its last frame.  Returns the path.
    """
    meshcat.StopRecording()
    meshcat.PublishRecording()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(meshcat.StaticHtml(), encoding="utf-8")
    return out


@contextlib.contextmanager
def recording(meshcat: Meshcat, path: str | Path,
              frames_per_second: float = 64.0) -> Iterator[Meshcat]:
    """``with recording(meshcat, "out/run.html"): simulator.AdvanceTo(t)``.

    Starts a recording and writes it with :func:`record_html` on exit (also
    after an exception, so a failed run can be looked at).
    """
    start_recording(meshcat, frames_per_second)
    try:
        yield meshcat
    finally:
        record_html(meshcat, path)
