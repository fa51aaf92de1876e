"""Tests of drake_skin.bus.transport: open_bus, the socketcand hub, buses across processes.

The cross-process tests run on a SocketcandHub; with ``DRAKE_SKIN_TEST_CAN=
interface:channel`` (e.g. ``socketcan:vcan0``) the same tests run on that bus.
"""

import multiprocessing
import os
import socket
import time

import can
import pytest
from pydrake.common.yaml import yaml_load_typed

from drake_skin.bus.config import CanBusConfig, socketcand_config
from drake_skin.bus.connection import describe, is_loopback, open_bus
from drake_skin.bus.transport import SocketcandHub, _parse_send, spawn_on_bus, start_hub_process
from drake_skin.errors import BusError


@pytest.fixture
def hub():
    with SocketcandHub() as h:
        h.start()
        yield h


@pytest.fixture
def shared_bus(request):
    """A bus two processes can share: a SocketcandHub, or $DRAKE_SKIN_TEST_CAN."""
    spec = os.environ.get("DRAKE_SKIN_TEST_CAN")
    if spec:
        interface, _, channel = spec.partition(":")
        yield CanBusConfig(interface=interface, channel=channel, bitrate=None)
        return
    with SocketcandHub() as h:
        h.start()
        yield socketcand_config(request.node.name, port=h.port)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _numbered(i: int) -> can.Message:
    return can.Message(arbitration_id=0x100 + i % 0x80, data=i.to_bytes(4, "little"),
                       is_extended_id=False)


# -- children (module-level so that a spawned process can import them) --------------------

def _child_send(bus: can.BusABC, n: int, ready) -> None:
    assert ready.wait(30)
    for i in range(n):
        bus.send(_numbered(i))
    time.sleep(0.5)  # let the hub flush before the socket closes


def _child_receive(bus: can.BusABC, n: int, ready, results) -> None:
    ready.set()
    got, in_order, deadline = 0, True, time.monotonic() + 30
    while got < n and time.monotonic() < deadline:
        msg = bus.recv(0.5)
        if msg is None:
            continue
        in_order &= int.from_bytes(msg.data, "little") == got
        got += 1
    results.put((got, in_order))


def _child_echo(bus: can.BusABC, n: int, ready) -> None:
    ready.set()
    deadline = time.monotonic() + 30
    echoed = 0
    while echoed < n and time.monotonic() < deadline:
        msg = bus.recv(0.5)
        if msg is not None:
            bus.send(can.Message(arbitration_id=msg.arbitration_id + 1, data=msg.data,
                                 is_extended_id=False))
            echoed += 1


# -- open_bus ----------------------------------------------------------------------------

def test_open_virtual_bus_and_describe():
    config = CanBusConfig(channel="transport_virtual", bitrate=500_000,
                          kwargs={"preserve_timestamps": False})
    with open_bus(config) as a, open_bus(config) as b:
        a.send(can.Message(arbitration_id=0x12, data=b"\x01\x02", is_extended_id=False))
        msg = b.recv(1.0)
    assert msg is not None and msg.arbitration_id == 0x12 and bytes(msg.data) == b"\x01\x02"
    assert describe(config) == "interface 'virtual' channel 'transport_virtual'"
    assert describe(socketcand_config("x", port=5)) == \
        "interface 'socketcand' channel 'x' at 127.0.0.1:5"


def test_bus_config_loads_from_yaml():
    config = yaml_load_typed(schema=CanBusConfig, data="""
        interface: socketcand
        channel: robot
        kwargs: {host: 127.0.0.1, port: 30000, connect_timeout: 0.5}
    """)
    assert (config.interface, config.channel) == ("socketcand", "robot")
    assert config.kwargs == {"host": "127.0.0.1", "port": 30000, "connect_timeout": 0.5}


def test_unknown_interface_is_a_bus_error_naming_it():
    with pytest.raises(BusError, match="interface 'no_such_can' channel 'x'"):
        open_bus(CanBusConfig(interface="no_such_can", channel="x"))


def test_socketcand_without_server_fails_fast_naming_interface_channel_address():
    port = _free_port()
    config = socketcand_config("robot", port=port, connect_timeout=0.2)
    start = time.monotonic()
    with pytest.raises(BusError) as info:
        open_bus(config)
    elapsed = time.monotonic() - start
    text = str(info.value)
    assert "interface 'socketcand'" in text and "channel 'robot'" in text
    assert f"127.0.0.1:{port}" in text
    assert elapsed < 5.0  # python-can alone would retry for 10 s


def test_virtual_cannot_be_shared_with_a_process():
    with pytest.raises(ValueError, match="in-process only"):
        spawn_on_bus(CanBusConfig(), _child_echo, 1, None)


# -- the hub -----------------------------------------------------------------------------

@pytest.mark.parametrize(("command", "expected"), [
    ("send 123 3 1 2 ff", ("123", "0102ff")),
    ("send 7FF 0", ("7FF", "")),
    ("send 1ABCDEF0 8 0 1 2 3 4 5 6 7", ("1ABCDEF0", "0001020304050607")),
    ("send 00000005 1 a", ("00000005", "0a")),  # an 8-digit id stays extended
    ("send 123 2 1", None),  # dlc does not match the data
    ("send 123 9 0 0 0 0 0 0 0 0 0", None),
    ("send zz 1 1", None),
    ("open can0", None),
])
def test_parse_send(command, expected):
    assert _parse_send(command) == expected


def test_hub_is_loopback_only():
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.0.2.2")
    with pytest.raises(ValueError, match="loopback"):
        SocketcandHub("0.0.0.0")
    with pytest.raises(ValueError, match="loopback"):
        start_hub_process("0.0.0.0")


def test_hub_relays_to_others_on_the_same_channel_only(hub):
    a_cfg = socketcand_config("left", port=hub.port)
    other = socketcand_config("right", port=hub.port)
    with open_bus(a_cfg) as a, open_bus(a_cfg) as b, open_bus(other) as c:
        frames = [
            can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
            can.Message(arbitration_id=0x1ABCDEF0, data=bytes(range(8)), is_extended_id=True),
            can.Message(arbitration_id=0x5, data=b"\xff", is_extended_id=True),
        ]
        for frame in frames:
            a.send(frame)
        got = [b.recv(2.0) for _ in frames]
        assert a.recv(0.2) is None  # never echoed to the sender
        assert c.recv(0.2) is None  # another channel is another bus
    for sent, received in zip(frames, got, strict=True):
        assert received is not None
        assert received.arbitration_id == sent.arbitration_id
        assert received.is_extended_id == sent.is_extended_id
        assert bytes(received.data) == bytes(sent.data)
    assert hub.frames_relayed == len(frames)


def test_hub_shutdown_is_idempotent():
    hub = SocketcandHub().start()
    port = hub.port
    hub.shutdown()
    hub.shutdown()
    with pytest.raises(BusError):
        open_bus(socketcand_config(port=port, connect_timeout=0.1))


# -- across processes ---------------------------------------------------------------------

N_FRAMES = 3000


def test_child_process_sends_frames_parent_receives_all_in_order(shared_bus):
    config = shared_bus
    ctx = multiprocessing.get_context("spawn")
    ready = ctx.Event()
    with open_bus(config) as bus:
        child = spawn_on_bus(config, _child_send, N_FRAMES, ready)
        ready.set()  # our bus is open, so nothing the child sends is lost
        got, in_order, start, deadline = 0, True, None, time.monotonic() + 60
        while got < N_FRAMES and time.monotonic() < deadline:
            msg = bus.recv(0.5)
            if msg is None:
                continue
            start = start or time.perf_counter()
            in_order &= int.from_bytes(msg.data, "little") == got
            got += 1
        elapsed = time.perf_counter() - start
        child.join(30)
    assert child.exitcode == 0
    assert got == N_FRAMES and in_order
    rate = got / elapsed
    print(f"child → parent: {rate:.0f} frames/s")
    assert rate > 500  # generous: about 60k frames/s measured on this machine


def test_parent_sends_frames_child_receives_all_in_order(shared_bus):
    config = shared_bus
    ctx = multiprocessing.get_context("spawn")
    ready, results = ctx.Event(), ctx.Queue()
    with open_bus(config) as bus:
        child = spawn_on_bus(config, _child_receive, N_FRAMES, ready, results)
        assert ready.wait(30)  # set once the child's bus is open
        for i in range(N_FRAMES):
            bus.send(_numbered(i))
        got, in_order = results.get(timeout=60)
        child.join(30)
    assert child.exitcode == 0
    assert (got, in_order) == (N_FRAMES, True)


def test_round_trip_latency_through_a_hub_process():
    with start_hub_process(max_seconds=60) as hub_process:
        config = hub_process.config("rtt")
        ctx = multiprocessing.get_context("spawn")
        ready = ctx.Event()
        n = 300
        with open_bus(config) as bus:
            child = spawn_on_bus(config, _child_echo, n, ready)
            assert ready.wait(30)
            time.sleep(0.2)
            rtts = []
            for i in range(n):
                start = time.perf_counter()
                bus.send(can.Message(arbitration_id=0x200, data=[i & 0xFF],
                                     is_extended_id=False))
                reply = bus.recv(2.0)
                assert reply is not None and reply.arbitration_id == 0x201
                assert reply.data[0] == i & 0xFF
                rtts.append(time.perf_counter() - start)
            child.join(30)
    assert child.exitcode == 0
    rtts.sort()
    median = rtts[len(rtts) // 2]
    print(f"round trip: median {median * 1e6:.0f} µs, max {rtts[-1] * 1e6:.0f} µs")
    assert median < 0.05  # generous: about 0.1 ms measured on this machine
