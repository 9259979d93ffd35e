"""MAVLink 2 signing over loopback: the good key is accepted; unsigned, wrong-key and replayed frames
are rejected and counted."""

from __future__ import annotations

import socket

import pytest

from hardware.mavlink.connection import Link
from hardware.mavlink.errors import SigningError
from hardware.mavlink.signing import SigningConfig, key_from_passphrase, load_key, signing_counts, write_key
from tests.hardware.net import free_port


def heartbeat(mav):
    return mav.heartbeat_encode(18, 8, 0, 0, 4)


def received(link: Link, kind: str = "HEARTBEAT", timeout: float = 0.5) -> int:
    return sum(m.get_type() == kind for m in link.poll(timeout))


def test_key_files(tmp_path):
    key = write_key(tmp_path / "k")
    assert load_key(tmp_path / "k") == key
    assert (tmp_path / "k").stat().st_mode & 0o777 == 0o600
    (tmp_path / "bad").write_text("not hex\n")
    with pytest.raises(SigningError, match="64 hexadecimal"):
        load_key(tmp_path / "bad")
    with pytest.raises(SigningError, match="not found"):
        load_key(tmp_path / "missing")
    assert len(key_from_passphrase("hangar 3")) == 32


def test_signing_accepts_good_and_rejects_the_rest():
    key = key_from_passphrase("good")
    port = free_port()
    rx = Link(f"udpin:127.0.0.1:{port}", 1, 1, SigningConfig(key))
    good = Link(f"udpout:127.0.0.1:{port}", 1, 191, SigningConfig(key, link_id=1))
    plain = Link(f"udpout:127.0.0.1:{port}", 1, 192)
    wrong = Link(f"udpout:127.0.0.1:{port}", 1, 193, SigningConfig(key_from_passphrase("bad"), link_id=2))
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        good.send(heartbeat)
        assert received(rx) == 1
        assert rx.counters.rejected_signature == 0

        plain.send(heartbeat)
        assert received(rx) == 0
        assert rx.counters.rejected_signature == 1

        wrong.send(heartbeat)
        assert received(rx) == 0
        assert rx.counters.rejected_signature == 2

        # replay: the same signed bytes twice; the second has an old timestamp
        frame = bytes(heartbeat(good.mav).pack(good.mav))
        raw.sendto(frame, ("127.0.0.1", port))
        assert received(rx) == 1
        raw.sendto(frame, ("127.0.0.1", port))
        assert received(rx) == 0
        assert rx.counters.rejected_signature == 3

        counts = signing_counts(rx.conn)
        assert counts["good"] == 2 and counts["bad_signature"] == 2 and counts["rejected"] == 3
        # the link still works
        good.send(heartbeat)
        assert received(rx) == 1
    finally:
        raw.close()
        for link in (rx, good, plain, wrong):
            link.close()


def test_allowed_unsigned_message():
    key = key_from_passphrase("good")
    port = free_port()
    rx = Link(f"udpin:127.0.0.1:{port}", 1, 1, SigningConfig(key, allow_unsigned=frozenset({"RADIO_STATUS"})))
    plain = Link(f"udpout:127.0.0.1:{port}", 1, 68)
    try:
        plain.send(lambda mav: mav.radio_status_encode(200, 190, 90, 80, 70, 0, 0))
        plain.send(heartbeat)
        kinds = [m.get_type() for m in rx.poll(0.5)]
        assert kinds == ["RADIO_STATUS"]
        assert rx.counters.rejected_signature == 1
    finally:
        rx.close()
        plain.close()
