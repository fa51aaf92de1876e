"""Processes and ports for the process-lifetime tests, found through /proc (Linux).

Every wait is polled and bounded; a test registers the pids it starts in the
``reaped`` fixture's list so that nothing outlives it.
"""

from __future__ import annotations

import os
import signal
import socket
import time
from pathlib import Path

import pytest

from drake_skin.bus.transport import AddressInUseError, SocketcandHub

#: Whether processes can be found here (tests skip without /proc).
HAVE_PROC = Path("/proc/self/stat").exists()


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on (now)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(condition, timeout: float, step: float = 0.05) -> bool:
    """Polls ``condition`` every ``step`` s until it holds (True) or ``timeout`` s pass."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(step)
    return True


def process_stat(pid: int) -> tuple[str, int] | None:
    """(state, parent pid) of a process, None when it does not exist."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rpartition(")")[2].split()  # the name, in (), may hold anything
    return fields[0], int(fields[1])


def alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie, which only waits to be reaped, does not)."""
    stat = process_stat(pid)
    return stat is not None and stat[0] not in ("Z", "X")


def descendants(pid: int) -> set[int]:
    """Every living process below ``pid``."""
    children: dict[int, list[int]] = {}
    for entry in os.scandir("/proc"):
        if entry.name.isdigit() and (stat := process_stat(int(entry.name))) is not None:
            children.setdefault(stat[1], []).append(int(entry.name))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in found and alive(child):
                found.add(child)
                todo.append(child)
    return found


def comm(pid: int) -> str:
    """The process's name ("" when it is gone)."""
    try:
        return Path(f"/proc/{pid}/comm").read_text().strip()
    except OSError:
        return ""


def port_free(port: int) -> bool:
    """True when a new hub can listen at 127.0.0.1:``port`` (as the next run would)."""
    try:
        SocketcandHub(port=port).shutdown()
    except AddressInUseError:
        return False
    return True


@pytest.fixture
def reaped():
    """Kills (SIGKILL) every process a test registered that is still there at its end."""
    pids: list[int] = []
    yield pids
    for pid in pids:
        if alive(pid):
            os.kill(pid, signal.SIGKILL)
