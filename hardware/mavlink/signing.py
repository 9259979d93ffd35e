"""MAVLink 2 signing: a 32-byte secret shared by both ends, in a key file.

Signing authenticates each frame (SHA-256 over the secret and the frame, 48 bits kept) and carries a
timestamp per stream that must increase, which stops replays. It does not encrypt. With signing on,
unsigned frames are refused (except those the configuration allows, e.g. RADIO_STATUS from a radio)
and counted, as are frames with a wrong signature or an old timestamp.

Key file: one line of 64 hexadecimal digits (the 32 bytes). :func:`key_from_passphrase` gives the
SHA-256 of a passphrase, the convention of MAVProxy's ``signing setup`` and QGroundControl.
"""

from __future__ import annotations

import hashlib
import os
import secrets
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
