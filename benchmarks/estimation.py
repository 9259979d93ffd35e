"""Visual-odometry frame time at 640x480 (and 320x240 side by side) and the Kalman filter's step time.

Stereo pairs are rendered first along the wall mission's first leg at 15 Hz (the rendering is not
timed), then the odometry processes them in order, timed per frame on 2 CPUs. The filter is timed on
a 100 Hz IMU sequence: one prediction, one on-time pose correction, one correction arriving 60 ms
late (applied at its stamp, 6 steps propagated again) and a telemeter height correction.

    python -m benchmarks.estimation --out runs/benchmarks [--quick]
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from .common import base_parser, markdown_table, percentiles, restrict_cpus, write_json, write_markdown

NAME = "estimation"


def _frames(scale: float, n: int, rate: float = 15.0) -> list[Any]:
    import numpy as np

    from hardware.sim.camera import StereoCamera, StereoRig
    from hardware.sim.scenarios import warehouse

    rig = StereoRig() if scale == 1 else StereoRig().scaled(scale)
    camera = StereoCamera(warehouse(), rig, seed=0)
    out = []
    for k in range(n):
        t = k / rate
        pos = np.array([5.0 + 1.0 * t, 6.3, 1.8 + 0.1 * np.sin(t)])
        out.append(camera.render(pos, -np.pi / 2 + 0.1 * np.sin(0.7 * t), 0.03, -0.02, t))
    return out


def bench_vo(scale: float, n: int) -> tuple[dict[str, Any], list[float]]:
    import numpy as np

    from perception.vo import StereoOdometry

    frames = _frames(scale, n)
    f0 = frames[0]
    vo = StereoOdometry(f0.K, f0.baseline)
    times, kinds, errors = [], [], []
    for k, fr in enumerate(frames):
        t0 = time.perf_counter()
        res = vo.process(fr.left, fr.right, fr.time, fr.T_world_cam if k == 0 else None)
        times.append(time.perf_counter() - t0)
        kinds.append(res.status)
        if res.pose is not None:
            errors.append(float(np.linalg.norm(res.pose[:3, 3] - fr.T_world_cam[:3, 3])))
    ms = np.array(times[1:]) * 1e3  # the first frame only starts the first keyframe
    kind = np.array(kinds[1:])
    pct = percentiles(ms)
    row = {
        "case": f"VO {f0.left.shape[1]}x{f0.left.shape[0]}",
        "frames": len(ms),
        "p50_ms": pct["p50"],
        "p95_ms": float(np.percentile(ms, 95)),
        "p99_ms": pct["p99"],
        "rate_at_p95_hz": 1e3 / float(np.percentile(ms, 95)),
        "tracking_p50_ms": float(np.median(ms[kind == "tracking"]))
        if np.any(kind == "tracking")
        else float("nan"),
        "keyframe_p50_ms": float(np.median(ms[kind == "new keyframe"]))
        if np.any(kind == "new keyframe")
        else float("nan"),
        "keyframes": vo.keyframes,
        "lost": vo.lost,
        "final_error_m": errors[-1] if errors else float("nan"),
    }
    return row, list(ms)


def bench_filter(n: int) -> list[dict[str, Any]]:
    import numpy as np

    from perception.kalman import HeightMeasurement, InertialInput, KalmanFilter, PoseMeasurement

    rng = np.random.default_rng(0)
    kf = KalmanFilter()
    predict, on_time, late, height = [], [], [], []
    for k in range(1, n + 1):
        u = InertialInput(k * 0.01, np.array([0.0, 0.0, 9.81]) + rng.normal(0, 0.05, 3), 0.01, -0.01, 0.3)
        t0 = time.perf_counter()
        kf.predict(u)
        predict.append(time.perf_counter() - t0)
        if k % 7 == 0:
            z = PoseMeasurement(u.time, kf.position + rng.normal(0, 0.01, 3), 0.3, 0.3)
            t0 = time.perf_counter()
            kf.correct(z)
            on_time.append(time.perf_counter() - t0)
        elif k % 7 == 3 and k > 10:
            z = PoseMeasurement(u.time - 0.06, kf.position + rng.normal(0, 0.01, 3), 0.3, 0.3)
            t0 = time.perf_counter()
            kf.correct(z)
            late.append(time.perf_counter() - t0)
        elif k % 5 == 1:
            h = HeightMeasurement(u.time, float(kf.position[2] + rng.normal(0, 0.02)))
            t0 = time.perf_counter()
            kf.correct(h)
            height.append(time.perf_counter() - t0)
    rows = []
    for name, samples in (
        ("filter predict (IMU sample)", predict),
        ("filter correct, on time", on_time),
        ("filter correct, 60 ms late (6 steps replayed)", late),
        ("filter height correction (telemeter)", height),
    ):
        p = percentiles(samples, 1e6)
        rows.append({"case": name, "n": p["n"], "p50_us": p["p50"], "p99_us": p["p99"]})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = base_parser(NAME, __doc__ or "")
    parser.add_argument("--frames", type=int, default=90, help="stereo pairs per resolution (default 90)")
    args = parser.parse_args(argv)
    cpus = restrict_cpus(2)
    n = 12 if args.quick else args.frames
    full, full_ms = bench_vo(1, n)
    half, half_ms = bench_vo(2, n)
    half["p50_ratio_to_640"] = half["p50_ms"] / full["p50_ms"]
    filt = bench_filter(500 if args.quick else 5000)
    vo_cols = [
        "case",
        "frames",
        "p50_ms",
        "p95_ms",
        "p99_ms",
        "rate_at_p95_hz",
        "tracking_p50_ms",
        "keyframe_p50_ms",
        "keyframes",
        "lost",
        "final_error_m",
    ]
    text = (
        "Visual odometry frame time (2 CPUs; target 15 Hz or better):\n\n"
        + markdown_table([full, half], vo_cols)
        + f"\n\n320x240 p50 / 640x480 p50 = {half['p50_ratio_to_640']:.2f}\n\nKalman filter step time:\n\n"
        + markdown_table(filt, ["case", "n", "p50_us", "p99_us"])
    )
    print(text)
    out = Path(args.out)
    write_json(
        out,
        NAME,
        {
            "cpus": cpus,
            "vo": [full, half],
            "filter": filt,
            "vo_frame_ms": {"640x480": full_ms, "320x240": half_ms},
        },
    )
    write_markdown(out, NAME, text)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(8, 4))
        ax.plot(full_ms, ".-", label="640x480")
        ax.plot(half_ms, ".-", label="320x240")
        ax.axhline(1e3 / 15, color="r", ls="--", label="15 Hz budget")
        ax.set_xlabel("frame")
        ax.set_ylabel("VO time [ms]")
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / f"{NAME}_vo_frames.png", dpi=110)
        plt.close(fig)
    except ImportError:
        pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
