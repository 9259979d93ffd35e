"""MAVLink 2 signing: a 32-byte secret shared by both ends, in a key file.

Signing authenticates each frame (SHA-256 over the secret and the frame, 48 bits kept) and carries a
timestamp per stream that must increase, which stops replays. It does not encrypt. With signing on,
unsigned frames are refused (except those the configuration allows, e.g. RADIO_STATUS from a radio)
and counted, as are frames with a wrong signature or an old timestamp.

Frames are checked as the MAVLink C library does, and not as pymavlink 2.4 does: the hash first,
then the stream's timestamp, which is stored only for a frame whose hash is good. pymavlink stores the
timestamp before it compares the hash, so one forged frame (wrong key, a timestamp an hour ahead,
claiming a genuine stream's link id, system and component) would make every later genuine frame of
that stream look replayed; :func:`install` replaces that check on the connection.

Key file: one line of 64 hexadecimal digits (the 32 bytes). :func:`key_from_passphrase` gives the
SHA-256 of a passphrase, the convention of MAVProxy's ``signing setup`` and QGroundControl.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import struct
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import SigningError


@dataclass(frozen=True)
class SigningConfig:
    """Signing of one link.

    Attributes:
        key: the 32-byte secret.
        allow_unsigned: message names accepted unsigned (empty: refuse every unsigned frame).
        link_id: the signing link id of our outgoing stream (0-255).
    """

    key: bytes
    allow_unsigned: frozenset[str] = field(default_factory=frozenset)
    link_id: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes | bytearray) or len(self.key) != 32:
            raise SigningError("a MAVLink signing key is exactly 32 bytes")
        if not 0 <= self.link_id <= 255:
            raise SigningError(f"signing link_id = {self.link_id}: allowed range is [0, 255]")


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key of a passphrase: SHA-256 of its UTF-8 bytes."""
    return hashlib.sha256(passphrase.encode()).digest()


def load_key(path: str | Path) -> bytes:
    """Read a key file (64 hex digits); a missing or malformed file raises :class:`SigningError`."""
    p = Path(path)
    try:
        text = p.read_text().strip()
    except FileNotFoundError:
        raise SigningError(f"signing key file not found: {p}") from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise SigningError(f"{p}: expected 64 hexadecimal digits (a 32-byte key)") from None
    if len(key) != 32:
        raise SigningError(f"{p}: expected 64 hexadecimal digits, got {len(text)}")
    return key


def write_key(path: str | Path, key: bytes | None = None) -> bytes:
    """Write ``key`` (default: 32 fresh random bytes) as a key file readable by its owner only."""
    key = secrets.token_bytes(32) if key is None else key
    if len(key) != 32:
        raise SigningError("a MAVLink signing key is exactly 32 bytes")
    p = Path(path)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    return key


def install(conn: Any, cfg: SigningConfig) -> None:
    """Turn signing on for a pymavlink connection: sign what we send, check what we receive."""
    allowed = cfg.allow_unsigned
    mavlink = conn.mav

    def allow(_mav: Any, msg_id: int) -> bool:
        cls = getattr(mavlink, "mavlink_map", {}).get(msg_id) if hasattr(mavlink, "mavlink_map") else None
        if cls is None:
            from pymavlink.dialects.v20 import ardupilotmega

            cls = ardupilotmega.mavlink_map.get(msg_id)
        name = getattr(cls, "msgname", None) or getattr(cls, "name", "")
        return name in allowed

    conn.setup_signing(bytes(cfg.key), sign_outgoing=True, allow_unsigned_callback=allow, link_id=cfg.link_id)
    mavlink.check_signature = types.MethodType(check_signature, mavlink)


#: a new stream's first timestamp may be this far behind ours (10 us units: one minute), as in MAVLink
NEW_STREAM_WINDOW = 6000 * 1000


def check_signature(mav: Any, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """The signature check of a received MAVLink 2 frame (bound to a pymavlink ``MAVLink`` object):
    the 48-bit SHA-256 signature over the key and the frame first; only a frame that passes has its
    timestamp compared with its stream's (link id, system, component) and stored."""
    s = mav.signing
    expected = hashlib.sha256(bytes(s.secret_key) + bytes(msgbuf[:-6])).digest()[:6]
    if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
        return False
    tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
    timestamp = tlow + (thigh << 32)
    stream = (msgbuf[-13], src_system, src_component)
    last = s.stream_timestamps.get(stream)
    if last is not None and timestamp <= last:
        return False  # replayed or out of order
    if last is None and timestamp + NEW_STREAM_WINDOW < s.timestamp:
        return False  # a new stream far in the past
    s.stream_timestamps[stream] = timestamp
    s.timestamp = max(s.timestamp, timestamp)
    return True


def signing_counts(conn: Any) -> dict[str, int]:
    """pymavlink's own signing counters of a connection."""
    s = conn.mav.signing
    return {
        "signed": int(s.sig_count),
        "good": int(s.goodsig_count),
        "bad_signature": int(s.badsig_count),
        "rejected": int(s.reject_count),  # unsigned or badly signed, refused
        "accepted_unsigned": int(s.unsigned_count),
    }
