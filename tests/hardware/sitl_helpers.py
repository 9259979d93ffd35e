"""Helpers of the tests that run ``mpc-teleop sitl`` and ``mpc-teleop fly`` as processes."""

from __future__ import annotations

import csv
import socket

import numpy as np

from tests.hardware.net import free_port


def free_port_pair() -> int:
    """A free UDP port on 127.0.0.1 whose next port is free for TCP (the camera's)."""
    while True:
        port = free_port()
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port + 1))
            except OSError:
                continue
        return port


def read_csv(path) -> dict[str, np.ndarray]:
    rows = list(csv.DictReader(path.open()))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def with_truth(fly: dict[str, np.ndarray], truth: dict[str, np.ndarray], world) -> dict[str, np.ndarray]:
    """``fly_series.csv`` with the simulated autopilot's truth (``sitl_series.csv``) at the same
    instants: both are stamped on the autopilot's clock. Adds x, y, z, vx, vy, vz, speed and the
    true clearance (m, m/s)."""
    index = {round(t * 1000): k for k, t in enumerate(truth["t"])}
    rows = np.array([index[round(t * 1000)] for t in fly["t"]])
    s = dict(fly)
    for k in ("x", "y", "z", "vx", "vy", "vz"):
        s[k] = truth[k][rows]
    s["speed"] = np.sqrt(s["vx"] ** 2 + s["vy"] ** 2 + s["vz"] ** 2)
    s["clearance_true"] = world.signed_distance(np.c_[s["x"], s["y"], s["z"]])
    return s
