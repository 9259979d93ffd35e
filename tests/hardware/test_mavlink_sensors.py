"""The simulated autopilot's sensors over MAVLink (HIGHRES_IMU, ATTITUDE_QUATERNION, DISTANCE_SENSOR)
and the estimate sent back as ODOMETRY, over real loopback sockets with pymavlink."""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np

from hardware.mavlink.connection import Link
from hardware.mavlink.frames import convert, mavlink_attitude
from hardware.mavlink.sensor_stream import SensorStream, decode_distance_sensor, decode_highres_imu
from hardware.mavlink.sitl import SimulatedAutopilot
from hardware.mavlink.vision import decode_odometry_velocity, encode_odometry, odometry
from hardware.sim.imu import Imu
from hardware.sim.rangefinder import Rangefinder
from hardware.sim.scenarios import wall, warehouse
from mpc_teleop.state import VehicleState


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_sitl_publishes_imu_attitude_estimate_and_range():
    sc = wall()
    port = free_port()
    ap_link = Link(f"udpin:127.0.0.1:{port}", 1, 1)
    rx = Link(f"udpout:127.0.0.1:{port}", 1, 191)
    world = warehouse()
    stream = SensorStream(Imu(seed=1), Rangefinder(world, seed=2))
    ap = SimulatedAutopilot(world, sc.trajectory.position[0], sc.start_yaw, ap_link, sensors=stream)
    ap.armed = True  # hovering at the trajectory start (1.8 m) under its own position hold
    thread = threading.Thread(target=ap.run, kwargs={"duration": 2.0}, daemon=True)
    got: dict[str, list] = {"imu": [], "range": [], "att": []}
    try:
        rx.send(lambda mav: mav.heartbeat_encode(18, 8, 0, 0, 4))  # the udpin side learns its peer
        time.sleep(0.1)
        thread.start()
        t_end = time.monotonic() + 6.0
        while thread.is_alive() and time.monotonic() < t_end:
            for msg in rx.poll(0.05):
                kind = msg.get_type()
                if kind == "HIGHRES_IMU":
                    got["imu"].append(decode_highres_imu(msg))
                elif kind == "DISTANCE_SENSOR":
                    got["range"].append(decode_distance_sensor(msg))
                elif kind == "ATTITUDE_QUATERNION":
                    got["att"].append(mavlink_attitude([msg.q1, msg.q2, msg.q3, msg.q4]))
        thread.join(timeout=5)
    finally:
        ap.stop = True
        ap_link.close()
        rx.close()
    n_imu, n_range = len(got["imu"]), len(got["range"])
    assert 150 <= n_imu <= 201 and 30 <= n_range <= 41  # 100 Hz and 20 Hz over ~2 s
    assert len(got["att"]) == n_imu  # the attitude comes from the IMU's stream, one per sample
    assert 0 <= stream.counts["imu"] - n_imu <= 2  # loopback UDP: the last ones may still be in flight
    f = np.array([r.specific_force for r in got["imu"]])
    assert abs(float(np.median(f[:, 2])) - 9.81) < 0.2  # FLU: +g up at hover
    assert float(np.max(np.abs(np.median(f[:, :2], axis=0)))) < 0.2
    ranges = np.array([r.range for r in got["range"] if r is not None])
    assert abs(float(np.median(ranges)) - 1.8) < 0.05
    yaw = np.array([a[2] for a in got["att"]])
    yaw_err = np.abs(np.remainder(yaw - sc.start_yaw + math.pi, 2 * math.pi) - math.pi)
    assert 0.0 < float(np.median(yaw_err)) < 0.15  # an estimate, not the truth: it wanders


def test_odometry_round_trip_frames_and_covariance():
    state = VehicleState(
        12.5, np.array([3.0, -2.0, 1.5]), np.array([0.8, 0.3, -0.1]), 0.7, 0.05, -0.1, True, 0.03
    )
    odo = odometry(state, position_variance=[0.01, 0.02, 0.005])
    port = free_port()
    rx = Link(f"udpin:127.0.0.1:{port}", 1, 1)
    tx = Link(f"udpout:127.0.0.1:{port}", 1, 191)
    try:
        tx.send(lambda mav: encode_odometry(mav, odo))
        msgs = []
        t_end = time.monotonic() + 2.0
        while not msgs and time.monotonic() < t_end:
            msgs = [m for m in rx.poll(0.05) if m.get_type() == "ODOMETRY"]
    finally:
        rx.close()
        tx.close()
    msg = msgs[0]
    assert (msg.frame_id, msg.child_frame_id, msg.estimator_type) == (20, 12, 3)
    assert msg.time_usec == 12_500_000
    pos, _ = convert(vector=[msg.x, msg.y, msg.z])
    assert np.allclose(pos, state.position, atol=1e-5)
    assert np.allclose(decode_odometry_velocity(msg), state.velocity, atol=1e-5)
    roll, pitch, yaw = mavlink_attitude(list(msg.q))
    assert np.allclose([roll, pitch, yaw], [0.05, -0.1, 0.7], atol=1e-5)
    cov = list(msg.pose_covariance)
    assert np.allclose([cov[0], cov[6], cov[11]], [0.02, 0.01, 0.005])  # ENU x/y swap to FRD-as-NED
    assert math.isnan(cov[15])  # orientation unknown
    assert math.isnan(msg.velocity_covariance[0])
    default = odometry(state)  # a third of the trace per axis
    assert np.allclose([default.pose_covariance[k] for k in (0, 6, 11)], 0.01)
