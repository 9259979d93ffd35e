"""Stereo frames over a local TCP socket: how the simulated autopilot's camera reaches ``fly``.

``mpc-teleop sitl --camera-port PORT`` serves the simulated stereo rig on ``127.0.0.1:PORT``;
``mpc-teleop fly --camera sim://127.0.0.1:PORT`` reads it. The server speaks first and only; the
client never writes. Every record is::

    b"MTSF" | header length (uint32, big-endian) | payload length (uint32, big-endian)
            | header (UTF-8 JSON object) | payload (bytes)

Its header's ``kind`` is one of:

- ``hello`` (first, once): ``version`` (1), ``calibration`` (the pair's :class:`StereoCalibration`:
  ``K1``, ``D1``, ``K2``, ``D2``, ``R``, ``T`` as nested lists, ``image_size`` [width, height] px) and
  ``body_to_camera`` (4x4 T_body_cam of the left camera, m, OpenCV camera axes); no payload;
- ``frame``: ``stamp`` (exposure time on the autopilot's clock, the ``time_boot`` of its MAVLink
  messages, s), ``index``, ``shape`` ([H, W] or [H, W, 3]) and ``skew`` (s); the payload is the left
  image then the right one, uint8, row-major;
- ``clock``: ``stamp``: the sender's clock reached ``stamp`` and every frame exposed until then has
  been sent. A lockstep reader waits for it (:meth:`FrameClient.wait_until`) so that it sees each
  frame at the same simulated time on every run;
- ``bye``: the server is closing.

The payload is raw, not compressed: on loopback a 640x480 pair is 614 kB, well under a millisecond
to copy; over a real network a compressed stream (or shared memory on one board) is the better
choice.
"""

from __future__ import annotations

import json
import socket
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from perception.errors import FrameError
from perception.stereo import StereoCalibration

MAGIC = b"MTSF"
VERSION = 1
_PREFIX = struct.Struct(">4sII")
MAX_HEADER = 1 << 16  # bytes
MAX_PAYLOAD = 64 << 20  # bytes: two 4k colour images fit


class TransportError(FrameError):
    """The camera stream cannot be opened, or sent something that is not this protocol."""


@dataclass(frozen=True)
class TransportFrame:
    """One stereo pair as it came over the socket.

    Attributes:
        left: (H, W) or (H, W, 3) uint8.
        right: same shape.
        stamp: exposure time, s (the autopilot's clock).
        index: the server's frame counter.
        skew: time between the two exposures, s.
    """

    left: NDArray[np.uint8]
    right: NDArray[np.uint8]
    stamp: float
    index: int
    skew: float = 0.0


def parse_url(url: str) -> tuple[str, int]:
    """``sim://HOST:PORT`` -> (host, port)."""
    if not url.startswith("sim://"):
        raise TransportError(f"camera stream {url!r}: expected sim://HOST:PORT")
    host, sep, port = url[len("sim://") :].rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise TransportError(f"camera stream {url!r}: expected sim://HOST:PORT")
    return host, int(port)


def calibration_to_json(cal: StereoCalibration) -> dict[str, Any]:
    return {
        "K1": np.asarray(cal.K1).tolist(),
        "D1": np.asarray(cal.D1).ravel().tolist(),
        "K2": np.asarray(cal.K2).tolist(),
        "D2": np.asarray(cal.D2).ravel().tolist(),
        "R": np.asarray(cal.R).tolist(),
        "T": np.asarray(cal.T).ravel().tolist(),
        "image_size": [int(cal.image_size[0]), int(cal.image_size[1])],
    }


def calibration_from_json(d: dict[str, Any]) -> StereoCalibration:
    try:
        return StereoCalibration(
            K1=np.asarray(d["K1"], dtype=float),
            D1=np.asarray(d["D1"], dtype=float),
            K2=np.asarray(d["K2"], dtype=float),
            D2=np.asarray(d["D2"], dtype=float),
            R=np.asarray(d["R"], dtype=float),
            T=np.asarray(d["T"], dtype=float),
            image_size=(int(d["image_size"][0]), int(d["image_size"][1])),
        )
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise TransportError(f"camera stream: bad calibration in hello: {exc!r}") from None


def encode(header: dict[str, Any], payload: bytes = b"") -> bytes:
    """One record (see the module docstring)."""
    h = json.dumps(header, separators=(",", ":")).encode()
    return _PREFIX.pack(MAGIC, len(h), len(payload)) + h + payload


class FrameServer:
    """The sending side: accepts readers on ``host:port`` and sends each of them every record.

    Sends block until the kernel took the data (a reader that does not keep up slows the sender,
    which is what a lockstep simulation wants); a reader that went away is dropped.

    Args:
        host, port: where to listen (port 0: any free port, see :attr:`port`).
        calibration: the pair's calibration, sent in the hello.
        body_to_camera: 4x4 T_body_cam of the left camera.
    """

    def __init__(
        self, host: str, port: int, calibration: StereoCalibration, body_to_camera: NDArray[np.float64]
    ) -> None:
        self._hello = encode(
            {
                "kind": "hello",
                "version": VERSION,
                "calibration": calibration_to_json(calibration),
                "body_to_camera": np.asarray(body_to_camera, dtype=float).tolist(),
            }
        )
        try:
            self._sock = socket.create_server((host, port))
        except OSError as exc:
            raise TransportError(f"cannot serve the camera on {host}:{port}: {exc}") from None
        self.port = int(self._sock.getsockname()[1])
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._closed = False
        self.frames_sent = 0
        self._thread = threading.Thread(target=self._accept, name="camera-server", daemon=True)
        self._thread.start()

    @property
    def clients(self) -> int:
        with self._lock:
            return len(self._clients)

    def _accept(self) -> None:
        while not self._closed:
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            try:
                conn.sendall(self._hello)
            except OSError:
                conn.close()
                continue
            with self._lock:
                self._clients.append(conn)

    def _send(self, record: bytes) -> None:
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            try:
                c.sendall(record)
            except OSError:
                with self._lock:
                    if c in self._clients:
                        self._clients.remove(c)
                c.close()

    def send_frame(
        self, left: NDArray[np.uint8], right: NDArray[np.uint8], stamp: float, index: int, skew: float = 0.0
    ) -> None:
        left = np.ascontiguousarray(left, dtype=np.uint8)
        right = np.ascontiguousarray(right, dtype=np.uint8)
        if left.shape != right.shape:
            raise TransportError(f"left and right images differ: {left.shape} vs {right.shape}")
        header = {"kind": "frame", "stamp": float(stamp), "index": int(index), "shape": list(left.shape)}
        if skew:
            header["skew"] = float(skew)
        self._send(encode(header, left.tobytes() + right.tobytes()))
        self.frames_sent += 1

    def send_clock(self, stamp: float) -> None:
        self._send(encode({"kind": "clock", "stamp": float(stamp)}))

    def close(self) -> None:
        if self._closed:
            return
        self._send(encode({"kind": "bye"}))
        self._closed = True
        try:
            self._sock.close()
        except OSError:
            pass
        with self._lock:
            for c in self._clients:
                c.close()
            self._clients.clear()


def _read_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(min(n - len(buf), 1 << 20))
        if not chunk:
            raise ConnectionError("camera stream closed")
        buf += chunk
    return bytes(buf)


def read_record(sock: socket.socket) -> tuple[dict[str, Any], bytes]:
    """One record from ``sock`` (raises :class:`TransportError` on anything else)."""
    magic, hlen, plen = _PREFIX.unpack(_read_exact(sock, _PREFIX.size))
    if magic != MAGIC:
        raise TransportError(f"camera stream: bad record prefix {magic!r}")
    if hlen > MAX_HEADER or plen > MAX_PAYLOAD:
        raise TransportError(f"camera stream: record too large ({hlen} + {plen} bytes)")
    try:
        header = json.loads(_read_exact(sock, hlen))
    except (ValueError, UnicodeDecodeError) as exc:
        raise TransportError(f"camera stream: bad header: {exc}") from None
    if not isinstance(header, dict) or not isinstance(header.get("kind"), str):
        raise TransportError("camera stream: a header without a kind")
    return header, _read_exact(sock, plen) if plen else b""


def decode_frame(header: dict[str, Any], payload: bytes) -> TransportFrame:
    try:
        shape = tuple(int(x) for x in header["shape"])
        stamp, index = float(header["stamp"]), int(header["index"])
        skew = float(header.get("skew", 0.0))
    except (KeyError, TypeError, ValueError) as exc:
        raise TransportError(f"camera stream: bad frame header: {exc!r}") from None
    size = int(np.prod(shape)) if len(shape) in (2, 3) and all(s > 0 for s in shape) else -1
    if size < 0 or len(payload) != 2 * size or not np.isfinite(stamp):
        raise TransportError(f"camera stream: frame of shape {shape} with {len(payload)} payload bytes")
    data = np.frombuffer(payload, dtype=np.uint8)
    return TransportFrame(
        data[:size].reshape(shape).copy(), data[size:].reshape(shape).copy(), stamp, index, skew
    )


class FrameClient:
    """The reading side: connects (retrying for ``timeout`` s while the server starts), reads the
    hello, then receives records in a thread.

    Args:
        url: ``sim://HOST:PORT``.
        timeout: how long to keep trying to connect, s.
        max_frames: frames kept when nobody polls (the oldest are dropped and counted).
    """

    def __init__(self, url: str, timeout: float = 10.0, max_frames: int = 64) -> None:
        host, port = parse_url(url)
        self.url = url
        deadline = time.monotonic() + timeout
        while True:
            try:
                self._sock = socket.create_connection((host, port), timeout=max(timeout, 0.1))
                break
            except OSError as exc:
                if time.monotonic() > deadline:
                    raise TransportError(f"cannot connect to the camera stream {url}: {exc}") from None
                time.sleep(0.1)
        try:
            header, _ = read_record(self._sock)
        except (OSError, ConnectionError) as exc:
            raise TransportError(f"camera stream {url}: no hello: {exc}") from None
        if header.get("kind") != "hello" or header.get("version") != VERSION:
            raise TransportError(f"camera stream {url}: expected a version {VERSION} hello, got {header}")
        self.calibration = calibration_from_json(header.get("calibration", {}))
        mount = np.asarray(header.get("body_to_camera", np.eye(4)), dtype=float)
        if mount.shape != (4, 4) or not np.all(np.isfinite(mount)):
            raise TransportError(f"camera stream {url}: bad body_to_camera")
        self.body_to_camera = mount
        self._sock.settimeout(None)
        self._frames: deque[TransportFrame] = deque()
        self._max = max_frames
        self._cond = threading.Condition()
        self.clock = -np.inf  # the newest clock record, s
        self.closed = False
        self.error: str | None = None
        self.received = 0
        self.dropped = 0
        self._thread = threading.Thread(target=self._read, name="camera-client", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            while True:
                header, payload = read_record(self._sock)
                kind = header["kind"]
                with self._cond:
                    if kind == "frame":
                        self._frames.append(decode_frame(header, payload))
                        self.received += 1
                        while len(self._frames) > self._max:
                            self._frames.popleft()
                            self.dropped += 1
                    elif kind == "clock":
                        self.clock = max(self.clock, float(header["stamp"]))
                    elif kind == "bye":
                        break
                    self._cond.notify_all()
        except (OSError, ConnectionError, TransportError, KeyError, TypeError, ValueError) as exc:
            self.error = f"{type(exc).__name__}: {exc}"
        with self._cond:
            self.closed = True
            self._cond.notify_all()

    def wait_until(self, stamp: float, timeout: float) -> bool:
        """Block until the server's clock reached ``stamp`` (s) or ``timeout`` (wall s) passed, or
        the stream closed; True when it reached it."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self.clock < stamp - 1e-9 and not self.closed:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return self.clock >= stamp - 1e-9

    def poll(self) -> list[TransportFrame]:
        """The frames received since the last call, oldest first."""
        with self._cond:
            out = list(self._frames)
            self._frames.clear()
        return out

    def close(self) -> None:
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._sock.close()
