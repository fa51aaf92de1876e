"""Opening CAN buses, and one CAN bus shared by several OS processes.

:func:`open_bus` turns a :class:`~drake_skin.bus.sources.CanBusConfig` (the
skin bus's config type, reused here) into a python-can bus, for any python-can
interface (``virtual``, ``socketcan``, ``pcan``, ``kvaser``, ``slcan``,
``socketcand``, …), and raises :class:`~drake_skin.errors.BusError` naming the
interface and the channel when it cannot.

python-can's ``virtual`` interface only connects buses inside one process, and
SocketCAN/vcan is not compiled into this machine's kernel.  For a bus shared by
processes (the controller in one, the drive emulator in another) this module
uses python-can's own **socketcand** client (``interface="socketcand"``) and
provides :class:`SocketcandHub`, a small loopback-only server speaking the
subset of the socketcand protocol that client uses (``open``, ``rawmode``,
``send``; frames are relayed to every *other* client on the same channel, as a
real CAN bus does).  The same configuration reaches a real ``socketcand``
daemon that serves a real adapter.  See ``docs/hardware.md`` for why this
backend was chosen and what it measured on this machine.

Process lifetime: every child this package starts (the hub process, the
emulator process, :func:`spawn_on_bus` targets) calls :func:`supervise_child`
first, which ends it when its parent ends, however the parent ends (SIGTERM,
SIGINT, ``kill -9``, a crash): it watches multiprocessing's pipe from the
parent, which the operating system closes when the parent dies.  Command-line
parents wrap their work in :func:`exit_on_signals`, which turns SIGTERM and
SIGHUP into :class:`Terminated` (a ``SystemExit`` with code 128 + the signal
number, 143 for SIGTERM), so their ``finally`` blocks stop the children.

Errors:

- :class:`~drake_skin.errors.BusError`: a bus cannot be opened (unknown or
  unavailable interface, nothing listening at the socketcand address, driver
  error); the message names interface, channel and, for socketcand, host:port.
- :class:`AddressInUseError` (a BusError): the hub cannot listen because the address
  is taken; the message names the address and, when it can tell, what holds it
  (a socketcand server or not, its pid and name, a drake-skin hub whose parent
  is gone) and how to stop it.
- ``ValueError``: a bad argument (e.g. a non-loopback host for the hub).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import logging
import multiprocessing
import multiprocessing.connection
import os
import selectors
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from drake_skin.bus.config import CanBusConfig, socketcand_config
from drake_skin.bus.connection import describe, is_loopback, open_bus
from drake_skin.errors import BusError

log = logging.getLogger(__name__)

__all__ = [
    "EXIT_SIGINT",
    "EXIT_SIGTERM",
    "HUB_PROCESS_NAME",
    "AddressInUseError",
    "HubProcess",
    "SocketcandHub",
    "Terminated",
    "describe_listener",
    "exit_on_signals",
    "spawn_on_bus",
    "start_hub_process",
    "supervise_child",
]

_MAX_CLIENT_BACKLOG = 1 << 20  # bytes queued for one slow client before it is dropped


# --------------------------------------------------------------------------------------
# The socketcand hub.


def _parse_send(body: str) -> tuple[str, str] | None:
    """``send <id> <dlc> <b0> .. <bn>`` → (id text, data hex), or None when malformed."""
    parts = body.split()
    if len(parts) < 3 or parts[0] != "send":
        return None
    can_id, dlc_text, data = parts[1], parts[2], parts[3:]
    try:
        value = int(can_id, 16)
        dlc = int(dlc_text, 16)
        payload = bytes(int(b, 16) for b in data)
    except ValueError:
        return None
    extended = len(can_id) > 3 or value > 0x7FF
    if extended and value > 0x1FFFFFFF or dlc != len(payload) or dlc > 8:
        return None
    # python-can's client tells extended from standard ids by the id's length.
    return (f"{value:08X}" if extended else f"{value:03X}"), payload.hex()


class _Client:
    __slots__ = ("sock", "inbox", "outbox", "channel", "raw", "name")

    def __init__(self, sock: socket.socket, name: str):
        self.sock = sock
        self.name = name
        self.inbox = ""
        self.outbox = bytearray()
        self.channel: str | None = None
        self.raw = False


class SocketcandHub:
    """A loopback socketcand server: one virtual CAN bus per channel name, for processes.

    Each client opens a channel (``< open name >``), switches to raw mode and
    then every frame it sends (``< send … >``) is delivered to every *other*
    raw-mode client on that channel as ``< frame id sec.usec data >``, in order.
    Frames are never echoed to their sender, as on a real bus.

    Run it in a thread (:meth:`start`) or in its own process
    (:func:`start_hub_process`).  It binds loopback addresses only.
    ``shutdown()`` is idempotent; use it as a context manager.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        if not is_loopback(host):
            raise ValueError(f"SocketcandHub binds loopback addresses only, not {host!r}")
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._listener = socket.socket(family, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind((host, port))
        except OSError as exc:
            self._listener.close()
            if exc.errno == errno.EADDRINUSE:
                raise AddressInUseError(host, port) from exc
            raise BusError(f"socketcand hub cannot listen at {host}:{port}: {exc}") from exc
        self._listener.listen(16)
        self._listener.setblocking(False)
        self.host = host
        self.port: int = self._listener.getsockname()[1]
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listener, selectors.EVENT_READ, None)
        self._clients: dict[socket.socket, _Client] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        #: Frames relayed so far (each counted once, whatever the number of receivers).
        self.frames_relayed = 0

    # -- life cycle ------------------------------------------------------------------
    def start(self) -> SocketcandHub:
        """Serves in a daemon thread until :meth:`shutdown`."""
        if self._thread is None:
            self._thread = threading.Thread(target=self.serve, name=f"socketcand-hub:{self.port}",
                                            daemon=True)
            self._thread.start()
        return self

    def serve(self, duration: float | None = None, stop: Callable[[], bool] | None = None) -> None:
        """Serves until :meth:`shutdown`, ``duration`` seconds or ``stop()`` is true."""
        deadline = None if duration is None else time.monotonic() + duration
        while not self._stop.is_set():
            if deadline is not None and time.monotonic() >= deadline:
                break
            if stop is not None and stop():
                break
            self.poll(0.05)

    def poll(self, timeout: float = 0.0) -> None:
        """Handles whatever is ready within ``timeout`` seconds (one select call)."""
        for key, events in self._selector.select(timeout):
            if key.data is None:
                self._accept()
                continue
            client: _Client = key.data
            if events & selectors.EVENT_READ:
                self._read(client)
            if events & selectors.EVENT_WRITE and client.sock in self._clients:
                self._flush(client)

    def shutdown(self) -> None:
        """Stops serving and closes every connection; safe to call twice."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        if self._closed:
            return
        self._closed = True
        for client in list(self._clients.values()):
            self._drop(client, "hub shut down")
        self._selector.unregister(self._listener)
        self._listener.close()
        self._selector.close()

    def __enter__(self) -> SocketcandHub:
        return self

    def __exit__(self, *exc) -> None:
        self.shutdown()

    @property
    def num_clients(self) -> int:
        return len(self._clients)

    # -- connections -----------------------------------------------------------------
    def _accept(self) -> None:
        try:
            sock, address = self._listener.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        if sock.family in (socket.AF_INET, socket.AF_INET6):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(sock, f"{address[0]}:{address[1]}")
        self._clients[sock] = client
        self._selector.register(sock, selectors.EVENT_READ, client)
        self._queue(client, "< hi >")

    def _drop(self, client: _Client, why: str) -> None:
        log.debug("socketcand hub: dropping %s (%s)", client.name, why)
        self._clients.pop(client.sock, None)
        with contextlib.suppress(KeyError, ValueError):
            self._selector.unregister(client.sock)
        client.sock.close()

    def _read(self, client: _Client) -> None:
        try:
            chunk = client.sock.recv(65536)
        except BlockingIOError:
            return
        except OSError as exc:
            self._drop(client, str(exc))
            return
        if not chunk:
            self._drop(client, "closed by peer")
            return
        client.inbox += chunk.decode("ascii", errors="replace")
        while True:
            start = client.inbox.find("<")
            end = client.inbox.find(">", start + 1)
            if start < 0 or end < 0:
                if start < 0:
                    client.inbox = ""
                break
            command = client.inbox[start + 1:end].strip()
            client.inbox = client.inbox[end + 1:]
            self._handle(client, command)
            if client.sock not in self._clients:
                return

    def _handle(self, client: _Client, command: str) -> None:
        if client.raw:
            parsed = _parse_send(command)
            if parsed is None:
                log.warning("socketcand hub: %s sent a malformed frame: < %s >", client.name,
                            command)
                return
            self._relay(client, parsed)
        elif command.startswith("open ") and client.channel is None:
            client.channel = command[5:].strip()
            self._queue(client, "< ok >")
        elif command == "rawmode" and client.channel is not None:
            client.raw = True
            self._queue(client, "< ok >")
        else:
            self._drop(client, f"unsupported command < {command} >")

    def _relay(self, sender: _Client, parsed: tuple[str, str]) -> None:
        can_id, data = parsed
        line = f"< frame {can_id} {time.time():.6f} {data} >"
        self.frames_relayed += 1
        for client in list(self._clients.values()):
            if client is not sender and client.raw and client.channel == sender.channel:
                self._queue(client, line)

    def _queue(self, client: _Client, line: str) -> None:
        was_empty = not client.outbox
        client.outbox += line.encode("ascii")
        if len(client.outbox) > _MAX_CLIENT_BACKLOG:
            self._drop(client, f"not reading: {len(client.outbox)} bytes queued")
            return
        if was_empty:
            self._flush(client)

    def _flush(self, client: _Client) -> None:
        try:
            sent = client.sock.send(client.outbox)
        except BlockingIOError:
            sent = 0
        except OSError as exc:
            self._drop(client, str(exc))
            return
        del client.outbox[:sent]
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if client.outbox else 0)
        with contextlib.suppress(KeyError, ValueError):
            self._selector.modify(client.sock, events, client)


# --------------------------------------------------------------------------------------
# Who holds a port.

#: The operating-system name of a hub process (``/proc/PID/comm``, ``ps``, ``top``; Linux).
HUB_PROCESS_NAME = "drake-skin-hub"


class AddressInUseError(BusError):
    """The hub cannot listen at ``host:port``: something else listens there.

    The message names the address and what :func:`describe_listener` found;
    ``pids`` are the processes holding the listening socket (empty when they
    cannot be told: not Linux, or another user's), ``socketcand`` is True when the
    holder answers with the socketcand greeting (a hub or a socketcand daemon).
    """

    def __init__(self, host: str, port: int, *, socketcand: bool | None = None,
                 pids: list[int] | None = None):
        self.host, self.port = host, int(port)
        self.socketcand = _greets_as_socketcand(host, port) if socketcand is None \
            else bool(socketcand)
        self.pids = _listening_pids(port) if pids is None else list(pids)
        super().__init__(f"socketcand hub cannot listen at {host}:{port}: the address is "
                         f"already in use, {describe_listener(host, port, self)}")


def _greets_as_socketcand(host: str, port: int, timeout: float = 1.0) -> bool:
    """True when a server at host:port sends the socketcand greeting ``< hi >``."""
    data = b""
    try:
        with socket.create_connection((host, port), timeout=timeout) as sock:
            while b">" not in data and len(data) < 64:
                chunk = sock.recv(64)
                if not chunk:
                    break
                data += chunk
    except OSError:  # refused, reset, or silent until the timeout
        return False
    return data.split(b">", 1)[0].split() == [b"<", b"hi"]


def _listening_pids(port: int) -> list[int]:
    """Pids of the processes holding a TCP socket that listens on ``port`` (Linux /proc).

    Empty when that cannot be told (no /proc, or the holder is another user's).
    """
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            # sl local_address rem_address st ... inode; st 0A is LISTEN.
            if len(fields) > 9 and fields[3] == "0A" and \
                    int(fields[1].rpartition(":")[2], 16) == port:
                inodes.add(f"socket:[{fields[9]}]")
    pids = []
    if not inodes:
        return pids
    with contextlib.suppress(OSError):
        for entry in os.scandir("/proc"):
            if not entry.name.isdigit():
                continue
            try:
                if any(os.readlink(fd.path) in inodes
                       for fd in os.scandir(f"/proc/{entry.name}/fd")):
                    pids.append(int(entry.name))
            except OSError:  # gone, or not ours to read
                continue
    return sorted(pids)


def _proc(pid: int, name: str) -> str:
    try:
        return Path(f"/proc/{pid}/{name}").read_text().replace("\0", " ").strip()
    except OSError:
        return ""


def _parent_pid(pid: int) -> int | None:
    for line in _proc(pid, "status").splitlines():
        if line.startswith("PPid:"):
            return int(line.split()[1])
    return None


def describe_listener(host: str, port: int, found: AddressInUseError | None = None) -> str:
    """What listens at ``host:port`` and how to stop it, for an "in use" message.

    Told by the socketcand greeting (a hub or a socketcand daemon, or another
    program) and, on Linux, by /proc: the pids holding the listening socket,
    their names, and for a drake-skin hub (named :data:`HUB_PROCESS_NAME`)
    whether its parent is still there.
    """
    socketcand = found.socketcand if found is not None else _greets_as_socketcand(host, port)
    pids = found.pids if found is not None else _listening_pids(port)
    hubs = [pid for pid in pids if _proc(pid, "comm") == HUB_PROCESS_NAME]
    if hubs:
        pid = hubs[0]
        ppid = _parent_pid(pid)
        parent = _proc(ppid, "cmdline") if ppid not in (None, 0, 1) else ""
        if "python" in parent or "drake" in parent:  # its own parent still runs
            return (f"by a drake-skin socketcand hub (pid {pid}) of a running process (pid "
                    f"{ppid}: {parent[:80]}); stop that process, or the hub with "
                    f"`kill {pid}`")
        return (f"by a drake-skin socketcand hub (pid {pid}) whose parent is gone, left "
                f"over from an earlier run; stop it with `kill {pid}`")
    held = ", ".join(f"pid {pid} {_proc(pid, 'comm')!r}" for pid in pids)
    if socketcand:
        return (f"by a socketcand server ({held or 'pid unknown'}; it answers with the "
                "socketcand greeting): perhaps a stale drake-skin hub or a socketcand "
                "daemon; stop it" + (f" (`kill {pids[0]}`)" if pids else "") +
                " or use another port")
    return (f"by a program that is not a socketcand server ({held or 'pid unknown'}); "
            "stop it or use another port")


# --------------------------------------------------------------------------------------
# Process lifetime.

#: Exit codes of a process ended by a signal, by shell convention (128 + the signal number).
EXIT_SIGINT = 128 + signal.SIGINT    # 130
EXIT_SIGTERM = 128 + signal.SIGTERM  # 143
_TERMINATING = tuple(s for s in (getattr(signal, "SIGTERM", None),
                                 getattr(signal, "SIGHUP", None)) if s is not None)


class Terminated(SystemExit):
    """SIGTERM (or SIGHUP) arrived; raised in the main thread by the handler of
    :func:`exit_on_signals` and :func:`supervise_child`.

    A ``SystemExit`` with code 128 + the signal number (143 for SIGTERM): nothing
    catches it by accident (``except Exception`` does not), ``finally`` blocks and
    context managers run, and the process ends with the conventional code.
    """

    def __init__(self, signum: int):
        super().__init__(128 + int(signum))
        self.signum = int(signum)
        self.signal_name = signal.Signals(signum).name


class _Stopping:
    """The state of a process that got SIGTERM: the signal, and whether a raise is due.

    Python runs a signal handler between any two bytecodes of the main thread,
    also inside a weakref callback or a ``__del__``, where an exception is printed
    ("Exception ignored in ...") and dropped.  So after the first signal a
    watcher thread checks that the :class:`Terminated` is still on its way (the
    main thread's current exception, or one it caused); when it was dropped it
    is raised again.  After ``deadline`` seconds the process ends regardless.
    """

    def __init__(self, deadline: float):
        self.deadline = deadline
        self.signum: int | None = None
        self.retry = False
        self.done = False

    def handler(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum
            threading.Thread(target=self._enforce, args=(threading.main_thread(),),
                             name="terminate-watch", daemon=True).start()
        elif not self.retry:  # a second signal from outside: at once, no more cleaning up
            os._exit(128 + self.signum)
        self.retry = False
        raise Terminated(self.signum)

    def _enforce(self, main: threading.Thread) -> None:
        start, dropped = time.monotonic(), 0
        while not self.done and main.is_alive():
            time.sleep(0.25)
            if self.done or not main.is_alive():
                return
            if time.monotonic() - start > self.deadline:
                with contextlib.suppress(Exception):
                    sys.stderr.write(f"drake_skin: still running {self.deadline:g} s after "
                                     f"{signal.Signals(self.signum).name}: exiting now\n")
                    sys.stderr.flush()
                os._exit(128 + self.signum)
            dropped = 0 if _terminating(main.ident) else dropped + 1
            if dropped >= 3:  # not on its way for 0.75 s: raise it again
                dropped = 0
                self.retry = True
                _signal_main(main, self.signum)


def _terminating(thread_id: int | None) -> bool:
    """True while the thread handles a Terminated (or an exception raised during that)."""
    exc = sys._current_exceptions().get(thread_id)
    if isinstance(exc, tuple):  # Python < 3.12: (type, value, traceback)
        exc = exc[1]
    while exc is not None:
        if isinstance(exc, Terminated):
            return True
        exc = exc.__context__
    return False


def _signal_main(main: threading.Thread, signum: int) -> None:
    """Delivers ``signum`` to the main thread (interrupting a blocking call on POSIX)."""
    try:
        if hasattr(signal, "pthread_kill"):
            signal.pthread_kill(main.ident, signum)
        else:
            import _thread

            _thread.interrupt_main(signum)
    except (OSError, ValueError, RuntimeError):
        pass


@contextlib.contextmanager
def exit_on_signals(deadline: float = 30.0) -> Iterator[None]:
    """Within the block SIGTERM and SIGHUP raise :class:`Terminated` in the main thread.

    So a command's ``finally`` blocks and context managers stop its children and
    close its buses, and it exits with 143 (SIGTERM) or 129 (SIGHUP); let the
    exception through, do not catch it.  A Terminated that Python drops (raised
    inside a weakref callback or a ``__del__``) is raised again; ``deadline``
    seconds after the signal the process ends anyway (``os._exit``), and a
    second SIGTERM ends it at once.  SIGINT keeps Python's KeyboardInterrupt
    (the command line maps it to 130).  The previous handlers come back at the
    end of the block.  Outside the main thread it does nothing (Python allows
    handlers there only).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    state = _Stopping(deadline)
    previous = {s: signal.signal(s, state.handler) for s in _TERMINATING}
    try:
        yield
    finally:
        state.done = True
        for signum, handler in previous.items():
            # None: a handler not set from Python, which cannot be put back; the default.
            signal.signal(signum, signal.SIG_DFL if handler is None else handler)


def _set_process_name(name: str) -> None:
    """The OS-level name (/proc/PID/comm; at most 15 bytes) on Linux; elsewhere nothing."""
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(Exception):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(15, ctypes.c_char_p(name.encode()[:15]), 0, 0, 0)  # PR_SET_NAME


def supervise_child(name: str | None = None, *, grace: float = 5.0) -> None:
    """Ties this (spawned) child process's life to its parent's; call it first in the child.

    - SIGTERM and SIGHUP raise :class:`Terminated` in the main thread, so the
      child's ``with`` blocks close its buses and sockets and it exits with 143
      (as in :func:`exit_on_signals`: raised again when Python drops it, and
      ``os._exit`` after ``2 * grace`` seconds).
    - SIGINT is ignored: Ctrl-C in a terminal reaches the whole process group,
      and the parent, which handles it, stops its children itself (or, if it
      dies instead, the watch below ends them).
    - A watcher thread waits for the parent to end: on multiprocessing's
      sentinel of the parent (on POSIX the read end of a pipe whose write end
      only the parent holds, closed by the OS when the parent dies, even by
      ``kill -9``; on Windows the parent's process handle), and, once a second,
      on ``os.getppid()`` changing (the child was re-parented).  Then it sends the
      child SIGTERM (cleanup as above) and, if the child is still there ``grace``
      seconds later (stuck in native code), ends it with ``os._exit(143)``.
    - ``name`` (at most 15 bytes) becomes the process's OS-level name on Linux, so
      ``ps``, ``top`` and :func:`describe_listener` can tell what it is.

    Chosen over ``prctl(PR_SET_PDEATHSIG)``, which is Linux only and fires when the
    parent *thread* that started the child ends, not the parent process.
    """
    if name:
        _set_process_name(name)
    state = _Stopping(2 * grace)
    with contextlib.suppress(ValueError):  # not the main thread: keep the handlers
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        for signum in _TERMINATING:
            signal.signal(signum, state.handler)
    parent = multiprocessing.parent_process()
    parent_pid = parent.pid if parent is not None and parent.pid else os.getppid()
    sentinel = parent.sentinel if parent is not None else None
    main_thread = threading.main_thread()

    def watch() -> None:
        while True:
            if sentinel is not None and multiprocessing.connection.wait([sentinel], 1.0):
                break
            if sentinel is None:
                time.sleep(1.0)
            if os.name == "posix" and os.getppid() != parent_pid:
                break
        log.info("the parent process %s is gone: ending pid %s", parent_pid, os.getpid())
        if state.signum is None:  # not already ending
            _signal_main(main_thread, signal.SIGTERM)
        time.sleep(grace)
        os._exit(EXIT_SIGTERM)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


# --------------------------------------------------------------------------------------
# Processes.


def _hub_main(host: str, port: int, conn, stop_event, max_seconds: float | None) -> None:
    supervise_child(HUB_PROCESS_NAME)
    try:
        hub = SocketcandHub(host, port)
    except AddressInUseError as exc:
        conn.send(("in use", (exc.socketcand, exc.pids)))
        return
    except (BusError, ValueError) as exc:
        conn.send(("error", str(exc)))
        return
    conn.send(("port", hub.port))
    with hub:
        hub.serve(duration=max_seconds, stop=stop_event.is_set)


class HubProcess:
    """A :class:`SocketcandHub` running in its own process (see :func:`start_hub_process`)."""

    def __init__(self, process, stop_event, host: str, port: int):
        self.process = process
        self._stop_event = stop_event
        self.host = host
        self.port = port

    @property
    def pid(self) -> int | None:
        """The hub process's pid."""
        return self.process.pid

    def config(self, channel: str = "drake_skin", **kwargs) -> CanBusConfig:
        """A CanBusConfig that reaches this hub on ``channel``."""
        return socketcand_config(channel, host=self.host, port=self.port, **kwargs)

    def stop(self, timeout: float = 5.0) -> None:
        """Stops the hub process (idempotent)."""
        self._stop_event.set()
        self.process.join(timeout)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(timeout)

    def __enter__(self) -> HubProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_hub_process(host: str = "127.0.0.1", port: int = 0, *,
                      max_seconds: float | None = None) -> HubProcess:
    """Starts a SocketcandHub in a new (spawned) process; returns when it listens.

    ``port=0`` picks a free port (read it from ``.port``).  ``max_seconds``
    bounds the hub's life (tests use it so that nothing outlives them).  The
    process ends with its parent (:func:`supervise_child`) and is named
    :data:`HUB_PROCESS_NAME` on Linux.

    Raises:
        AddressInUseError: the address is taken (the message says by what).
        BusError: the hub cannot listen there otherwise, or did not start.
    """
    if not is_loopback(host):
        raise ValueError(f"SocketcandHub binds loopback addresses only, not {host!r}")
    ctx = multiprocessing.get_context("spawn")
    parent_conn, child_conn = ctx.Pipe(duplex=False)
    stop_event = ctx.Event()
    process = ctx.Process(target=_hub_main, name="socketcand-hub", daemon=True,
                          args=(host, port, child_conn, stop_event, max_seconds))
    process.start()
    child_conn.close()
    try:
        if not parent_conn.poll(30.0):
            raise BusError(f"socketcand hub process did not start at {host}:{port}")
        try:
            kind, value = parent_conn.recv()
        except (EOFError, OSError) as exc:
            process.join(5.0)
            raise BusError(f"socketcand hub process for {host}:{port} died while starting "
                           f"(exit code {process.exitcode})") from exc
    except BaseException:  # also SIGTERM / Ctrl-C while waiting: no hub left behind
        process.terminate()
        process.join(5.0)
        raise
    finally:
        parent_conn.close()
    if kind == "in use":
        process.join(5.0)
        raise AddressInUseError(host, port, socketcand=value[0], pids=value[1])
    if kind == "error":
        process.join(5.0)
        raise BusError(value)
    return HubProcess(process, stop_event, host, int(value))


def _run_on_bus(config: CanBusConfig, target: Callable, args: tuple) -> None:
    supervise_child()
    with open_bus(config) as bus:
        target(bus, *args)


def spawn_on_bus(config: CanBusConfig, target: Callable[..., None], *args,
                 name: str | None = None) -> multiprocessing.process.BaseProcess:
    """Starts ``target(bus, *args)`` in a new (spawned) process on the bus ``config`` names.

    ``target`` must be importable by module path (a module-level function) and
    ``args`` picklable; the child opens its own bus with :func:`open_bus` and
    shuts it down when ``target`` returns.  The bus must be one that crosses
    processes (``socketcand`` here, or a real interface); ``virtual`` does not.
    The child ends with its parent (:func:`supervise_child`).  Returns the
    started process; join it.
    """
    if config.interface == "virtual":
        raise ValueError(f"{describe(config)} is in-process only; a second process cannot "
                         "join it (use interface 'socketcand' with a SocketcandHub)")
    ctx = multiprocessing.get_context("spawn")
    process = ctx.Process(target=_run_on_bus, args=(config, target, args), name=name,
                          daemon=True)
    process.start()
    return process
