"""Excavators of random size and layout (1.5-40 t, bucket or gripper, 1-2 per scene) from the independent box scene
builder (tests/lidar_boxes_scene.py), processed without a machine file: with the shipped machine's fixed geometry
and with the geometry estimated from the points (``estimate_geometry``), in the same run.

Per mode: machines found (an estimate whose base lies within 2 m of the true base), phantom machines (estimates
within 2 m of no true base), tool-point error of the found ones, targets found (an estimated target within 1 m of
the true centre: a target hidden behind a machine is missed) and their centroid error, and the update time on one
core. Bars of issue #17: >= 95 %
found, tool within 0.3 m, target centroid within 0.2 m. Writes benchmarks/results/lidar_any_machine.json.
``python benchmarks/lidar_any_machine.py [scenes]`` (default 10).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from lidar_boxes_scene import build_scene  # noqa: E402
from sitepose.lidar.classify import load_classifier  # noqa: E402
from sitepose.lidar.workspace import WorkspaceConfig, process_update  # noqa: E402

OUT = Path(__file__).parent / "results" / "lidar_any_machine.json"


def run(n_scenes: int) -> dict:
    load_classifier()
    modes = {"fixed_geometry": WorkspaceConfig(), "estimated_geometry": WorkspaceConfig(estimate_geometry=True)}
    out = {"scenes": n_scenes, "builder": "tests/lidar_boxes_scene.py (seeds 0..n-1, 1 machine on even, 2 on odd)"}
    scenes = [build_scene(seed, 1 + seed % 2) for seed in range(n_scenes)]
    out["points_per_scene"] = [len(p) for p, _ in scenes]
    out["masses_t"] = [round(m["mass_t"], 1) for _, t in scenes for m in t["machines"]]
    for name, cfg in modes.items():
        found, tip, tgt, ms, boom_err = 0, [], [], [], []
        total = phantoms = 0
        for pts, truth in scenes:
            t = time.perf_counter()
            r = process_update(pts, cfg)
            ms.append(1e3 * (time.perf_counter() - t))
            phantoms += sum(all(np.hypot(*(e.base_m[:2] - m["base_m"][:2])) >= 2.0 for m in truth["machines"])
                            for _, e in r.excavators)
            for m in truth["machines"]:
                total += 1
                near = [e for _, e in r.excavators if np.hypot(*(e.base_m[:2] - m["base_m"][:2])) < 2.0]
                if near:
                    found += 1
                    tip.append(float(np.linalg.norm(near[0].end_effector_m - m["tip_m"])))
                    if near[0].geometry:
                        boom_err.append(abs(near[0].geometry["boom_m"] - m["boom_m"]))
            for tg in truth["targets"]:
                d = [float(np.linalg.norm(x.centroid_m - tg["centroid_m"])) for _, x in r.targets]
                tgt.append(min(d) if d else None)
        tip_a = np.array(tip)
        tg_a = np.array([d for d in tgt if d is not None and d < 1.0])      # found: an estimate within 1 m
        out[name] = {"found": found, "machines": total, "found_fraction": found / total,
                     "phantom_machines": phantoms,
                     "tip_error_m_median": float(np.median(tip_a)) if len(tip_a) else None,
                     "tip_within_0.3m_of_found": float(np.mean(tip_a < 0.3)) if len(tip_a) else None,
                     "targets_found": len(tg_a), "targets": len(tgt),
                     "target_centroid_error_m_median": float(np.median(tg_a)) if len(tg_a) else None,
                     "target_within_0.2m": float(np.mean(tg_a < 0.2)) if len(tg_a) else None,
                     "boom_length_error_m_median": float(np.median(boom_err)) if boom_err else None,
                     "update_ms_median": float(np.median(ms))}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(out, indent=1) + "\n")
    return out


if __name__ == "__main__":
    print(json.dumps(run(int(sys.argv[1]) if len(sys.argv) > 1 else 10), indent=1))
