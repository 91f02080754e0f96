"""Excavators of random size and layout (1.5-40 t, bucket or gripper, 1-2 per scene) from the independent box scene
builder (tests/lidar_boxes_scene.py), processed without a machine file: with the shipped machine's fixed geometry
and with the geometry estimated from the points (``estimate_geometry``), in the same run.

Per mode: machines found (an estimate whose base lies within 2 m of the true base), phantom machines (estimates
within 2 m of no true base), tool-point error of the found ones, targets found (an estimated target within 1 m of
the true centre) and their centroid error, targets seen (30 points or more on the target: the others hide behind
a machine or below the scanner's lowest beam) and found of those, and the update time on one core. Bars of issue
#17: >= 95 % found, tool within 0.3 m, target centroid within 0.2 m. The reported uncertainty: the share of tool
points whose error is within 1 and 2 times the norm of their std (``tip_std_m``; a calibrated Gaussian gives about
61-68 % and 95-99 %). Writes benchmarks/results/lidar_any_machine.json.
Streams (``build_stream``: the same builder's machines at work, joints moving up to 4-10 deg per update): with
the geometry estimated and refined over the stream (:class:`sitepose.lidar.workspace.WorkspaceTracker`), the tool
point on the first update and on the later ones.
``python benchmarks/lidar_any_machine.py [scenes] [streams] [updates]`` (default 10, 10, 5); ``--first-seed N``
takes the scenes' seeds from N (held-out scenes: 20 with ``20 0 0``), ``--out`` writes elsewhere than the committed
JSON (``--help``).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from lidar_boxes_scene import build_scene, build_stream  # noqa: E402
from sitepose.lidar.classify import load_classifier  # noqa: E402
from sitepose.lidar.workspace import WorkspaceConfig, WorkspaceTracker, process_update  # noqa: E402

OUT = Path(__file__).parent / "results" / "lidar_any_machine.json"


def _found(r, m):
    """The estimate of true machine ``m``: the first whose base lies within 2 m of the true base (None: missed)."""
    return next((e for _, e in r.excavators if np.hypot(*(e.base_m[:2] - m["base_m"][:2])) < 2.0), None)


def _tip_errors(r, truth) -> list:
    """Per true machine: the tool-point error of its estimate (None: not found)."""
    return [None if (e := _found(r, m)) is None else float(np.linalg.norm(e.end_effector_m - m["tip_m"]))
            for m in truth["machines"]]


def _summary(errors: list, ms: list) -> dict:
    e = np.array([x for x in errors if x is not None])
    return {"machines": len(errors), "found": len(e), "tip_error_m_median": float(np.median(e)),
            "tip_within_0.3m_of_found": float(np.mean(e < 0.3)), "update_ms_median": float(np.median(ms))}


def run_streams(n_streams: int, updates: int) -> dict:
    """First and later updates of streams of machines at work, the geometry refined over each stream."""
    first, later, ms_first, ms_later = [], [], [], []
    for seed in range(n_streams):
        tracker = WorkspaceTracker(WorkspaceConfig(estimate_geometry=True))
        for u, (pts, truth) in enumerate(build_stream(seed, 1 + seed % 2, updates)):
            t = time.perf_counter()
            r = tracker.step(pts, u, float(u))
            (ms_later if u else ms_first).append(1e3 * (time.perf_counter() - t))
            (later if u else first).extend(_tip_errors(r, truth))
    return {"streams": n_streams, "updates": updates, "first_update": _summary(first, ms_first),
            "later_updates": _summary(later, ms_later)}


def run(n_scenes: int, first_seed: int = 0) -> dict:
    load_classifier()
    modes = {"fixed_geometry": WorkspaceConfig(), "estimated_geometry": WorkspaceConfig(estimate_geometry=True)}
    seeds = range(first_seed, first_seed + n_scenes)
    out = {"scenes": n_scenes,
           "builder": f"tests/lidar_boxes_scene.py (seeds {seeds.start}..{seeds.stop - 1}, 1 machine on even, 2 odd)"}
    scenes = [build_scene(seed, 1 + seed % 2) for seed in seeds]
    out["points_per_scene"] = [len(p) for p, _ in scenes]
    out["masses_t"] = [round(m["mass_t"], 1) for _, t in scenes for m in t["machines"]]
    for name, cfg in modes.items():
        found, tip, tgt, ms, boom_err, tip_sd = 0, [], [], [], [], []
        total = phantoms = 0
        seen = []
        for pts, truth in scenes:
            t = time.perf_counter()
            r = process_update(pts, cfg)
            ms.append(1e3 * (time.perf_counter() - t))
            phantoms += sum(all(np.hypot(*(e.base_m[:2] - m["base_m"][:2])) >= 2.0 for m in truth["machines"])
                            for _, e in r.excavators)
            for m, err in zip(truth["machines"], _tip_errors(r, truth)):
                total += 1
                if err is not None:
                    found += 1
                    tip.append(err)
                    tip_sd.append(float(np.linalg.norm((e := _found(r, m)).end_effector_std_m)))
                    if e.geometry:
                        boom_err.append(abs(e.geometry["boom_m"] - m["boom_m"]))
            for tg in truth["targets"]:
                d = [float(np.linalg.norm(x.centroid_m - tg["centroid_m"])) for _, x in r.targets]
                tgt.append(min(d) if d else None)
                seen.append(tg["n_points"] >= 30)
        tip_a = np.array(tip)
        tg_a = np.array([d for d in tgt if d is not None and d < 1.0])      # found: an estimate within 1 m
        out[name] = {"found": found, "machines": total, "found_fraction": found / total if total else None,
                     "phantom_machines": phantoms,
                     "tip_error_m_median": float(np.median(tip_a)) if len(tip_a) else None,
                     "tip_within_0.3m_of_found": float(np.mean(tip_a < 0.3)) if len(tip_a) else None,
                     "tip_within_1_std": float(np.mean(tip_a <= np.array(tip_sd))) if len(tip_a) else None,
                     "tip_within_2_std": float(np.mean(tip_a <= 2 * np.array(tip_sd))) if len(tip_a) else None,
                     "targets_found": len(tg_a), "targets": len(tgt), "targets_seen": int(sum(seen)),
                     "targets_found_of_seen": sum(1 for d, s in zip(tgt, seen) if s and d is not None and d < 1.0),
                     "target_centroid_error_m_median": float(np.median(tg_a)) if len(tg_a) else None,
                     "target_within_0.2m": float(np.mean(tg_a < 0.2)) if len(tg_a) else None,
                     "targets_within_0.2m_of_seen": sum(1 for d, v in zip(tgt, seen) if v and d is not None and d < .2),
                     "boom_length_error_m_median": float(np.median(boom_err)) if boom_err else None,
                     "update_ms_median": float(np.median(ms))}
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", type=int, nargs="?", default=10)
    ap.add_argument("streams", type=int, nargs="?", default=10)
    ap.add_argument("updates", type=int, nargs="?", default=5)
    ap.add_argument("--first-seed", type=int, default=0, help="the scenes' first seed (streams: always 0..)")
    ap.add_argument("--out", type=Path, default=OUT, help=f"the JSON written (default {OUT.relative_to(ROOT)})")
    a = ap.parse_args()
    result = run(a.scenes, a.first_seed) if a.scenes else {"scenes": 0}
    if a.streams:
        result["estimated_geometry_streams"] = run_streams(a.streams, a.updates)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
