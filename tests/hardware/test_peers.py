"""The simulated autopilot against real MAVLink peers from PyPI.

- MAVProxy as a router between ``mpc-teleop fly`` and ``mpc-teleop sitl``: the wall mission through
  it stops where the direct flight stops (within 0.02 m). The direct flight is signed, and a forged
  frame (wrong key, timestamp an hour ahead, claiming ``fly``'s stream) is sent to the autopilot in
  the middle of it: the signed flight goes on.
- MAVProxy between the two in real time (not lockstep), the autopilot sending TIMESYNC requests as
  ArduPilot does: ``fly`` measures its command latency by its own round trips through the router,
  and the autopilot's round trips through it find ``fly``'s clock on its own (the offset is near 0,
  so external-vision stamps need no correction).
- MAVSDK (the ``mavsdk`` 4.x native binding) with every address at its default: a ground station on
  ``udpin://0.0.0.0:14550`` and an offboard client on ``udpin://0.0.0.0:14540``, against ``sitl``
  with its defaults (it sends to 14540 and 14550, as PX4 SITL). Connect, arm, take off, offboard
  attitude, hold, land; rates set on one link leave the other unchanged.

The peers come with the ``peers`` extra (mavsdk) and MAVProxy (installed by ``.ci/run`` without its
GUI dependencies); on CI a missing peer is a failure, elsewhere the test is skipped with the reason.
"""

from __future__ import annotations

import asyncio
import importlib.util
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hardware.mavlink.connection import Link
from hardware.mavlink.signing import SigningConfig, key_from_passphrase, write_key
from hardware.sim import scenarios
from hardware.sim.runner import stop_distances
from mpc_teleop.params import ControllerConfig
from tests.hardware.net import cli, free_port
from tests.hardware.sitl_helpers import read_csv, with_truth

TELEOP = 16.0  # into the crates, the stop in front of them, the hold


def need(found: bool, what: str) -> None:
    if not found:
        if os.environ.get("CI"):
            pytest.fail(f"{what} is not installed (.ci/run installs it)")
        pytest.skip(f"{what} is not installed (pip install -e '.[peers]'; MAVProxy: see .ci/run)")


def mavproxy() -> str | None:
    exe = Path(sys.executable).parent / "mavproxy.py"
    return str(exe) if exe.exists() else shutil.which("mavproxy.py")


def fly_args(connect: str, out: Path, *extra: str) -> list[str]:
    # lockstep runs on the autopilot's clock, slower than the wall clock on a loaded machine: the
    # heartbeat timeout (wall clock) is widened so that load is not taken for a lost link
    return cli("fly", "--connect", connect, "--autopilot", "px4", "--trajectory", "scenario:wall", "--map",
               "scenario:wall", "--operator", "script:wall", "--duration", str(TELEOP), "--request-mode",
               "--lockstep", "--heartbeat-timeout", "10", "--out", str(out), *extra)  # fmt: skip


def sitl_args(onboard: str, out: Path, *extra: str) -> list[str]:
    return cli("sitl", "--world", "wall", "--onboard", onboard, "--gcs", "none", "--lockstep", "--position-hz",
               "100", "--exit-after-landing", "--out", str(out), *extra)  # fmt: skip


def stops_of(tmp_path: Path, run: str) -> tuple[list[float], float]:
    """Stop distances and final progress of one run, from fly's series with the autopilot's truth."""
    s = with_truth(
        read_csv(tmp_path / f"{run}-fly" / "fly_series.csv"),
        read_csv(tmp_path / f"{run}-sitl" / "sitl_series.csv"),
        scenarios.get("wall").world,
    )
    teleop = np.isfinite(s["teleop_time"])
    s = {k: v[teleop] for k, v in s.items()}
    return stop_distances(s, ControllerConfig().timestep), float(s["progress"][-1])


def stop(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()


@pytest.mark.slow
def test_wall_mission_through_mavproxy_stops_as_the_signed_direct_flight(tmp_path: Path) -> None:
    exe = mavproxy()
    need(exe is not None, "MAVProxy")
    assert exe is not None
    key_file = tmp_path / "key"
    write_key(key_file)
    d_port = free_port()  # direct: the signed autopilot listens here, so the forger can reach it
    m_in, m_out = free_port(), free_port()
    procs: list[subprocess.Popen] = []
    try:
        # direct and signed, with the classic udpin autopilot / udpout runner pair
        direct_sitl = subprocess.Popen(sitl_args(f"udpin:127.0.0.1:{d_port}", tmp_path / "d-sitl", "--signing-key",
                                                 str(key_file)), stderr=subprocess.PIPE, text=True)  # fmt: skip
        # through MAVProxy, with PX4's roles: the autopilot sends to MAVProxy, MAVProxy to the runner
        routed_sitl = subprocess.Popen(sitl_args(f"udpout:127.0.0.1:{m_in}", tmp_path / "m-sitl"),
                                       stderr=subprocess.PIPE, text=True)  # fmt: skip
        router = subprocess.Popen(
            [exe, f"--master=udpin:127.0.0.1:{m_in}", f"--out=udpout:127.0.0.1:{m_out}", "--daemon",
             "--non-interactive", "--state-basedir", str(tmp_path)],
            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        procs += [direct_sitl, routed_sitl, router]
        direct = subprocess.Popen(fly_args(f"udpout:127.0.0.1:{d_port}", tmp_path / "d-fly", "--signing-key",
                                           str(key_file)), stderr=subprocess.PIPE, text=True)  # fmt: skip
        routed = subprocess.Popen(fly_args(f"udpin:127.0.0.1:{m_out}", tmp_path / "m-fly"),
                                  stderr=subprocess.PIPE, text=True)  # fmt: skip
        procs += [direct, routed]

        # in the middle of the direct flight (its tele-operation has begun): the forged frame
        seen = []
        assert direct.stderr is not None
        for line in direct.stderr:
            seen.append(line)
            if "-> teleop" in line:
                break
        assert seen and "-> teleop" in seen[-1], "".join(seen)
        forger = Link(
            f"udpout:127.0.0.1:{d_port}", 1, 191, SigningConfig(key_from_passphrase("forged"), link_id=1)
        )
        # MAVLink signing timestamps count 10 us since 2015-01-01; fly's stream is at about now
        now = int((time.time() - 1420070400) * 100_000)
        forger.conn.mav.signing.timestamp = now + 3600 * 100_000  # an hour ahead
        forger.send(lambda mav: mav.heartbeat_encode(18, 8, 0, 0, 4))
        forger.send(lambda mav: mav.set_attitude_target_encode(0, 1, 1, 3, [1, 0, 0, 0], 0, 0, 0, 0.0))
        forger.close()

        assert direct.wait(timeout=240) == 0, "".join(seen) + direct.stderr.read()
        assert routed.wait(timeout=240) == 0, routed.stderr.read() if routed.stderr else ""
        direct_sitl.wait(timeout=30)
        routed_sitl.wait(timeout=30)
    finally:
        stop(*procs)
    d_truth = json.loads((tmp_path / "d-sitl" / "sitl_summary.json").read_text())
    m_truth = json.loads((tmp_path / "m-sitl" / "sitl_summary.json").read_text())
    assert d_truth["onboard_link"]["rejected_signature"] >= 2, d_truth[
        "onboard_link"
    ]  # the forged frames, refused
    assert d_truth["counts"]["setpoints"] > 2000  # and the genuine stream went on after them
    for truth in (d_truth, m_truth):
        assert truth["collisions"] == 0 and not truth["crashes"] and truth["landed"] and not truth["armed"]
    for name in ("d-fly", "m-fly"):
        summary = json.loads((tmp_path / name / "fly_summary.json").read_text())
        assert summary["final_state"] == "landed"
        assert [e["to"] for e in summary["events"] if e["accepted"]] == [
            "waiting",
            "takeoff",
            "teleop",
            "landing",
            "landed",
        ]
    d_stops, d_progress = stops_of(tmp_path, "d")
    m_stops, m_progress = stops_of(tmp_path, "m")
    assert len(d_stops) == len(m_stops) >= 1
    for a, b in zip(d_stops, m_stops, strict=True):
        assert abs(a - b) < 0.02
    assert abs(d_progress - m_progress) < 0.01


def test_timesync_through_mavproxy_both_ways_in_real_time(tmp_path: Path) -> None:
    exe = mavproxy()
    need(exe is not None, "MAVProxy")
    assert exe is not None
    m_in, m_out = free_port(), free_port()
    procs: list[subprocess.Popen] = []
    try:
        sitl = subprocess.Popen(
            cli("sitl", "--world", "wall", "--onboard", f"udpout:127.0.0.1:{m_in}", "--gcs", "none",
                "--timesync-hz", "2", "--exit-after-landing", "--out", str(tmp_path / "sitl")),
            stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        router = subprocess.Popen(
            [exe, f"--master=udpin:127.0.0.1:{m_in}", f"--out=udpout:127.0.0.1:{m_out}", "--daemon",
             "--non-interactive", "--state-basedir", str(tmp_path)],
            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        procs += [sitl, router]
        fly = subprocess.Popen(
            cli("fly", "--connect", f"udpin:127.0.0.1:{m_out}", "--autopilot", "px4", "--trajectory",
                "scenario:wall", "--map", "scenario:wall", "--operator", "script:wall", "--duration", "6",
                "--request-mode", "--heartbeat-timeout", "10", "--no-log", "--out", str(tmp_path / "fly")),
            stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        procs.append(fly)
        _, err = fly.communicate(timeout=240)
        assert fly.returncode == 0, err
        sitl.wait(timeout=30)
    finally:
        stop(*procs)
    summary = json.loads((tmp_path / "fly" / "fly_summary.json").read_text())
    truth = json.loads((tmp_path / "sitl" / "sitl_summary.json").read_text())
    assert summary["final_state"] == "landed" and truth["collisions"] == 0
    counts = summary["link_counts"]
    # fly's own requests, once a second, answered through the router: half the round trip is a
    # loopback figure (well under 50 ms), never zero
    assert counts["timesync_round_trips"] >= 5, counts
    latency = summary["command_latency_s"]
    assert latency is not None and 0.0 < latency < 0.05, latency
    # the autopilot's requests, twice a second, each answered once by fly
    assert counts["timesync_answered"] >= 10, counts
    ts = truth["timesync"]
    assert ts["answers"] >= 10 and ts["answers"] <= counts["timesync_answered"], (ts, counts)
    assert 0.0 < ts["round_trip_s"] < 0.1 and abs(ts["offset_s"]) < 0.05, ts


def _ports_free(*ports: int) -> bool:
    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("0.0.0.0", port))
            except OSError:
                return False
    return True


async def _mavsdk_flight(out: dict[str, object]) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.offboard import Attitude
    from mavsdk.plugins.telemetry import FlightMode

    def mode(value: object) -> str:
        return FlightMode(int(value)).name  # type: ignore[call-overload]

    gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await gcs.add_any_connection("udpin://0.0.0.0:14550")
    onboard = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    await onboard.add_any_connection("udpin://0.0.0.0:14540")
    g = await gcs.first_autopilot(timeout_s=15)
    o = await onboard.first_autopilot(timeout_s=15)
    assert g is not None and o is not None
    out["connected"] = True
    action, g_tel, o_tel = ActionAsync(g), TelemetryAsync(g), TelemetryAsync(o)

    async def count(tel: TelemetryAsync, seconds: float) -> int:
        n = 0

        async def run() -> None:
            nonlocal n
            async for _ in tel.subscribe_position_velocity_ned():
                n += 1

        task = asyncio.create_task(run())
        await asyncio.sleep(seconds)
        task.cancel()
        return n

    # rates are per link: the ground station slows its positions, the offboard link keeps 50 Hz
    await g_tel.set_rate_position_velocity_ned(2.0)
    await asyncio.sleep(0.3)
    g_n, o_n = await asyncio.gather(count(g_tel, 2.0), count(o_tel, 2.0))
    out["rates_hz"] = {"gcs": g_n / 2.0, "onboard": o_n / 2.0}

    await action.arm()
    await action.takeoff()
    for _ in range(100):
        if mode(await g_tel.flight_mode()) == "HOLD":
            break
        await asyncio.sleep(0.1)
    start = await o_tel.position_velocity_ned()
    out["takeoff_down_m"] = start.position.down_m

    offboard = OffboardAsync(o)
    heading = 180.0  # the wall start faces south
    await offboard.set_attitude(Attitude(6.0, 0.0, heading, 0.5))  # roll right: towards the west
    await offboard.start()
    await asyncio.sleep(1.2)  # the next heartbeat (1 Hz) tells the mode
    out["offboard_mode"] = mode(await g_tel.flight_mode())
    moved = await o_tel.position_velocity_ned()
    out["offboard_east_m"] = moved.position.east_m - start.position.east_m
    await action.hold()
    await asyncio.sleep(2.5)
    held = await o_tel.position_velocity_ned()
    out["hold_speed_mps"] = float(np.hypot(held.velocity.north_m_s, held.velocity.east_m_s))
    out["hold_mode"] = mode(await g_tel.flight_mode())
    await action.land()
    for _ in range(150):
        if not await g_tel.armed():
            break
        await asyncio.sleep(0.1)
    out["armed_after_land"] = await g_tel.armed()
    out["in_air_after_land"] = await g_tel.in_air()
    gcs.destroy()
    onboard.destroy()


@pytest.mark.slow
def test_mavsdk_ground_station_and_offboard_client_with_default_addresses(tmp_path: Path) -> None:
    need(importlib.util.find_spec("mavsdk") is not None, "mavsdk")
    assert _ports_free(14540, 14550), "PX4's ports 14540/14550 are taken on this machine"
    sitl = subprocess.Popen(cli("sitl", "--world", "wall", "--duration", "90", "--out", str(tmp_path)),
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    out: dict[str, object] = {}
    try:
        asyncio.run(asyncio.wait_for(_mavsdk_flight(out), timeout=90))
    finally:
        stop(sitl)
    truth = json.loads((tmp_path / "sitl_summary.json").read_text())
    events = [e["event"] for e in truth["events"]]
    assert out["connected"]
    rates = out["rates_hz"]
    assert isinstance(rates, dict)
    assert 1.0 <= rates["gcs"] <= 3.5, rates
    assert rates["onboard"] > 30.0, rates
    assert -2.7 < float(out["takeoff_down_m"]) < -2.3  # type: ignore[arg-type]
    assert out["offboard_mode"] == "OFFBOARD", events
    assert float(out["offboard_east_m"]) < -0.1  # type: ignore[arg-type]
    assert out["hold_mode"] == "HOLD" and float(out["hold_speed_mps"]) < 0.2  # type: ignore[arg-type]
    assert out["armed_after_land"] is False and out["in_air_after_land"] is False
    assert "mode AUTO.LOITER -> OFFBOARD (commanded)" in events and "disarmed (landed)" in events
    assert not truth["crashes"]
