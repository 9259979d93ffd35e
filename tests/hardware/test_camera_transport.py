"""The camera transport over a real loopback socket: frames, calibration and the lockstep clock
arrive as sent; a stream that is not the protocol is refused."""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest

from hardware.camera_transport import (
    FrameClient,
    FrameServer,
    TransportError,
    encode,
    parse_url,
)
from hardware.sim.camera import StereoCamera, StereoRig
from hardware.sim.scenarios import warehouse


def rig_camera() -> StereoCamera:
    return StereoCamera(warehouse(), StereoRig().scaled(4.0), seed=3)


def test_frames_calibration_and_clock_round_trip():
    cam = rig_camera()
    mount = cam.poses(np.zeros(3), 0.0)[0]
    server = FrameServer("127.0.0.1", 0, cam.calibration(), mount)
    client = FrameClient(f"sim://127.0.0.1:{server.port}", timeout=5.0)
    try:
        cal = client.calibration
        assert np.allclose(cal.K1, cam.rig.K) and np.allclose(cal.T, [-cam.rig.baseline, 0, 0])
        assert cal.image_size == (cam.rig.width, cam.rig.height)
        assert np.allclose(client.body_to_camera, mount)
        while server.clients == 0:
            pass
        frames = [cam.render(np.array([10.0, 6.3, 1.8]), -1.57, time=0.1 * k) for k in range(3)]
        for k, f in enumerate(frames):
            server.send_frame(f.left, f.right, f.time, k)
            server.send_clock(f.time + 0.01)
        assert client.wait_until(0.21, timeout=5.0)
        assert not client.wait_until(0.5, timeout=0.05)  # the clock has not got there
        got = client.poll()
        assert [g.index for g in got] == [0, 1, 2]
        for g, f in zip(got, frames, strict=True):
            assert g.stamp == f.time
            assert np.array_equal(g.left, f.left) and np.array_equal(g.right, f.right)
        assert client.poll() == []
    finally:
        server.close()
        client.close()
    assert client.wait_until(10.0, timeout=2.0) is False and client.closed


def test_client_waits_for_a_late_server():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cam = rig_camera()
    box: dict[str, FrameServer] = {}
    timer = threading.Timer(
        0.4, lambda: box.setdefault("s", FrameServer("127.0.0.1", port, cam.calibration(), np.eye(4)))
    )
    timer.start()
    client = FrameClient(f"sim://127.0.0.1:{port}", timeout=5.0)
    client.close()
    timer.join()
    box["s"].close()


def test_bad_urls_and_streams_are_refused():
    for url in ("127.0.0.1:5000", "sim://127.0.0.1", "sim://:80", "sim://h:0", "sim://h:x"):
        with pytest.raises(TransportError):
            parse_url(url)
    with socket.create_server(("127.0.0.1", 0)) as srv:
        port = srv.getsockname()[1]

        def serve() -> None:
            conn, _ = srv.accept()
            conn.sendall(b"HTTP/1.1 200 OK\r\n\r\n" + b"x" * 20)
            conn.close()

        t = threading.Thread(target=serve)
        t.start()
        with pytest.raises(TransportError, match="no hello|bad record"):
            FrameClient(f"sim://127.0.0.1:{port}", timeout=2.0)
        t.join()
    with socket.create_server(("127.0.0.1", 0)) as srv:
        port = srv.getsockname()[1]

        def serve_frame() -> None:
            conn, _ = srv.accept()
            cam = rig_camera()
            from hardware.camera_transport import calibration_to_json

            conn.sendall(
                encode({"kind": "hello", "version": 1, "calibration": calibration_to_json(cam.calibration())})
            )
            conn.sendall(encode({"kind": "frame", "stamp": 0.0, "index": 0, "shape": [4, 4]}, b"\0" * 5))
            conn.close()

        t = threading.Thread(target=serve_frame)
        t.start()
        client = FrameClient(f"sim://127.0.0.1:{port}", timeout=2.0)
        t.join()
        assert not client.wait_until(1.0, timeout=2.0)
        assert client.closed and client.error is not None and "payload" in client.error
        assert client.poll() == []
        client.close()
