"""A run watched as it goes: the log's topics served over the Foxglove WebSocket protocol
(`foxglove.websocket.v1`, foxglove-sdk's server), which Foxglove and PlotJuggler connect to.

The same names, schemas and encodings as `log.mcap` (`mcap_log.Topics`), every topic at a rate
a person watches (LIVE_RATE_HZ), published by the recorder from the rows it is handed, never by
the loop. Read-only: the server offers no client publishing, parameters or services, so a
viewer can never command the leg, and it listens on loopback unless another host is given. A
viewer that connects late gets the URDF when it subscribes to /robot_description.
"""

import contextlib
import errno
import ipaddress
import logging
import socket
from dataclasses import dataclass

import foxglove
import numpy as np
from foxglove.websocket import ServerListener

from eleg_cli.errors import ElegError
from eleg_cli.names import Group
from eleg_cli.store.mcap_log import Robot, Topics

LIVE_RATE_HZ = 50.0  # what a person watches; the log's own rates are higher
LOOPBACK = "127.0.0.1"

_log = logging.getLogger(__name__)


class LiveError(ElegError):
    """A --live address that cannot be served: malformed, or its port taken."""

    exit_code = 2


@dataclass(frozen=True)
class LiveAddress:
    """Where a run is served live (host, TCP port) and how often each topic carries a row."""

    host: str
    port: int
    rate_hz: float = LIVE_RATE_HZ

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    @property
    def is_loopback(self) -> bool:
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False


def parse_address(text: str, rate_hz: float = LIVE_RATE_HZ) -> LiveAddress:
    """`PORT` (on 127.0.0.1), `HOST:PORT` or `[IPv6]:PORT`; the port in 1–65535."""
    value = text.strip()
    host, sep, port_text = value.rpartition(":")
    if not sep:
        host = LOOPBACK
    elif host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        host = ""  # an IPv6 address without brackets: its port is ambiguous
    valid_port = port_text.isdigit() and 1 <= int(port_text) <= 65535
    if not valid_port or not host or any(c.isspace() for c in host):
        expected = "PORT, HOST:PORT or [IPv6]:PORT (port 1-65535)"
        raise LiveError(f"--live: expected {expected}, got {text!r}")
    return LiveAddress(host, int(port_text), rate_hz)


def check_free(address: LiveAddress) -> None:
    """Refuse, before anything is created, an address this machine cannot listen on: a port
    already taken, or a host that is not one of its own. Bound as the server binds (address
    reuse on), then released."""
    try:
        infos = socket.getaddrinfo(address.host, address.port, type=socket.SOCK_STREAM)
    except socket.gaierror as e:
        raise LiveError(f"--live {address.host}:{address.port}: unknown host ({e})") from None
    family, kind, proto, _, sockaddr = infos[0]
    with socket.socket(family, kind, proto) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(sockaddr)
        except OSError as e:
            why = "port in use" if e.errno == errno.EADDRINUSE else e.strerror
            raise LiveError(f"--live {address.host}:{address.port}: {why}") from None


class _Subscriptions(ServerListener):
    """The server's listener: hands the URDF to each viewer that subscribes to it."""

    def __init__(self, view: "LiveView"):
        self.view = view

    def on_subscribe(self, client, channel) -> None:
        if channel.topic == "/robot_description":
            self.view.topics.describe_robot()


class LiveView:
    """A WebSocket server with the run's topics: `write(rows)` per chunk, `add_events`, then
    `close()`. A failure to publish is logged once and ends the view, never the run."""

    def __init__(
        self,
        address: LiveAddress,
        start_ns: int,
        columns: list[str],
        groups: list[Group],
        robot: Robot | None,
        period_s: float | None = None,
    ):
        self.address = address
        self.context = foxglove.Context()
        rate = address.rate_hz
        self.topics = Topics(
            self.context, start_ns, columns, groups, robot, rate, rate, period_s, rate
        )
        listener = _Subscriptions(self) if robot is not None else None
        try:
            self.server = foxglove.start_server(
                name="eleg",
                host=address.host,
                port=address.port,
                capabilities=[],  # no publishing, parameters, services: a viewer only watches
                server_listener=listener,
                context=self.context,
            )
        except RuntimeError as e:
            raise LiveError(f"--live {address.host}:{address.port}: {e}") from None
        self.failed = False

    def write(self, rows: np.ndarray) -> None:
        if self.failed:
            return
        try:
            self.topics.write(rows)
        except Exception as e:  # noqa: BLE001 - a viewer's trouble is never the run's
            self.failed = True
            _log.warning("the live view stopped: %s", e)

    def add_events(self, events: list[dict]) -> None:
        self.topics.add_events(events)

    def close(self) -> None:
        """The last events, then the server stopped (its viewers see it close)."""
        with contextlib.suppress(Exception):
            if not self.failed:
                self.topics.write_events_until(None)
        self.server.stop()
