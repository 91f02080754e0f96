"""LiDAR workspace benchmark: time per update (each stage and total) on ~324,000 points beside Open3D's own
voxel + RANSAC + DBSCAN on the same cloud (interleaved in the same run), peak memory, scaling from 100k to 2M
points, and the Table 2 accuracy (d1, d2, d3) on 20 simulated two-excavator trials.

Runs on one core: the thread pools are limited to one thread and the process is pinned to one CPU (as
``OMP_NUM_THREADS=1 taskset -c 0``). Writes benchmarks/results/lidar.json. ``python benchmarks/lidar.py [trials]``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from _cli import bench_args  # noqa: E402
from sitepose.lidar.classify import load_classifier  # noqa: E402
from sitepose.lidar.scanner import Vlp16Mount  # noqa: E402
from sitepose.lidar.workspace import process_update  # noqa: E402
from sitepose.studies.lidar_evaluation import evaluate_trials, table2_rows  # noqa: E402
from sitepose.studies.lidar_scene import random_scene, simulate_update  # noqa: E402

OUT = Path(__file__).parent / "results" / "lidar.json"
STAGES = ("ground", "voxel", "cluster", "classify", "excavator", "targets_distances", "total")


def pin_one_core() -> str:
    """Pin this process to the first CPU it may use (as ``taskset -c``); returns a note of what was done."""
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"pinned to cpu {cpu}"
    except (AttributeError, OSError) as exc:          # not Linux
        return f"not pinned ({exc})"


def open3d_pipeline(points):
    """Open3D's own voxel (0.1 m) + RANSAC plane (0.12 m, 200 iterations) + DBSCAN (0.15 m, 5) on the cloud."""
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    t0 = time.perf_counter()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    v = pc.voxel_down_sample(0.1)
    t1 = time.perf_counter()
    _, inl = v.segment_plane(0.12, 3, 200)
    rest = v.select_by_index(inl, invert=True)
    t2 = time.perf_counter()
    labels = np.asarray(rest.cluster_dbscan(0.15, 5))
    t3 = time.perf_counter()
    return {"voxel": t1 - t0, "ransac": t2 - t1, "dbscan": t3 - t2, "total": t3 - t0,
            "clusters": int(labels.max() + 1)}


def interleaved(points, repeats: int):
    """``repeats`` updates of ours and of Open3D, alternating, after one warm-up of each; medians in ms."""
    process_update(points)
    open3d_pipeline(points)
    ours, o3d = [], []
    for _ in range(repeats):
        ours.append(process_update(points).timing_s)
        o3d.append(open3d_pipeline(points))
    med = {k: float(np.median([r[k] for r in ours])) * 1000 for k in STAGES}
    o3d_med = {k: float(np.median([r[k] for r in o3d])) * 1000 for k in ("voxel", "ransac", "dbscan", "total")}
    ratios = [a["total"] / b["total"] for a, b in zip(ours, o3d)]
    return med, o3d_med, float(np.median(ratios)), [r["total"] * 1000 for r in ours]


def main(repeats: int = 15, trials: int = 20) -> dict:
    t_start = time.perf_counter()
    load0 = round(os.getloadavg()[0], 2)
    pinned = pin_one_core()
    load_classifier()                  # fitted once per process, not per update
    # The study's update holds 324,000 points; the simulated sky returns nothing, so the same count needs 3.2 s.
    scene = random_scene(11, n_excavators=2)
    upd = simulate_update(scene, Vlp16Mount(update_s=3.2), rng=11, n_slices=4)
    pts = upd.points_m
    print(f"cloud: {len(pts):,} points, {len(upd.truth['excavators'])} machines; {pinned}, "
          f"OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}")
    stages, o3d_stages, ratio, totals = interleaved(pts, repeats)
    found = len(process_update(pts).excavators)
    print(f"ours   (ms, median of {repeats}):", {k: round(v, 1) for k, v in stages.items()})
    print("open3d (ms, same run)     :", {k: round(v, 1) for k, v in o3d_stages.items()})
    print(f"ratio ours/open3d = {ratio:.2f} (median of per-pair ratios); machines found {found}; "
          f"our totals min/median/max {min(totals):.0f}/{np.median(totals):.0f}/{max(totals):.0f} ms")
    # The same scene over a 2.4 s update (about 240,000 points): the machine fits' fixed cost weighs more there.
    upd240 = simulate_update(scene, Vlp16Mount(update_s=2.4), rng=11, n_slices=4)
    st240, o3d240, ratio240, _ = interleaved(upd240.points_m, repeats)
    small = {"points": len(upd240.points_m), "ours_ms": st240, "open3d_ms": o3d240, "ratio_ours_over_open3d": ratio240,
             "machines_found": len(process_update(upd240.points_m).excavators)}
    print(f"{len(upd240.points_m):,} points: ours {st240['total']:.1f} ms, open3d {o3d240['total']:.1f} ms, "
          f"ratio {ratio240:.2f}")
    tracemalloc.start()
    process_update(pts)
    peak_mb = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    print(f"peak traced memory of one update: {peak_mb:.0f} MB (input cloud {pts.nbytes / 2**20:.0f} MB)")
    rng = np.random.default_rng(0)
    scaling = []
    for n in (100_000, 324_000, 1_000_000, 2_000_000):
        reps = int(np.ceil(n / len(pts)))
        cloud = np.concatenate([pts + rng.normal(0, 0.01, pts.shape) for _ in range(reps)])[:n] if reps > 1 else \
            pts[rng.choice(len(pts), min(n, len(pts)), replace=False)]
        runs = [process_update(cloud) for _ in range(3)]
        o3d = [open3d_pipeline(cloud)["total"] for _ in range(3)]
        tracemalloc.start()
        process_update(cloud)
        peak = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
        row = {"points": len(cloud), "total_ms": float(np.median([r.timing_s["total"] for r in runs])) * 1000,
               "voxel_ms": float(np.median([r.timing_s["voxel"] for r in runs])) * 1000,
               "open3d_ms": float(np.median(o3d)) * 1000, "peak_traced_mb": peak,
               "machines": len(runs[0].excavators)}
        scaling.append(row)
        print(f"  {row['points']:>9,} points: {row['total_ms']:.0f} ms (voxel {row['voxel_ms']:.0f}), open3d "
              f"{row['open3d_ms']:.0f} ms, peak {peak:.0f} MB, {row['machines']} machines")
    t = time.perf_counter()
    table = evaluate_trials(trials, 0, 2)
    print(f"Table 2 on {trials} trials ({time.perf_counter() - t:.0f} s), machines found "
          f"{table['machines_found']}/{table['machines_expected']}:")
    for row in table2_rows(table):
        print("  ", row)
    kin = table["methods"]["kinematic_fit"]
    result = {
        "load_average_1min": {"start": load0, "end": round(os.getloadavg()[0], 2)},
        "update_240k": small,
        "threads": os.environ.get("OMP_NUM_THREADS"), "affinity": pinned,
        "points": len(pts), "update_s_simulated": 3.2, "repeats": repeats,
        "ours_ms": stages, "open3d_ms": o3d_stages, "ours_total_ms_runs": totals,
        "ratio_ours_over_open3d": ratio,
        "peak_traced_memory_mb": peak_mb,
        "scaling": scaling,
        "table2": table, "table2_rows": table2_rows(table),
        "bars": {"d1_mean_m<=0.10": kin["d1"]["mean_m"], "d2_mean_m<=0.07": kin["d2"]["mean_m"],
                 "d3_mean_m<=0.08": kin["d3"]["mean_m"], "update_ms<=80": stages["total"],
                 "ratio<=0.5": ratio, "update_ms_240k<=80": st240["total"], "ratio_240k<=0.5": ratio240,
                 "machines_found": f"{table['machines_found']}/{table['machines_expected']}"},
        "wall_s": time.perf_counter() - t_start,
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=1, default=float))
    print(f"wrote {OUT} ({result['wall_s']:.0f} s)")
    return result


if __name__ == "__main__":
    _a = bench_args(__doc__, OUT, ("trials", int, 20, "two-machine trials of Table 2"))
    OUT = _a.out
    main(trials=_a.trials)
