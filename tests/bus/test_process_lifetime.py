"""Process lifetime of drake_skin.bus.transport: children end with their parent, a taken
port is named with what holds it.

Real processes, real sockets: a parent script starts a hub process and is then
killed (SIGKILL, or SIGTERM without any handler), and the hub must be gone within a
few seconds; ``exit_on_signals`` turns SIGTERM into a clean exit with code 143; a
plain listener, a live hub and a stale hub (its parent gone) each hold a port and the
hub's error must say which.  Processes are found through /proc (Linux).
"""

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time

import pytest
from support.processes import (
    HAVE_PROC,
    alive,
    comm,
    descendants,
    free_port,
    port_free,
    process_stat,
    wait_for,
)

from drake_skin.bus.transport import (
    EXIT_SIGTERM,
    HUB_PROCESS_NAME,
    AddressInUseError,
    SocketcandHub,
    describe_listener,
    start_hub_process,
)

pytestmark = pytest.mark.skipif(not HAVE_PROC,
                                reason="finds processes through /proc (Linux)")

#: Bounds of every wait, generous for a loaded 2-core machine (each is polled).
START_TIMEOUT = 30.0
END_TIMEOUT = 10.0


# -- helpers ------------------------------------------------------------------------------

def python(code: str, **kwargs) -> subprocess.Popen:
    """A Python child running ``code``, its stdout a text pipe."""
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)],
                            stdout=subprocess.PIPE, text=True, **kwargs)


def read_line(process: subprocess.Popen, timeout: float = START_TIMEOUT) -> str:
    """The next line of the child's stdout, failing the test after ``timeout`` s."""
    import select

    assert select.select([process.stdout], [], [], timeout)[0], "no output from the child"
    line = process.stdout.readline()
    assert line, f"the child ended (exit code {process.wait(5)})"
    return line.strip()




# -- a child ends with its parent -----------------------------------------------------------

PARENT_WITH_A_HUB = """
    import sys, time
    from drake_skin.bus.transport import start_hub_process
    hub = start_hub_process(port={port})
    print(hub.pid, flush=True)
    time.sleep(60)
"""


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGTERM],
                         ids=["kill -9", "SIGTERM, no handler"])
def test_hub_process_ends_when_its_parent_dies_without_cleaning_up(signum, reaped):
    port = free_port()
    parent = python(PARENT_WITH_A_HUB.format(port=port))
    reaped.append(parent.pid)
    hub_pid = int(read_line(parent))
    reaped.append(hub_pid)
    assert alive(hub_pid) and comm(hub_pid) == HUB_PROCESS_NAME
    assert not port_free(port)
    os.kill(parent.pid, signum)
    assert parent.wait(END_TIMEOUT) == -signum  # the parent ran no cleanup at all
    assert wait_for(lambda: not alive(hub_pid), END_TIMEOUT), \
        f"the hub (pid {hub_pid}) outlived its parent by {END_TIMEOUT} s"
    assert wait_for(lambda: port_free(port), END_TIMEOUT)


def test_exit_on_signals_cleans_up_and_exits_143_on_sigterm(reaped):
    port = free_port()
    parent = python(f"""
        import time
        from drake_skin.bus.transport import exit_on_signals, start_hub_process
        with exit_on_signals():
            with start_hub_process(port={port}) as hub:
                try:
                    print(hub.pid, flush=True)
                    time.sleep(60)
                finally:
                    print("cleaning up", flush=True)
    """)
    reaped.append(parent.pid)
    hub_pid = int(read_line(parent))
    reaped.append(hub_pid)
    children = descendants(parent.pid)
    assert hub_pid in children
    parent.send_signal(signal.SIGTERM)
    assert parent.wait(END_TIMEOUT) == EXIT_SIGTERM == 143
    assert parent.stdout.read().strip() == "cleaning up"
    assert wait_for(lambda: not any(alive(pid) for pid in children), END_TIMEOUT), \
        [pid for pid in children if alive(pid)]
    assert port_free(port)


def test_a_terminated_that_python_drops_is_raised_again(reaped):
    """A handler that runs inside a ``__del__`` (or a weakref callback, as seen in an
    import) has its exception printed and dropped by Python; it must come back."""
    parent = python("""
        import signal, time
        from drake_skin.bus.transport import exit_on_signals

        class Dropper:
            def __del__(self):
                signal.raise_signal(signal.SIGTERM)  # the handler's exception is lost here

        with exit_on_signals():
            try:
                Dropper()
                print("dropped", flush=True)
                time.sleep(60)
            finally:
                print("cleaning up", flush=True)
    """, stderr=subprocess.PIPE)
    reaped.append(parent.pid)
    out, err = parent.communicate(timeout=END_TIMEOUT)
    assert parent.returncode == EXIT_SIGTERM, err
    assert out.split() == ["dropped", "cleaning", "up"]
    assert "Exception ignored in" in err and "Terminated: 143" in err  # it was dropped once


STUCK_CLEANUP = """
    import time
    from drake_skin.bus.transport import exit_on_signals
    with exit_on_signals(deadline={deadline}):
        try:
            print("ready", flush=True)
            time.sleep(60)
        finally:
            print("cleaning up", flush=True)
            time.sleep(60)  # a cleanup that hangs
"""


def test_a_hanging_cleanup_ends_at_the_deadline(reaped):
    parent = python(STUCK_CLEANUP.format(deadline=1.0), stderr=subprocess.PIPE)
    reaped.append(parent.pid)
    assert read_line(parent) == "ready"
    start = time.monotonic()
    parent.send_signal(signal.SIGTERM)
    out, err = parent.communicate(timeout=END_TIMEOUT)
    assert parent.returncode == EXIT_SIGTERM
    assert out.strip() == "cleaning up"
    assert "still running 1 s after SIGTERM: exiting now" in err
    assert 0.9 < time.monotonic() - start < END_TIMEOUT


def test_a_second_sigterm_ends_the_cleanup_at_once(reaped):
    parent = python(STUCK_CLEANUP.format(deadline=60.0))
    reaped.append(parent.pid)
    assert read_line(parent) == "ready"
    parent.send_signal(signal.SIGTERM)
    assert read_line(parent) == "cleaning up"
    parent.send_signal(signal.SIGTERM)
    assert parent.wait(END_TIMEOUT) == EXIT_SIGTERM


def test_hub_process_ignores_sigint_and_ends_cleanly_on_sigterm():
    """Ctrl-C reaches the whole process group; the parent, not the hub, acts on it."""
    with start_hub_process(max_seconds=60) as hub:
        os.kill(hub.pid, signal.SIGINT)
        time.sleep(0.5)
        assert hub.process.is_alive()
        os.kill(hub.pid, signal.SIGTERM)
        hub.process.join(END_TIMEOUT)
        assert hub.process.exitcode == EXIT_SIGTERM
        assert port_free(hub.port)


# -- a taken port is named ------------------------------------------------------------------

def test_a_plain_listener_on_the_port_is_named_in_the_error():
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        port = listener.getsockname()[1]
        with pytest.raises(AddressInUseError) as info:
            start_hub_process(port=port)
    error = info.value
    text = str(error)
    assert "\n" not in text
    assert text.startswith(f"socketcand hub cannot listen at 127.0.0.1:{port}: the address "
                           "is already in use, by a program that is not a socketcand server")
    assert error.pids == [os.getpid()] and f"pid {os.getpid()}" in text
    assert not error.socketcand and error.port == port


def test_a_running_hub_on_the_port_is_named_with_its_pid_and_parent():
    with start_hub_process(max_seconds=60) as hub:
        with pytest.raises(AddressInUseError) as info:
            SocketcandHub(port=hub.port)
        text = str(info.value)
        assert info.value.socketcand and info.value.pids == [hub.pid]
        assert f"127.0.0.1:{hub.port}" in text
        assert (f"by a drake-skin socketcand hub (pid {hub.pid}) of a running process "
                f"(pid {os.getpid()}") in text
        assert f"`kill {hub.pid}`" in text
        assert describe_listener("127.0.0.1", hub.port) in text


def test_a_socketcand_server_in_a_thread_is_named_as_such():
    with SocketcandHub() as running:
        running.start()
        with pytest.raises(AddressInUseError) as info:
            start_hub_process(port=running.port)
    text = str(info.value)
    assert f"127.0.0.1:{running.port}" in text
    assert "by a socketcand server" in text and f"`kill {os.getpid()}`" in text


STALE_HUB = """
    import time
    from drake_skin.bus.transport import HUB_PROCESS_NAME, SocketcandHub, _set_process_name
    _set_process_name(HUB_PROCESS_NAME)
    with SocketcandHub(port={port}) as hub:
        print("listening", flush=True)
        hub.serve(duration=60)
"""


def stale_hub(port: int, reaped: list[int]) -> int:
    """A hub left behind as an older version left it: its parent gone.  Returns its pid."""
    launcher = python(f"""
        import subprocess, sys
        hub = subprocess.Popen([sys.executable, "-c", {textwrap.dedent(STALE_HUB.format(
            port=port))!r}], stdout=subprocess.PIPE, text=True, start_new_session=True)
        assert hub.stdout.readline().strip() == "listening"
        print(hub.pid, flush=True)
    """)
    pid = int(read_line(launcher))
    reaped.append(pid)
    assert launcher.wait(END_TIMEOUT) == 0
    assert wait_for(lambda: (process_stat(pid) or (None, launcher.pid))[1] != launcher.pid, 5.0)
    return pid


def test_a_stale_hub_whose_parent_is_gone_is_named_with_how_to_stop_it(reaped):
    port = free_port()
    pid = stale_hub(port, reaped)
    with pytest.raises(AddressInUseError) as info:
        start_hub_process(port=port)
    text = str(info.value)
    assert "\n" not in text
    assert text == (f"socketcand hub cannot listen at 127.0.0.1:{port}: the address is "
                    f"already in use, by a drake-skin socketcand hub (pid {pid}) whose "
                    f"parent is gone, left over from an earlier run; stop it with "
                    f"`kill {pid}`")
    os.kill(pid, signal.SIGTERM)
    assert wait_for(lambda: port_free(port), END_TIMEOUT)
