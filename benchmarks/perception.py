"""Per-stage cost and accuracy of the mapping chain at 640x480, next to OctoMap + DynamicEDT3D.

Stereo pairs are rendered along two legs of the warehouse missions (the wall leg, camera facing the
inspected wall; the first aisle, camera along it); rendering is done first and not timed. Each
frame then goes through disparity (SGBM), the world point cloud, insertion in the occupancy map and
the windowed EDT refresh, timed stage by stage (wall clock: the frame's latency; and the process's
CPU time, all threads); the same clouds go into pyoctomap (insertion, then DynamicEDT3D over the
same window). The same images also go through BM and SGBM's alternatives (every row matched, the
other SGBM modes, shorter disparity searches). Accuracy: disparity bad-pixel rates at 1 and 3 px
against the rendered depth, occupied-voxel precision and recall against the exact geometry, and the
distance field's error against the exact distance.

    python -m benchmarks.perception --out runs/benchmarks [--quick]
"""

from __future__ import annotations

import math
import os
from dataclasses import replace
from typing import Any

from benchmarks.common import base_parser, markdown_table, restrict_cpus, write_json, write_markdown

NAME = "perception"
STAGES = ("disparity", "cloud", "insertion", "edt", "insertion+edt", "sum")


def _legs(quick: bool) -> list[tuple[str, list[tuple[tuple[float, float, float], float]]]]:
    import numpy as np

    n = 6 if quick else 20
    wall = [((x, 6.3, 1.8), -math.pi / 2) for x in np.linspace(6.0, 15.0, n)]
    aisle = [((6.75, y, 1.8), math.pi / 2) for y in np.linspace(9.0, 24.0, n)]
    return [("wall", wall), ("aisle", aisle)]


def _pct(a: Any) -> dict[str, float]:
    import numpy as np

    a = np.asarray(a, dtype=float) * 1e3
    return {
        "p50_ms": float(np.percentile(a, 50)),
        "p95_ms": float(np.percentile(a, 95)),
        "p99_ms": float(np.percentile(a, 99)),
    }


def _errors(e: Any) -> dict[str, float]:
    """Summary of distance errors (field minus exact, m; positive: optimistic)."""
    import numpy as np

    if len(e) == 0:
        keys = ("median_abs_m", "p95_abs_m", "mean_signed_m", "p99_signed_m", "max_signed_m")
        return {**dict.fromkeys(keys, float("nan")), "n": 0}
    return {
        "median_abs_m": float(np.median(np.abs(e))),
        "p95_abs_m": float(np.percentile(np.abs(e), 95)),
        "mean_signed_m": float(np.mean(e)),
        "p99_signed_m": float(np.percentile(e, 99)),
        "max_signed_m": float(np.max(e)),
        "n": int(len(e)),
    }


def _voxel_scores(occ_centres: Any, free_mask: Any, occupancy: Any, world: Any) -> dict[str, float]:
    """Precision: occupied voxels with a true surface within half a voxel diagonal of the centre.
    Recall: true surface voxels facing observed free space that the map marks occupied."""
    import numpy as np
    from scipy.ndimage import binary_dilation

    res = occupancy.resolution
    if len(occ_centres) == 0:
        return {"precision": float("nan"), "recall": float("nan"), "occupied": 0}
    sd = world.signed_distance(occ_centres)
    precision = float(np.mean(sd <= res * math.sqrt(3) / 2))
    truth, _ = world.rasterize(res, (occupancy.origin, occupancy.hi))
    truth = truth[: occupancy.shape[0], : occupancy.shape[1], : occupancy.shape[2]]
    seen_surface = truth & binary_dilation(free_mask, iterations=1)
    mine = np.zeros(occupancy.shape, dtype=bool)
    ijk = np.floor((occ_centres - occupancy.origin) / res).astype(int)
    ok = np.all((ijk >= 0) & (ijk < np.asarray(occupancy.shape)), axis=1)
    mine[tuple(ijk[ok].T)] = True
    # a surface voxel counts as found when the map has an occupied voxel within one voxel of it
    found = binary_dilation(mine, iterations=1) & seen_surface
    recall = float(found.sum() / max(seen_surface.sum(), 1))
    return {"precision": precision, "recall": recall, "occupied": int(len(occ_centres))}


def main(argv: list[str] | None = None) -> int:
    parser = base_parser(NAME, __doc__ or "")
    args = parser.parse_args(argv)
    cpu = restrict_cpus(2)
    load_start = ", ".join(f"{x:.1f}" for x in os.getloadavg())

    import time

    import cv2
    import numpy as np

    cv2.setNumThreads(2)
    from hardware.sim.camera import StereoCamera, StereoRig
    from hardware.sim.scenarios import warehouse
    from perception.mapping import MapDistanceTransform, MappingParams
    from perception.occupancy import OccupancyMap, OccupancyParams
    from perception.octomap_ref import OctomapReference
    from perception.stereo import StereoParams, StereoProcessor, bad_pixel_rates

    world = warehouse()
    rig = StereoRig()
    cam = StereoCamera(world, rig, seed=0)
    calib = cam.calibration()
    occ_params = OccupancyParams()
    map_params = MappingParams()
    region = ((-0.5, 2.0, -0.5), (25.5, 30.0, 4.5))
    stage_t: dict[str, list[float]] = {k: [] for k in STAGES}
    stage_cpu: dict[str, list[float]] = {k: [] for k in STAGES}
    bm_t: list[float] = []
    ref_t: dict[str, list[float]] = {k: [] for k in ("insertion", "edt", "insertion+edt", "sum")}
    ref_nodisc: list[float] = []
    per_leg: dict[str, Any] = {}
    sgbm = StereoProcessor(calib, StereoParams(matcher="sgbm"))
    bm = StereoProcessor(calib, StereoParams(matcher="bm"))
    # the default matcher's alternatives, on the same images: full rows instead of pairs of rows
    # averaged, OpenCV's other SGBM modes (MODE_SGBM is single-threaded, HH4 runs in parallel) and
    # shorter disparity searches
    variants: list[tuple[str, StereoProcessor]] = []
    variants.append(("sgbm 3way, 0-95 px, rows not averaged", StereoProcessor(calib, StereoParams(row_binning=1))))
    for mode in ("sgbm", "hh4"):
        variants.append((f"sgbm mode {mode}, 0-95 px", StereoProcessor(calib, StereoParams(sgbm_mode=mode))))
    for near in (0.75, 0.95):
        proc = StereoProcessor(calib, StereoParams(depth_range=(near, StereoParams().max_depth)))
        lo, hi = proc.min_disparity, proc.min_disparity + proc.num_disparities - 1
        variants.append((f"sgbm 3way, {lo}-{hi} px (depths from {proc.focal * proc.baseline / hi:.2f} m)", proc))
    variant_t: dict[str, list[float]] = {name: [] for name, _ in variants}
    variant_cpu: dict[str, list[float]] = {name: [] for name, _ in variants}
    rates: dict[str, list[dict[str, float]]] = {"sgbm": [], "bm": [], **{name: [] for name, _ in variants}}
    n_points: list[int] = []
    for leg, poses in _legs(args.quick):
        frames = [cam.render(np.array(p), yaw, time=k * 0.1) for k, (p, yaw) in enumerate(poses)]
        ours = OccupancyMap(*region, occ_params)
        dt = MapDistanceTransform(ours, map_params)
        ref = OctomapReference(occ_params)
        ref_raw = OctomapReference(occ_params, discretize=False)
        sgbm.last_time = bm.last_time = -math.inf
        fld = None
        for f, (p, _) in zip(frames, poses, strict=True):
            out = sgbm.process(f.left, f.right, f.T_world_cam, f.time)
            t0, c0 = time.perf_counter(), time.process_time()
            ours.insert_point_cloud(out.points, out.origin)
            t1, c1 = time.perf_counter(), time.process_time()
            fld, st = dt.refresh(p, f.time)
            t2, c2 = time.perf_counter(), time.process_time()
            wall = {
                "disparity": out.timings["disparity"] + out.timings["rectify"],
                "cloud": out.timings["cloud"],
                "insertion": t1 - t0,
                "edt": t2 - t1,
            }
            cpu_s = {
                "disparity": out.timings["cpu_disparity"],
                "cloud": out.timings["cpu_cloud"],
                "insertion": c1 - c0,
                "edt": c2 - c1,
            }
            for rec, v in ((stage_t, wall), (stage_cpu, cpu_s)):
                for k, x in v.items():
                    rec[k].append(x)
                rec["insertion+edt"].append(v["insertion"] + v["edt"])
                rec["sum"].append(sum(v.values()))
            d, c = wall["disparity"], wall["cloud"]
            for name, proc in variants:
                v0, w0 = time.process_time(), time.perf_counter()
                vd = proc.disparity(f.left, f.right)
                variant_t[name].append(time.perf_counter() - w0)
                variant_cpu[name].append(time.process_time() - v0)
                rates[name].append(bad_pixel_rates(vd, f.depth, proc.focal, proc.baseline))
            n_points.append(len(out.points))
            rates["sgbm"].append(bad_pixel_rates(out.disparity, f.depth, sgbm.focal, sgbm.baseline))
            ob = bm.process(f.left, f.right, f.T_world_cam, f.time)
            bm_t.append(ob.timings["disparity"])
            rates["bm"].append(bad_pixel_rates(ob.disparity, f.depth, bm.focal, bm.baseline))
            ti = ref.insert(out.points, out.origin)
            ref_nodisc.append(ref_raw.insert(out.points, out.origin))
            h = np.asarray(map_params.window_half_extent)
            te = ref.edt(np.asarray(p) - h, np.asarray(p) + h, max_distance=3.0)
            ref_t["insertion"].append(ti)
            ref_t["edt"].append(te)
            ref_t["insertion+edt"].append(ti + te)
            ref_t["sum"].append(d + c + ti + te)
        # accuracy at the end of the leg
        centre = np.asarray(poses[-1][0])
        ours_sc = _voxel_scores(ours.centres(ours.occupied()), ours.free(), ours, world)
        ref_centres = ref.occupied_centres()
        ref_sc = _voxel_scores(ref_centres, ours.free(), ours, world)
        rng = np.random.default_rng(0)
        h = np.asarray(map_params.window_half_extent)
        q = rng.uniform(centre - h + 0.5, centre + h - 0.5, (4000, 3))
        q = q[(ours.state_at(q) == 0)]  # observed free space
        exact = world.signed_distance(q)
        keep = (exact > 0.2) & (exact < 2.5)
        q, exact = q[keep], exact[keep]
        assert fld is not None
        d_ours = fld.distance(q)
        d_ref = ref.distance(q) - 0.5 * occ_params.resolution  # voxel centres -> surface, like ours
        e_ours = d_ours - exact
        e_ref = d_ref - exact
        ok = np.isfinite(e_ref)
        # the same map's distances to the voxels' near faces, without the surface estimates
        face_params = replace(map_params, surface_estimate=False)
        face_fld, _ = MapDistanceTransform(ours, face_params).refresh(centre, fld.stamp)
        e_face = face_fld.distance(q) - exact
        per_leg[leg] = {
            "frames": len(frames),
            "edt_reused": dt.reused,
            "voxels_ours": ours_sc,
            "voxels_octomap": ref_sc,
            "distance_error_ours": _errors(e_ours),
            "distance_error_near_face": _errors(e_face),
            "distance_error_octomap": _errors(e_ref[ok]),
        }

    def mean_rate(rs: list[dict[str, float]], k: str) -> float:
        return float(np.mean([r[k] for r in rs]))

    stages = {k: _pct(v) for k, v in stage_t.items()}
    stages_cpu = {k: _pct(v) for k, v in stage_cpu.items()}
    ref_stages = {k: _pct(v) for k, v in ref_t.items()}
    rows = [
        {
            "stage": k,
            "ours p50 ms": stages[k]["p50_ms"],
            "ours p95 ms": stages[k]["p95_ms"],
            "ours CPU p50 ms": stages_cpu[k]["p50_ms"],
            "ours CPU p95 ms": stages_cpu[k]["p95_ms"],
            "octomap p50 ms": ref_stages[k]["p50_ms"] if k in ref_stages else "",
            "octomap p95 ms": ref_stages[k]["p95_ms"] if k in ref_stages else "",
            "ratio p50 (octomap/ours)": ref_stages[k]["p50_ms"] / stages[k]["p50_ms"]
            if k in ref_stages
            else "",
            "ratio p95 (octomap/ours)": ref_stages[k]["p95_ms"] / stages[k]["p95_ms"]
            if k in ref_stages
            else "",
        }
        for k in STAGES
    ]
    matcher_cpu = {"sgbm": stage_cpu["disparity"], **variant_cpu}
    matcher_rows = [
        {
            "matcher": m,
            "p50 ms": _pct(t)["p50_ms"],
            "p95 ms": _pct(t)["p95_ms"],
            "CPU p50 ms": _pct(matcher_cpu[m])["p50_ms"] if m in matcher_cpu else "",
            "density": mean_rate(rates[m], "density"),
            "bad 1px": mean_rate(rates[m], "bad_1px"),
            "bad 3px": mean_rate(rates[m], "bad_3px"),
            "bad 1px (valid)": mean_rate(rates[m], "bad_1px_valid"),
            "bad 3px (valid)": mean_rate(rates[m], "bad_3px_valid"),
        }
        for m, t in (("sgbm", stage_t["disparity"]), ("bm", bm_t), *variant_t.items())
    ]
    acc_rows = []
    for leg, r in per_leg.items():
        for who in ("ours", "near_face", "octomap"):
            vox = r["voxels_octomap" if who == "octomap" else "voxels_ours"]
            err = r[f"distance_error_{who}"]
            acc_rows.append(
                {
                    "leg": leg,
                    "map": {"near_face": "ours, near faces"}.get(who, who),
                    "occupied": vox["occupied"],
                    "precision": vox["precision"],
                    "recall": vox["recall"],
                    "dist |err| p50 m": err["median_abs_m"],
                    "dist |err| p95 m": err["p95_abs_m"],
                    "dist err mean m": err["mean_signed_m"],
                    "dist err p99 m": err["p99_signed_m"],
                    "dist err max m": err["max_signed_m"],
                }
            )
    reuse = ", ".join(f"{k} {v['edt_reused']} of {v['frames']}" for k, v in per_leg.items())
    text = "\n\n".join(
        [
            f"## Perception per 640x480 frame ({len(stage_t['sum'])} frames, {int(np.median(n_points))} points per cloud, 2 CPUs, load average {load_start} at the start, {', '.join(f'{x:.1f}' for x in os.getloadavg())} at the end)",
            "Latency of one frame through the chain, stage after stage (wall clock), and the CPU time of "
            "each stage (all threads of the process: SGBM and the EDT run on both cores).",
            markdown_table(rows),
            f"OctoMap insertion without discretize (every ray cast): p50 {_pct(ref_nodisc)['p50_ms']:.1f} ms, p95 {_pct(ref_nodisc)['p95_ms']:.1f} ms. "
            f"EDT reused (window and obstacles unchanged): {reuse}",
            "## Disparity matchers",
            markdown_table(matcher_rows),
            "## Accuracy against the exact geometry",
            markdown_table(acc_rows),
        ]
    )
    print(text)
    write_markdown(args.out, NAME, text)
    data = {
        "cpu": cpu,
        "stages_ours": stages,
        "stages_ours_cpu": stages_cpu,
        "stages_octomap": ref_stages,
        "octomap_insert_no_discretize": _pct(ref_nodisc),
        "matchers": matcher_rows,
        "accuracy": per_leg,
        "points_per_cloud_median": int(np.median(n_points)),
        "raw_ms": {k: (np.asarray(v) * 1e3).tolist() for k, v in stage_t.items()},
        "raw_cpu_ms": {k: (np.asarray(v) * 1e3).tolist() for k, v in stage_cpu.items()},
    }
    write_json(args.out, NAME, data)
    _plot(args.out, stage_t, ref_t)
    return 0


def _plot(out: Any, ours: dict[str, list[float]], ref: dict[str, list[float]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(8, 4))
    keys = ["disparity", "cloud", "insertion", "edt", "sum"]
    x = np.arange(len(keys))
    for off, (lab, src) in ((-0.2, ("ours", ours)), (0.2, ("octomap", ref))):
        p50 = [np.percentile(np.asarray(src[k]) * 1e3, 50) if k in src else np.nan for k in keys]
        p95 = [np.percentile(np.asarray(src[k]) * 1e3, 95) if k in src else np.nan for k in keys]
        ax.bar(x + off, p50, 0.38, label=f"{lab} p50")
        ax.scatter(x + off, p95, marker="_", s=200, color="k")
    ax.axhline(100, color="C3", ls=":", label="10 Hz budget")
    ax.axhline(50, color="C2", ls=":", label="20 Hz target")
    ax.set_xticks(x, keys)
    ax.set_ylabel("ms per 640x480 frame (bars p50, ticks p95)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / f"{NAME}.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
