"""How to reach a CAN bus: the settings a scenario names (``hardware.skin_bus``, …).

Dataclasses only (their rules declared with :mod:`drake_skin.checks`), so that
:mod:`drake_skin.scenario` composes them without importing python-can.
:func:`drake_skin.bus.connection.open_bus` opens one.
"""

from dataclasses import dataclass, field

from drake_skin.checks import POSITIVE_INT, checked

__all__ = ["SOCKETCAND_DEFAULT_PORT", "CanBusConfig", "socketcand_config"]


@dataclass
class CanBusConfig:
    """How to open the skin's CAN bus with python-can (``can.Bus(**...)``)."""

    # python-can interface name: socketcan, pcan, kvaser, slcan, vector, virtual, ...
    interface: str = "virtual"
    # Interface channel: "can0", "PCAN_USBBUS1", "0", "/dev/ttyACM0", a virtual name...
    channel: str = "drake_skin"
    # Nominal bitrate [bit/s]; None leaves it to the interface (e.g. socketcan, set by ip link).
    bitrate: int | None = checked(POSITIVE_INT, default=1_000_000)
    # Open the bus in CAN FD mode (skin frames are classic; FD frames are rejected).
    fd: bool = False
    # Also receive the frames this process sends.
    receive_own_messages: bool = False
    # Further keyword arguments for the interface (e.g. {serial: 12345} or {tty_baudrate: ...}).
    kwargs: dict[str, str | int | float | bool] = field(default_factory=dict)

    def bus_kwargs(self) -> dict:
        """Keyword arguments of ``can.Bus`` (python-can config files are ignored)."""
        kwargs = dict(self.kwargs)
        kwargs.update(interface=self.interface, channel=self.channel,
                      receive_own_messages=self.receive_own_messages, ignore_config=True)
        if self.bitrate is not None:
            kwargs["bitrate"] = int(self.bitrate)
        if self.fd:
            kwargs["fd"] = True
        return kwargs


#: socketcand's registered default TCP port.
SOCKETCAND_DEFAULT_PORT = 29536


def socketcand_config(channel: str = "drake_skin", *, host: str = "127.0.0.1",
                      port: int = SOCKETCAND_DEFAULT_PORT, **kwargs) -> CanBusConfig:
    """A CanBusConfig for python-can's socketcand client (``kwargs`` go to ``can.Bus``)."""
    return CanBusConfig(interface="socketcand", channel=channel, bitrate=None,
                        kwargs={"host": host, "port": port, **kwargs})
