"""A MAVLink 2 link over pymavlink, with its counters.

pymavlink chooses its wire protocol when ``mavutil`` is first imported: MAVLink 1 unless the
environment holds ``MAVLINK20=1``, and MAVLink 1 cannot sign. :func:`mavutil` sets the variable before
the import and refuses to go on if pymavlink was already imported as MAVLink 1.

UDP: ``udpin:HOST:PORT`` binds and sends to the peers it has heard (what it sends before is dropped);
``udpout:HOST:PORT`` sends first, so the ``udpout`` side must speak first (its heartbeat does).
A ``udpin`` link admits a sender as a peer (one that then receives everything sent) only once a
message from it has been accepted: with signing on, a correctly signed one; without signing, any
well-formed MAVLink message. (pymavlink alone adds every sender of any datagram.)
"""

from __future__ import annotations

import errno
import os
import select
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from .errors import ConnectError, ProtocolError
from .signing import SigningConfig, install


def mavutil() -> ModuleType:
    """pymavlink's ``mavutil``, speaking MAVLink 2."""
    if "pymavlink.mavutil" not in sys.modules:
        os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil as mu

    if mu.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
        raise ProtocolError(
            "pymavlink was imported speaking MAVLink 1 (set MAVLINK20=1 before importing it); "
            "signing and MAVLink 2 fields need MAVLink 2"
        )
    return mu


@dataclass
class LinkCounters:
    """What a link received and refused."""

    received: Counter[str]
    malformed: int = 0  # bad prefix, bad CRC, truncated or undecodable
    rejected_signature: int = 0  # unsigned, wrong key or replayed while signing is on
    unexpected: int = 0  # well-formed but nothing this end handles, or not addressed to it
    invalid: int = 0  # well-formed but with values out of range (NaN, bad quaternion...)

    def as_dict(self) -> dict[str, Any]:
        return {
            "received": dict(self.received),
            "malformed": self.malformed,
            "rejected_signature": self.rejected_signature,
            "unexpected": self.unexpected,
            "invalid": self.invalid,
        }


class Link:
    """One MAVLink endpoint.

    Args:
        url: a pymavlink connection string (``udpin:127.0.0.1:14540``, ``udpout:...``, ``/dev/ttyACM0``).
        system: our system id.
        component: our component id (191 for an onboard controller, 1 for an autopilot).
        signing: MAVLink 2 signing, or None.
        baud: serial speed when ``url`` is a device.
    """

    def __init__(
        self,
        url: str,
        system: int,
        component: int,
        signing: SigningConfig | None = None,
        baud: int = 921600,
    ) -> None:
        mu = mavutil()
        try:
            self.conn = mu.mavlink_connection(
                url, source_system=system, source_component=component, baud=baud, autoreconnect=True
            )
        except Exception as exc:  # pymavlink raises bare OSError/ValueError/SerialException
            raise ConnectError(f"cannot open MAVLink connection '{url}': {exc}") from None
        self.url = url
        self.mav = self.conn.mav
        self.mavlink = mu.mavlink
        self.counters = LinkCounters(Counter())
        self.signing = signing
        self._sender: Any = None  # where the last datagram came from (udpin), until admitted
        if signing is not None:
            install(self.conn, signing)
        if getattr(self.conn, "udp_server", False) and hasattr(self.conn, "clients"):
            self.conn.recv = self._recv_unadmitted

    def _recv_unadmitted(self, n: int | None = None) -> bytes | str:
        """pymavlink's udpin receive, without adding the sender to its clients (see :meth:`poll`)."""
        conn = self.conn
        try:
            data, self._sender = conn.port.recvfrom(65535)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return ""
            raise
        return bytes(data)

    def _admit(self, msg: Any) -> None:
        if self._sender is None:
            return
        if self.signing is not None and not getattr(msg, "_signed", False):
            return  # an unsigned message (even one allowed through) does not make a peer
        self.conn.clients.add(self._sender)
        self.conn.clients_last_alive[self._sender] = time.time()

    @property
    def peers(self) -> set[Any]:
        """The addresses a ``udpin`` link sends to (empty for other links)."""
        return set(getattr(self.conn, "clients", set()))

    def fileno(self) -> int | None:
        fd = getattr(self.conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    def wait(self, timeout: float) -> bool:
        """Block until data may be readable or ``timeout`` (s) passes."""
        fd = self.fileno()
        if fd is None:
            time.sleep(max(timeout, 0.0))
            return True
        r, _, _ = select.select([fd], [], [], max(timeout, 0.0))
        return bool(r)

    def poll(self, timeout: float = 0.0, limit: int = 1000) -> list[Any]:
        """Every good message waiting (after at most ``timeout`` s of waiting for the first).

        Malformed data and messages refused by signing are counted, never returned.
        """
        out: list[Any] = []
        if timeout > 0:
            self.wait(timeout)
        for _ in range(limit):
            try:
                msg = self.conn.recv_msg()
            except Exception:  # a parser that raises is malformed input
                self.counters.malformed += 1
                continue
            if msg is None:
                break
            kind = msg.get_type()
            if kind.startswith("UNKNOWN_"):  # a frame that decoded to no known message id
                self.counters.malformed += 1
                continue
            if kind == "BAD_DATA":
                if "signature" in str(getattr(msg, "reason", "")).lower():
                    self.counters.rejected_signature += 1
                else:
                    self.counters.malformed += 1
                continue
            self.counters.received[kind] += 1
            self._admit(msg)
            out.append(msg)
        return out

    def count_unexpected(self, msgs: Iterable[Any]) -> None:
        for _ in msgs:
            self.counters.unexpected += 1

    def send(self, build: Callable[[Any], Any]) -> None:
        """Send ``build(mav)``'s message; a socket error is dropped (UDP is lossy anyway)."""
        try:
            self.conn.mav.send(build(self.conn.mav))
        except OSError:
            pass

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:
            pass
