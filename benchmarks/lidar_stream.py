"""LiDAR stream benchmark: each machine's fit warm-started from its pose in the last update against the cold fit
from the points alone (the library's own path before), on the same streams of simulated updates, interleaved in
the same run: the machine-fit stage and the whole update in ms, end-effector error against the truth, machines
found, and how often the warm start was enough.

Streams: ``scenes`` random two-machine workspaces, ``updates`` consecutive 2.4 s updates each (the joints move on
at their rates, up to 3-4 deg/s). One core, as ``benchmarks/lidar.py``. Writes benchmarks/results/lidar_stream.json.
``python benchmarks/lidar_stream.py [scenes] [updates]``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import sitepose.lidar.excavator as ex  # noqa: E402
from _cli import bench_args  # noqa: E402
from lidar import pin_one_core  # noqa: E402
from sitepose.lidar.classify import load_classifier  # noqa: E402
from sitepose.lidar.workspace import WorkspaceConfig, WorkspaceTracker  # noqa: E402
from sitepose.studies.lidar_scene import random_scene, scene_at, simulate_update  # noqa: E402

OUT = Path(__file__).parent / "results" / "lidar_stream.json"
UPDATE_S = 2.4


def _matched(res, truth) -> list[tuple[float, bool]]:
    """End-effector error (m) and whether the tool is right, for each true machine found within 2 m of its base."""
    out = []
    for tr in truth["excavators"]:
        d = [np.linalg.norm(e.base_m[:2] - tr["base_m"][:2]) for _, e in res.excavators]
        if d and min(d) < 2.0:
            e = res.excavators[int(np.argmin(d))][1]
            out.append((float(np.linalg.norm(e.end_effector_m - tr["end_effector_m"])), e.tool == tr["tool"]))
    return out


def main(scenes: int = 5, updates: int = 6) -> dict:
    t_start = time.perf_counter()
    pinned = pin_one_core()
    load_classifier()
    cold_calls = []
    real = ex._cold_fit
    ex._cold_fit = lambda *a: cold_calls.append(1) or real(*a)      # counts the fits the warm start did not spare
    rows = {"cold": [], "warm": []}
    n_machines = 0
    for s in range(scenes):
        scene = random_scene(100 + s, n_excavators=2)
        trackers = {"cold": WorkspaceTracker(WorkspaceConfig(warm_start=False)), "warm": WorkspaceTracker()}
        for i in range(updates):
            upd = simulate_update(scene_at(scene, i * UPDATE_S), rng=1000 * s + i, n_slices=4)
            n_machines += len(upd.truth["excavators"])
            for name in ("cold", "warm") if i % 2 == 0 else ("warm", "cold"):
                before = len(cold_calls)
                res = trackers[name].step(upd.points_m, i, i * UPDATE_S)
                rows[name].append({"scene": s, "update": i, "excavator_ms": res.timing_s["excavator"] * 1000,
                                   "total_ms": res.timing_s["total"] * 1000, "found": _matched(res, upd.truth),
                                   "cold_fits": len(cold_calls) - before, "machines": len(res.excavators)})
        print(f"scene {s}: warm excavator stage "
              f"{np.median([r['excavator_ms'] for r in rows['warm'] if r['scene'] == s]):.1f} ms, cold "
              f"{np.median([r['excavator_ms'] for r in rows['cold'] if r['scene'] == s]):.1f} ms", flush=True)
    ex._cold_fit = real

    def summary(name, first):
        rs = [r for r in rows[name] if (r["update"] == 0) == first]
        errs = [e for r in rs for e, _ in r["found"]]
        return {"updates": len(rs), "excavator_ms_median": float(np.median([r["excavator_ms"] for r in rs])),
                "total_ms_median": float(np.median([r["total_ms"] for r in rs])),
                "end_effector_err_m_mean": float(np.mean(errs)), "end_effector_err_m_median": float(np.median(errs)),
                "machines_found": len(errs), "tool_right": int(sum(ok for r in rs for _, ok in r["found"])),
                "cold_fits": int(sum(r["cold_fits"] for r in rs))}

    later = {n: summary(n, False) for n in rows}
    ratio = [w["excavator_ms"] / c["excavator_ms"] for w, c in zip(rows["warm"], rows["cold"], strict=True)
             if w["update"] > 0]
    result = {
        "machine_note": "shared 2-core machine: timings vary by up to 1.6 x between runs; the ratio is per update",
        "affinity": pinned, "scenes": scenes, "updates_per_scene": updates, "update_s": UPDATE_S,
        "machines_in_updates": n_machines,
        "after_the_first_update": later,
        "first_update": {n: summary(n, True) for n in rows},
        "excavator_stage_ratio_warm_over_cold_median": float(np.median(ratio)),
        "rows": rows, "wall_s": time.perf_counter() - t_start,
    }
    w, c = later["warm"], later["cold"]
    print(f"after the first update ({w['updates']} updates, {n_machines} machine views in all):")
    print(f"  excavator stage: warm {w['excavator_ms_median']:.1f} ms, cold {c['excavator_ms_median']:.1f} ms "
          f"(median ratio {result['excavator_stage_ratio_warm_over_cold_median']:.2f}); whole update "
          f"{w['total_ms_median']:.1f} / {c['total_ms_median']:.1f} ms")
    print(f"  end effector: warm {w['end_effector_err_m_mean']:.3f} m mean ({w['machines_found']} found), cold "
          f"{c['end_effector_err_m_mean']:.3f} m ({c['machines_found']}); tool right {w['tool_right']} / "
          f"{c['tool_right']}; cold fits run: warm {w['cold_fits']}, cold {c['cold_fits']}")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    tmp = OUT.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=1, default=float))
    tmp.replace(OUT)
    print(f"wrote {OUT} ({result['wall_s']:.0f} s)")
    return result


if __name__ == "__main__":
    _a = bench_args(__doc__, OUT, ("scenes", int, 5, "streams"), ("updates", int, 6, "updates a stream"))
    OUT = _a.out
    main(_a.scenes, _a.updates)
