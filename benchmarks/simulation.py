"""Sensor simulation speed: stereo rendering against the numpy reference, and missions against the clock.

1. **Rendering.** The stereo rig renders pairs of the warehouse from body poses sampled along the
   wall mission and the aisles (every pose seen once per backend), at 640x480 and 320x240: the
   Embree renderer (``backend="embree"``, the default) and the numpy reference caster
   (``backend="numpy"``) in the same process, wall-clock time per pair (p50, p95, p99) and the ratios
   of the medians and of the p95s. The Embree renderer runs the rays, the exact hits, the texture,
   shading and noise of both images in one compiled kernel on every core; the numpy reference casts
   in numpy and applies the same image model in numpy (two threads, one image each). A second table
   splits the Embree pair's CPU time into its stages, on one thread (``time.thread_time``: no
   thread waiting for or spinning after another counts): the kernel casting only (Embree and the
   exact hits), the kernel without noise (the texture and shading are the difference), the whole
   kernel (the noise draws and rounding are the difference); then the whole kernel on every thread
   (all threads' CPU, ``time.process_time``, waits included) and the pair as ``render`` makes it,
   and gives the first pair's time of a fresh camera (the compiled kernel loaded from its cache).
2. **Truth-map mission.** ``mpc-teleop sim wall`` (58 s simulated) in this process: start-up (the
   scenario, the voxel map and its EDT, the controller) and the loop alone, as a real-time factor
   (simulated time over wall-clock time of the loop, and over its CPU time), with the controller's
   own step per period and the rest of the loop per period (plant, sensors, evaluator, series).
3. **Full stack.** ``mpc-teleop sim wall --map perceived --state estimated`` as a user runs it (a
   subprocess, no plots; take-off and landing included): its wall-clock and CPU time, against the
   58 s mission, and the shares of that wall clock spent rendering, in the map's chain (stereo,
   occupancy, EDT) and in the visual odometry.
4. **Real time.** ``mpc-teleop sim wall --map perceived --realtime`` (the scripted operator, from
   the air; ``--realtime-duration`` seconds): the late steps (periods begun more than 2 ms after
   their wall-clock deadline), the wall-clock period's p50 / p99 / max, the frames the off-loop
   worker delivered and skipped, and a frame's latency.
5. ``--profile``: the full-stack mission once more in this process under cProfile (the main thread's
   CPU time, ``time.thread_time``), the top functions by cumulative time written to
   ``OUT/simulation_profile.txt``.

Times are wall clock on whatever else the machine is doing; the ratios come from one run.

    python -m benchmarks.simulation --out runs/benchmarks [--quick] [--profile]
"""

from __future__ import annotations

import math
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from .common import base_parser, markdown_table, write_json, write_markdown

NAME = "simulation"
RESOLUTIONS = ((640, 480), (320, 240))


def poses(n: int) -> list[tuple[np.ndarray, float, float, float]]:
    """``n`` body poses (position, yaw, pitch, roll) along the wall mission and the aisles, facing
    along the path with small attitude excursions."""
    from hardware.sim import scenarios

    out = []
    for name in ("wall", "aisles"):
        tr = scenarios.get(name).trajectory
        for k in np.linspace(0, len(tr.position) - 2, max(1, n // 2)).astype(int):
            d = tr.position[k + 1] - tr.position[k]
            yaw = math.atan2(d[1], d[0])
            out.append((tr.position[k].copy(), yaw + 0.2 * math.sin(k), 0.05 * math.cos(k), 0.03))
    return out[:n]


def time_rendering(width: int, height: int, backend: str, views: list[Any]) -> list[float]:
    """Wall-clock seconds per stereo pair for each pose (after one warm-up pair)."""
    from hardware.sim.camera import StereoCamera, StereoRig
    from hardware.sim.scenarios import warehouse

    cam = StereoCamera(warehouse(), StereoRig(width=width, height=height), seed=0, backend=backend)
    cam.render(*views[0])
    out = []
    for k, (p, yaw, pitch, roll) in enumerate(views):
        t0 = time.perf_counter()
        cam.render(p, yaw, pitch, roll, time=float(k))
        out.append(time.perf_counter() - t0)
    return out


def render_stages(width: int, height: int, views: list[Any]) -> list[dict[str, Any]]:
    """CPU time (all threads) per stereo pair of the Embree renderer's stages, median over ``views``."""
    from hardware.sim.camera import EmbreeCaster, StereoCamera, StereoRig
    from hardware.sim.scenarios import warehouse

    t0 = time.perf_counter()
    cam = StereoCamera(warehouse(), StereoRig(width=width, height=height), seed=0)
    cam.render(*views[0])
    first = time.perf_counter() - t0
    res = f"{width}x{height}"
    caster = cam.caster
    if not (isinstance(caster, EmbreeCaster) and caster.compiled):
        missing = "(no compiled kernel: numba is missing)"
        return [{"resolution": res, "stage": missing, "cpu_ms": float("nan")}]
    images = np.empty((2, height, width), dtype=np.uint8)
    cpu: dict[str, list[float]] = {k: [] for k in ("cast", "quiet", "kernel", "kernel_all", "pair")}

    def cpu_of(key: str, fn: Any, *args: Any, **kw: Any) -> None:
        # one thread: this thread's CPU time (numba's one-thread launch runs here), so that the
        # other threads' spinning after the previous launch does not count; else the process's
        clock = time.thread_time if kw.get("threads") == 1 else time.process_time
        fn(*args, **kw)  # warm: the pose's first call pays for the caches
        c0 = clock()
        fn(*args, **kw)
        cpu[key].append(clock() - c0)

    keys = cam._keys(0)
    for p, yaw, pitch, roll in views:
        poses = list(cam.poses(p, yaw, pitch, roll))
        one = {"threads": 1}  # one thread: no thread waits in the figures, steadier under load
        cpu_of("cast", caster.render, poses, cam.rays, cam._light, None, **one)
        cpu_of("quiet", caster.render, poses, cam.rays, cam._light, cam._shading, None, images, **one)
        cpu_of("kernel", caster.render, poses, cam.rays, cam._light, cam._shading, keys, images, **one)
        cpu_of("kernel_all", caster.render, poses, cam.rays, cam._light, cam._shading, keys, images)
        cpu_of("pair", cam.render, p, yaw, pitch, roll)
    med = {k: 1e3 * float(np.median(v)) for k, v in cpu.items()}
    rows = [
        ("kernel on one thread: Embree rays + exact hits (cast only)", med["cast"]),
        ("kernel on one thread: texture + shading (kernel without noise - cast)", med["quiet"] - med["cast"]),
        ("kernel on one thread: noise draws + uint8 (kernel - kernel without noise)", med["kernel"] - med["quiet"]),
        ("kernel on one thread", med["kernel"]),
        ("kernel on every thread (all threads' CPU, waits included)", med["kernel_all"]),
        ("pair - kernel (poses, keys, depth copy; threads spinning after a launch)", med["pair"] - med["kernel_all"]),
        ("whole pair (render, every thread)", med["pair"]),
        ("first pair of a fresh camera, wall clock (cached kernel)", 1e3 * first),
    ]
    if not caster.direct:
        rows.append(("(embreex casts: Embree's C library did not open)", float("nan")))
    return [{"resolution": res, "stage": stage, "cpu_ms": ms} for stage, ms in rows]


def stats_ms(samples: list[float]) -> dict[str, float]:
    a = np.asarray(samples) * 1e3
    return {
        "p50_ms": float(np.percentile(a, 50)),
        "p95_ms": float(np.percentile(a, 95)),
        "p99_ms": float(np.percentile(a, 99)),
        "n": int(a.size),
    }


def truth_mission(duration: float | None) -> dict[str, Any]:
    """``sim wall`` on the truth map in this process: start-up and loop wall-clock times."""
    import dataclasses

    from hardware.sim import scenarios
    from hardware.sim.runner import SimOptions, Simulation
    from mpc_teleop.params import ControllerConfig

    t0 = time.perf_counter()
    scenario = scenarios.get("wall")
    if duration is not None:
        scenario = dataclasses.replace(scenario, duration=min(duration, scenario.duration))
    sim = Simulation(scenario, ControllerConfig(), SimOptions(seed=0))
    t1, c1 = time.perf_counter(), time.process_time()
    result = sim.run()
    t2, c2 = time.perf_counter(), time.process_time()
    steps = max(len(result.series["t"]), 1)
    step_s = float(np.nansum(result.series["step_time"]))  # the controller's own steps, wall clock
    return {
        "mission": "sim wall (truth map)",
        "simulated_s": scenario.duration,
        "startup_s": t1 - t0,
        "loop_s": t2 - t1,
        "loop_cpu_s": c2 - c1,
        "real_time_factor": scenario.duration / (t2 - t1),
        "real_time_factor_cpu": scenario.duration / (c2 - c1),
        "controller_step_ms": 1e3 * step_s / steps,
        "outside_controller_us": 1e6 * max(t2 - t1 - step_s, 0.0) / steps,
        "collisions": result.summary["collisions"],
        "min_obstacle_distance_m": result.summary["min_obstacle_distance_m"],
    }


def full_stack_args(out: Path, duration: float | None) -> list[str]:
    args = ["sim", "wall", "--map", "perceived", "--state", "estimated", "--no-plots", "--quiet"]
    args += ["--out", str(out)]
    if duration is not None:
        args += ["--duration", f"{duration:g}"]
    return args


def full_stack_mission(duration: float | None) -> dict[str, Any]:
    """The full-stack command in a subprocess, as a user runs it: wall clock and its summary."""
    import json

    from hardware.sim import scenarios

    simulated = scenarios.get("wall").duration if duration is None else duration
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "hardware.cli", *full_stack_args(out, duration)]
        t0 = time.perf_counter()
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        wall = time.perf_counter() - t0
        row: dict[str, Any] = {
            "mission": "sim wall --map perceived --state estimated",
            "simulated_s": simulated,
            "wall_clock_s": wall,
            "cpu_s": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime),
            "real_time_factor": simulated / wall,
            "exit_status": proc.returncode,
        }
        if proc.returncode != 0:
            row["error"] = proc.stderr.strip().splitlines()[-1:] or ["?"]
            return row
        summary = json.loads((out / "summary.json").read_text())
        row["collisions"] = summary.get("collisions")
        row["min_obstacle_distance_m"] = summary.get("min_obstacle_distance_m")
        row["safety_breaches"] = summary.get("safety_breaches")
        flown = summary.get("mission_duration_s")  # tele-operation with take-off and landing
        if flown:
            row["simulated_s"] = flown
            row["real_time_factor"] = flown / wall
        sensor = summary.get("sensor_time", {})
        row["sensor_time"] = sensor
        for key in ("render_s", "mapping_s", "vo_s"):  # shares of the wall clock
            if key in sensor:
                row[key.replace("_s", "_share")] = sensor[key] / wall
        perception = out / "perception.json"
        if perception.exists():
            row["perception"] = json.loads(perception.read_text())
    return row


def realtime_args(out: Path, duration: float) -> list[str]:
    args = ["sim", "wall", "--map", "perceived", "--realtime", "--start", "air", "--no-plots", "--quiet"]
    return args + ["--no-log", "--duration", f"{duration:g}", "--out", str(out)]


def realtime_mission(duration: float) -> dict[str, Any]:
    """``sim wall --map perceived --realtime`` (the scripted operator, from the air, no page) in a
    subprocess: the loop paced at 100 Hz of wall clock with the frames rendered and mapped off it;
    its late steps and wall-clock period (p50, p99), and what the frame worker managed."""
    import json

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "hardware.cli", *realtime_args(out, duration)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        row: dict[str, Any] = {
            "mission": "sim wall --map perceived --realtime",
            "simulated_s": duration,
            "exit_status": proc.returncode,
        }
        if proc.returncode != 0:
            row["error"] = proc.stderr.strip().splitlines()[-1:] or ["?"]
            return row
        summary = json.loads((out / "summary.json").read_text())
    rt = summary.get("realtime", {})
    frames = summary.get("frame_worker", {})
    row.update(
        {
            "late_steps": summary.get("late_steps"),
            "paced_steps": rt.get("paced_steps"),
            "period_p50_ms": rt.get("period_p50_ms"),
            "period_p99_ms": rt.get("period_p99_ms"),
            "period_max_ms": rt.get("period_max_ms"),
            "frames_delivered": frames.get("frames_delivered"),
            "frames_skipped": frames.get("frames_skipped"),
            "frame_latency_p50_ms": frames.get("frame_latency_p50_ms"),
            "collisions": summary.get("collisions"),
            "min_obstacle_distance_m": summary.get("min_obstacle_distance_m"),
        }
    )
    return row


def profile_full_stack(out: Path, duration: float | None) -> Path:
    """The full-stack mission under cProfile in this process (main-thread CPU time)."""
    import cProfile
    import io
    import pstats

    from hardware.cli import main

    prof = cProfile.Profile(time.thread_time)
    with tempfile.TemporaryDirectory() as tmp:
        prof.enable()
        main(full_stack_args(Path(tmp) / "run", duration))
        prof.disable()
    buf = io.StringIO()
    stats = pstats.Stats(prof, stream=buf)
    stats.sort_stats("cumulative").print_stats(45)
    stats.sort_stats("tottime").print_stats(25)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{NAME}_profile.txt"
    path.write_text(buf.getvalue())
    return path


def main(argv: list[str] | None = None) -> int:
    p = base_parser(NAME, __doc__.splitlines()[0] if __doc__ else NAME)
    p.add_argument("--poses", type=int, default=40, help="poses per renderer and resolution (default 40)")
    p.add_argument("--numpy-poses", type=int, default=12, help="poses for the numpy reference (default 12)")
    p.add_argument(
        "--no-full-stack",
        action="store_true",
        help="skip the missions with a camera (the full stack and the real-time run)",
    )
    p.add_argument(
        "--realtime-duration", type=float, default=20.0, help="real-time run, s of wall clock (default 20)"
    )
    p.add_argument("--profile", action="store_true", help="profile the full-stack mission (cProfile)")
    args = p.parse_args(argv)
    n_engine = 6 if args.quick else args.poses
    n_numpy = 2 if args.quick else args.numpy_poses
    duration = 3.0 if args.quick else None

    render_rows: list[dict[str, Any]] = []
    stage_rows: list[dict[str, Any]] = []
    for width, height in RESOLUTIONS:
        views = poses(max(n_engine, n_numpy))
        engine = stats_ms(time_rendering(width, height, "embree", views[:n_engine]))
        reference = stats_ms(time_rendering(width, height, "numpy", views[:n_numpy]))
        for label, s in (("embree", engine), ("numpy", reference)):
            render_rows.append({"resolution": f"{width}x{height}", "renderer": label, **s})
        render_rows.append(
            {
                "resolution": f"{width}x{height}",
                "renderer": "numpy / embree (p50, p95)",
                "p50_ms": reference["p50_ms"] / engine["p50_ms"],
                "p95_ms": reference["p95_ms"] / engine["p95_ms"],
            }
        )
        stage_rows += render_stages(width, height, views[:n_engine])
    missions = [truth_mission(duration)]
    if not args.no_full_stack:
        missions.append(full_stack_mission(duration))
        missions.append(realtime_mission(3.0 if args.quick else args.realtime_duration))
    profile = profile_full_stack(args.out, duration) if args.profile else None

    render_table = markdown_table(render_rows, ("resolution", "renderer", "p50_ms", "p95_ms", "p99_ms", "n"))
    stage_table = markdown_table(stage_rows, ("resolution", "stage", "cpu_ms"))
    mission_cols = (
        "mission",
        "simulated_s",
        "startup_s",
        "loop_s",
        "loop_cpu_s",
        "wall_clock_s",
        "cpu_s",
        "real_time_factor",
        "real_time_factor_cpu",
        "collisions",
        "min_obstacle_distance_m",
    )
    mission_table = markdown_table(missions, mission_cols)
    split_cols = (
        "mission",
        "controller_step_ms",
        "outside_controller_us",
        "render_share",
        "mapping_share",
        "vo_share",
    )
    split_table = markdown_table([m for m in missions if "realtime" not in m["mission"]], split_cols)
    realtime = [m for m in missions if "realtime" in m["mission"]]
    realtime_cols = (
        "mission",
        "simulated_s",
        "late_steps",
        "paced_steps",
        "period_p50_ms",
        "period_p99_ms",
        "period_max_ms",
        "frames_delivered",
        "frames_skipped",
        "frame_latency_p50_ms",
    )
    realtime_table = markdown_table(realtime, realtime_cols) if realtime else ""
    command = " ".join(["python -m benchmarks.simulation", *(sys.argv[1:] if argv is None else argv)])
    text = (
        f"Stereo pair render time (wall clock, warehouse, poses along the wall and aisles):\n\n{render_table}\n\n"
        "Embree pair, CPU time per stage (median per pair; on one thread: that thread's, on every "
        f"thread: the process's):\n\n{stage_table}\n\n"
        f"Missions:\n\n{mission_table}\n\n"
        f"Where the missions' time goes (controller step per period, the truth-map loop's rest per "
        f"period; shares of the full stack's wall clock):\n\n{split_table}\n\n"
        + (
            f"Real-time run (late step: a period begun > 2 ms after its deadline):\n\n{realtime_table}\n\n"
            if realtime
            else ""
        )
        + f"`{command}`"
    )
    print(text)
    write_json(
        args.out,
        NAME,
        {"command": command, "rendering": render_rows, "render_stages": stage_rows, "missions": missions},
    )
    write_markdown(args.out, NAME, text)
    if profile is not None:
        print(f"profile: {profile}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
