"""``drake-skin emulate`` and ``drake-skin hardware`` leave no process and no port behind.

``drake-skin emulate`` runs in a subprocess on a port of its own; once its hub
process listens it is stopped the ways a user or a service manager stops it
(SIGTERM to it or to its process group, Ctrl-C, ``kill -9``), and then it must have
exited with the conventional code, every process it started must be gone and the
port must take a new hub.  The signal arrives while it builds the emulated station
(the seconds after the hub starts), the moment a careless stop hits most often.
Also: a taken port is named by the command's one-line error, and a drive master
that hears no boot-up says why that may be.  Processes are found through /proc.
"""

import contextlib
import os
import select
import signal
import socket
import subprocess
import sys
import time

import can
import pytest
from support.processes import (
    HAVE_PROC,
    alive,
    comm,
    descendants,
    free_port,
    port_free,
    wait_for,
)

from drake_skin.bus.config import CanBusConfig, socketcand_config
from drake_skin.bus.transport import (
    EXIT_SIGINT,
    EXIT_SIGTERM,
    HUB_PROCESS_NAME,
    SocketcandHub,
    start_hub_process,
)
from drake_skin.errors import BusError
from drake_skin.station.drivers.cia402 import Cia402RobotConfig, Cia402RobotDriver
from drake_skin.station.drivers.cia402_slave import DriveEmulator
from drake_skin.station.emulator import EMULATOR_PROCESS_NAME

pytestmark = pytest.mark.skipif(not HAVE_PROC,
                                reason="finds processes through /proc (Linux)")

#: Bounds of the waits, generous for a loaded 2-core machine (each is polled).  Building
#: the emulated station compiles the simulated skin's kernels when the cache is cold
#: (25-60 s under load), hence BUILD_TIMEOUT.
START_TIMEOUT = 60.0
BUILD_TIMEOUT = 120.0
END_TIMEOUT = 15.0


# -- helpers ------------------------------------------------------------------------------

def wait_for_line(stream, text: str, timeout: float = START_TIMEOUT) -> str:
    """Reads ``stream`` until a whole line holds ``text``; returns what was read.

    Unbuffered (``os.read``), so that ``communicate()`` later gets all the rest.
    """
    fd, seen, deadline = stream.fileno(), "", time.monotonic() + timeout
    while not (text in seen and "\n" in seen[seen.index(text):]):
        if time.monotonic() > deadline:
            break
        if select.select([fd], [], [], 0.5)[0]:
            chunk = os.read(fd, 65536)
            if not chunk:
                break  # the process ended
            seen += chunk.decode(errors="replace")
    assert text in seen, seen[-3000:]
    return seen




def on_port(port: int) -> str:
    return (f"{{hardware: {{drive_bus: {{kwargs: {{port: {port}}}}}, "
            f"skin_bus: {{kwargs: {{port: {port}}}}}}}}}")


def start_emulate(port: int, reaped: list[int]) -> tuple[subprocess.Popen, int, set[int]]:
    """``drake-skin emulate`` on ``port``, in its own session (its own process group).

    Returns (process, hub pid, its child processes) once the hub listens.
    """
    emulate = subprocess.Popen(
        [sys.executable, "-m", "drake_skin", "emulate", "hardware_push", "--set",
         on_port(port), "--set", "{hand: {enabled: false}}", "--duration", "60"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    reaped.append(emulate.pid)
    seen = wait_for_line(emulate.stderr, f"socketcand hub on 127.0.0.1:{port} (pid ")
    hub_pid = int(seen.rpartition("(pid ")[2].partition(")")[0])
    reaped.append(hub_pid)
    children = descendants(emulate.pid)
    reaped.extend(children)
    assert hub_pid in children and comm(hub_pid) == HUB_PROCESS_NAME
    return emulate, hub_pid, children


# -- stopping drake-skin emulate ------------------------------------------------------------

STOPS = {
    # name: (how, expected exit code)
    "SIGTERM": (lambda p: os.kill(p.pid, signal.SIGTERM), EXIT_SIGTERM),
    "SIGTERM to its process group": (lambda p: os.killpg(p.pid, signal.SIGTERM),
                                     EXIT_SIGTERM),
    "Ctrl-C (SIGINT to its process group)": (lambda p: os.killpg(p.pid, signal.SIGINT),
                                             EXIT_SIGINT),
    "SIGINT": (lambda p: os.kill(p.pid, signal.SIGINT), EXIT_SIGINT),
}


@pytest.mark.parametrize("stop", list(STOPS))
def test_stopped_emulate_leaves_no_process_and_frees_its_port(stop, reaped):
    port = free_port()
    emulate, hub_pid, children = start_emulate(port, reaped)
    how, expected = STOPS[stop]
    how(emulate)
    try:
        _, err = emulate.communicate(timeout=BUILD_TIMEOUT)  # it may be in a long compile
    finally:
        emulate.kill()
    assert emulate.returncode == expected, err[-3000:]
    assert "Traceback" not in err, err[-3000:]  # neither it nor a child printed one
    assert wait_for(lambda: not any(alive(pid) for pid in children), END_TIMEOUT), \
        {pid: comm(pid) for pid in children if alive(pid)}
    assert port_free(port)


def test_emulate_killed_outright_leaves_no_hub(reaped):
    """``kill -9``: no cleanup runs in emulate; its hub notices that its parent is gone."""
    port = free_port()
    emulate, hub_pid, children = start_emulate(port, reaped)
    emulate.kill()
    assert emulate.wait(END_TIMEOUT) == -signal.SIGKILL
    emulate.communicate()
    assert wait_for(lambda: not alive(hub_pid), END_TIMEOUT), \
        f"the hub (pid {hub_pid}) outlived emulate by {END_TIMEOUT} s"
    assert wait_for(lambda: not any(alive(pid) for pid in children), END_TIMEOUT)
    assert wait_for(lambda: port_free(port), END_TIMEOUT)


PARENT_WITH_AN_EMULATOR = """
import time
from drake_skin.bus.transport import start_hub_process
from drake_skin.scenario import load_scenario
from drake_skin.station.emulator import start_emulator_process

hub = start_hub_process()
scenario = load_scenario("hardware_push", overrides="{hand: {enabled: false}}")
scenario.hardware.drive_bus = hub.config("drives")
scenario.hardware.skin_bus = hub.config("skin")
start_emulator_process(scenario)  # blocks while the emulator builds its station
time.sleep(60)
"""


def test_emulator_process_ends_when_its_parent_is_killed_while_it_builds(reaped):
    parent = subprocess.Popen([sys.executable, "-c", PARENT_WITH_AN_EMULATOR],
                              stderr=subprocess.DEVNULL)
    reaped.append(parent.pid)
    named = {}

    def both_started() -> bool:
        for pid in descendants(parent.pid):
            named.setdefault(comm(pid), pid)
        return {HUB_PROCESS_NAME, EMULATOR_PROCESS_NAME} <= set(named)

    assert wait_for(both_started, START_TIMEOUT, step=0.1), named
    reaped.extend(named.values())
    children = descendants(parent.pid)
    parent.kill()
    assert parent.wait(END_TIMEOUT) == -signal.SIGKILL
    assert wait_for(lambda: not any(alive(pid) for pid in children), END_TIMEOUT), \
        {pid: comm(pid) for pid in children if alive(pid)}


# -- a taken port, and a bus where nothing answers ------------------------------------------

def test_emulate_names_the_hub_that_holds_its_port(capsys):
    from drake_skin.cli import main

    with start_hub_process(max_seconds=60) as hub:
        code = main(["emulate", "hardware_push", "--set", on_port(hub.port)])
    err = capsys.readouterr().err.strip()
    assert code == 1
    assert "\n" not in err
    assert err.startswith(f"error: socketcand hub cannot listen at 127.0.0.1:{hub.port}: the "
                          f"address is already in use, by a drake-skin socketcand hub (pid "
                          f"{hub.pid})"), err
    assert err.endswith(f"or let both sides use it with --hub 127.0.0.1:{hub.port}"), err


def test_emulate_names_a_plain_listener_on_its_port(capsys):
    from drake_skin.cli import main

    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        port = listener.getsockname()[1]
        code = main(["emulate", "hardware_push", "--set", on_port(port)])
    err = capsys.readouterr().err.strip()
    assert code == 1 and "\n" not in err
    assert err == (f"error: socketcand hub cannot listen at 127.0.0.1:{port}: the address "
                   f"is already in use, by a program that is not a socketcand server (pid "
                   f"{os.getpid()} {comm(os.getpid())!r}); stop it or use another port")


def test_no_boot_up_on_a_silent_hub_says_what_to_check():
    """The issue's case: a hub (stale, or without an emulator) accepts and relays nothing."""
    with SocketcandHub() as hub:
        hub.start()
        config = Cia402RobotConfig(bus=socketcand_config("drives", port=hub.port),
                                   startup_timeout=0.2)
        with pytest.raises(BusError) as info:
            Cia402RobotDriver(config)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith("CANopen node 1 (arm_joint1): no boot-up after NMT reset "
                           "communication within 0.2 s; no drive answered on interface "
                           f"'socketcand' channel 'drives' at 127.0.0.1:{hub.port}: is the "
                           "robot (or `drake-skin emulate` with the same scenario) running "
                           "on that bus and channel, and the bus up?"), text
    assert "A socketcand hub left over from an earlier run accepts connections" in text


def test_no_boot_up_of_one_node_names_the_nodes_that_answered():
    channel = f"lifetime_{os.getpid()}_{time.monotonic_ns()}"
    config = Cia402RobotConfig(bus=CanBusConfig(channel=channel), startup_timeout=0.3)
    first_two = config.node_ids()[:2]
    with DriveEmulator(can.Bus(interface="virtual", channel=channel), first_two) as drives:
        drives.start()
        with pytest.raises(BusError) as info:
            Cia402RobotDriver(config)
    third = config.node_ids()[2]
    assert str(info.value).endswith(
        f"no boot-up after NMT reset communication within 0.3 s; nodes {first_two} "
        f"answered on the same bus, so check node {third}'s id (hardware.cia402) and its "
        "power"), str(info.value)


def test_stopped_hardware_command_closes_its_buses_and_exits_143(reaped):
    """SIGTERM while ``drake-skin hardware`` waits for its drives' boot-up."""
    with SocketcandHub() as hub:
        hub.start()
        hardware = subprocess.Popen(
            [sys.executable, "-m", "drake_skin", "hardware", "hardware_push", "--set",
             on_port(hub.port), "--set", "{hardware: {cia402: {startup_timeout: 60.0}}}",
             "--duration", "1"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        reaped.append(hardware.pid)
        try:
            # Connected (the drive bus, after the controller's kernels compiled): stop it.
            assert wait_for(lambda: hub.num_clients >= 1 or hardware.poll() is not None,
                            BUILD_TIMEOUT, step=0.1), "drake-skin hardware never connected"
            assert hardware.poll() is None, hardware.communicate()[1][-3000:]
            hardware.send_signal(signal.SIGTERM)
            _, err = hardware.communicate(timeout=END_TIMEOUT)
        finally:
            with contextlib.suppress(OSError):
                hardware.kill()
        assert hardware.returncode == EXIT_SIGTERM, err[-3000:]
        assert "Traceback" not in err, err[-3000:]
        assert wait_for(lambda: hub.num_clients == 0, END_TIMEOUT), hub.num_clients


def test_emulate_stopped_while_it_runs_reports_and_exits_143(reaped):
    """SIGTERM once the emulated robot runs: the JSON report, exit 143, nothing left."""
    import json

    port = free_port()
    emulate, hub_pid, children = start_emulate(port, reaped)
    seen = wait_for_line(emulate.stderr, "emulating 'hardware_push'", BUILD_TIMEOUT)
    if "  frames " not in seen.partition("emulating")[2]:
        wait_for_line(emulate.stderr, "  frames ")  # its first status line, a second later
    emulate.send_signal(signal.SIGTERM)
    try:
        out, err = emulate.communicate(timeout=END_TIMEOUT)
    finally:
        emulate.kill()
    assert emulate.returncode == EXIT_SIGTERM, err[-3000:]
    assert "emulation stopped by SIGTERM" in err
    report = json.loads(out.strip().splitlines()[-1])  # valid JSON: no NaN before the start
    assert report["scenario"] == "hardware_push" and report["frames_sent"] > 0
    assert report["real_time_factor"] is None  # the drives were never enabled
    assert wait_for(lambda: not any(alive(pid) for pid in children), END_TIMEOUT)
    assert port_free(port)
