"""Ground-station parameters and errors."""

from __future__ import annotations

import ipaddress
import math
import secrets
from dataclasses import dataclass, replace

from mpc_teleop.errors import MpcTeleopError


class GroundStationError(MpcTeleopError):
    """The ground station cannot start as configured (bad option, port in use, missing token)."""


def is_loopback(host: str) -> bool:
    """True when ``host`` names only this machine (127.0.0.0/8, ::1, ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _check_range(name: str, value: float, lo: float, hi: float) -> None:
    if not isinstance(value, int | float) or not math.isfinite(value) or not lo <= value <= hi:
        raise GroundStationError(f"{name} = {value!r} is out of range [{lo}, {hi}]")


@dataclass(frozen=True)
class GroundStationConfig:
    """Where the ground station listens and how much it accepts.

    Attributes:
        host: interface both servers bind; 127.0.0.1 by default. Any other address serves the LAN
            and then every operation (reading telemetry included) needs the access token.
        ws_port: rosbridge WebSocket port (9090 is rosbridge's own default; 0 picks a free port).
        http_port: port of the page (0 picks a free port).
        token: access token. Commands (publishing operator input, control services) always need
            it; on the LAN everything does. Empty: a random one is generated at start.
        telemetry_rate_hz: telemetry published to the page, Hz (10-20 in the paper's spirit).
        max_clients: simultaneous WebSocket clients; more are refused with HTTP 503.
        max_frame_bytes: largest incoming frame; a bigger one closes that client, B.
        client_queue: messages buffered per client; a slow client loses the oldest.
        inbox_size: messages buffered between the control loop and the server thread; when the
            server falls behind, new telemetry is dropped, never waited for.
        max_messages_per_s: sustained incoming message rate per client; the excess is dropped.
        burst_messages: incoming messages a client may send at once above that rate.
        max_subscriptions: subscriptions per client.
        deadman_timeout: operator input older than this is replaced by a stop (link lost), s.
        token_for_read: reading (subscribe, services) needs the token too; None: only when serving
            the LAN.
        allowed_origins: browser origins (``http://host:port``) allowed to open the WebSocket besides
            the page's own; ``("*",)`` allows any. A browser always sends its page's Origin, so a page
            served elsewhere (another local port included) is refused with HTTP 403. Clients that send
            no Origin (roslibpy, scripts) are not browsers and are let in (the token still applies).
        http_timeout: an HTTP connection idle this long is closed, s.
        http_backlog: connections waiting to be accepted by the page's server.
    """

    host: str = "127.0.0.1"
    ws_port: int = 9090
    http_port: int = 8080
    token: str = ""
    telemetry_rate_hz: float = 15.0
    max_clients: int = 16
    max_frame_bytes: int = 65536
    client_queue: int = 64
    inbox_size: int = 256
    max_messages_per_s: float = 200.0
    burst_messages: int = 400
    max_subscriptions: int = 64
    deadman_timeout: float = 0.5
    token_for_read: bool | None = None
    allowed_origins: tuple[str, ...] = ()
    http_timeout: float = 10.0
    http_backlog: int = 128

    def __post_init__(self) -> None:
        if not isinstance(self.host, str) or not self.host:
            raise GroundStationError(f"host = {self.host!r} must be a host name or address")
        _check_range("ws_port", self.ws_port, 0, 65535)
        _check_range("http_port", self.http_port, 0, 65535)
        _check_range("telemetry_rate_hz", self.telemetry_rate_hz, 0.5, 100.0)
        _check_range("max_clients", self.max_clients, 1, 1024)
        _check_range("max_frame_bytes", self.max_frame_bytes, 1024, 16 * 2**20)
        _check_range("client_queue", self.client_queue, 1, 100000)
        _check_range("inbox_size", self.inbox_size, 1, 100000)
        _check_range("max_messages_per_s", self.max_messages_per_s, 1.0, 1e6)
        _check_range("burst_messages", self.burst_messages, 1, 1e6)
        _check_range("max_subscriptions", self.max_subscriptions, 1, 10000)
        _check_range("deadman_timeout", self.deadman_timeout, 0.05, 10.0)
        _check_range("http_timeout", self.http_timeout, 0.5, 600.0)
        _check_range("http_backlog", self.http_backlog, 1, 4096)
        if not isinstance(self.allowed_origins, tuple) or not all(
            isinstance(o, str) and (o == "*" or o.startswith(("http://", "https://")))
            for o in self.allowed_origins
        ):
            raise GroundStationError(
                f"allowed_origins = {self.allowed_origins!r}: a tuple of 'http(s)://host[:port]' or '*'"
            )
        if self.token and len(self.token) < 8:
            raise GroundStationError("token must be at least 8 characters long")

    @property
    def on_lan(self) -> bool:
        """True when the servers are reachable from other machines."""
        return not is_loopback(self.host)

    @property
    def read_needs_token(self) -> bool:
        """True when subscribing and calling services need the token."""
        return self.on_lan if self.token_for_read is None else bool(self.token_for_read)

    def with_token(self) -> GroundStationConfig:
        """This configuration, with a random token when none was given."""
        return self if self.token else replace(self, token=secrets.token_urlsafe(12))
