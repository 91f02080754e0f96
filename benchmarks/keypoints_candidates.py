"""Benchmark of the candidate choice (sitepose.keypoints.candidates) against one fit on the top heatmap peaks, and
of the pipeline at the camera's resolution, on small rendered held-out sets.

For each set (COCO folders from `sitepose synth images`, given on the command line) the shipped model's 2D
predictions are made once; each machine matched to the truth is then fitted three ways on the same predictions:
``plain`` (top peaks, one kinematic fit: the default), ``choose`` (candidates, no detector prior; ``--choose``
in the CLI) and ``choose_prior`` (candidates ordered by the detector's own keypoints). Reported per way: 2D
error (px, % of the diagonal), PCK@0.1 of the box side, machines with every keypoint within PCK 0.1, 3D error of the
fit at the camera's distance (mean, median, share of keypoints off by > 500 mm: the gross errors), root-relative
3D (the study's measure), fit time; per set: the 2D rate and the full 2D+3D rate of the default.

Run: OMP_NUM_THREADS=1 .venv/bin/python benchmarks/keypoints_candidates.py DIR [DIR ...] --out OUT.json
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from _cli import bench_args
from sitepose.core.camera import PinholeCamera
from sitepose.core.transforms import RigidTransform
from sitepose.io.machines import load_machine
from sitepose.io.results import write_json_atomic
from sitepose.keypoints.dataset import load_coco
from sitepose.keypoints.evaluate import match_machines, root_relative_err_mm
from sitepose.keypoints.modelfile import load_model
from sitepose.keypoints.predict import Predictor

THREADS = int(os.environ.get("OMP_NUM_THREADS", "1"))
GROSS_MM = 500.0
WAYS = {"plain": {"choose": False}, "choose": {"choose": True, "detector_prior": False},
        "choose_prior": {"choose": True, "detector_prior": True}}


def run_set(folder: Path, model, limit: int = 0) -> dict:
    records = load_coco(folder)[: limit or None]
    preds = {w: Predictor(model, **kw) for w, kw in WAYS.items()}
    base = preds["choose_prior"]
    rows = {w: [] for w in WAYS}
    t2d, t3d, n_gt, n_found, n_gt_multi = [], {w: [] for w in WAYS}, 0, 0, 0
    for r in records:
        img = cv2.imread(str(r.path), cv2.IMREAD_COLOR)
        cam = PinholeCamera.from_dict(r.camera)
        wfc = RigidTransform.from_matrix(r.world_from_camera, "world", "camera")
        t0 = time.perf_counter()
        out = base.predict(img, fit=False)
        t2d.append(time.perf_counter() - t0)
        gts = [a for a in r.annotations if (a.keypoints[:, 2] > 0).sum() >= 1]
        n_gt += len(gts)
        n_gt_multi += len(gts) if len(gts) >= 2 else 0
        if not gts or not out:
            continue
        pairs = match_machines(np.stack([p.keypoints_px for p in out]), np.stack([a.keypoints[:, :2] for a in gts]),
                               np.stack([a.keypoints[:, 2] for a in gts]),
                               np.array([max(a.bbox_px[2], a.bbox_px[3]) for a in gts]))
        n_found += len(pairs)
        diag = float(np.hypot(r.width_px, r.height_px))
        for i, j in pairs:
            a, p = gts[j], out[i]
            g = load_machine(a.machine)
            for w, pr in preds.items():
                t0 = time.perf_counter()
                q = pr.fit_3d(p, cam, wfc, g)
                t3d[w].append(time.perf_counter() - t0)
                lab = a.keypoints[:, 2] > 0
                e2 = np.linalg.norm(q.keypoints_px - a.keypoints[:, :2], axis=1)
                side = max(a.bbox_px[2], a.bbox_px[3])
                row = {"err_px": e2[lab], "diag": diag, "pck": (e2[lab] < 0.1 * side),
                       "all_pck": bool((e2[lab] < 0.1 * side).all()), "n_machines": len(gts),
                       "occluded_flags": int(q.occluded.sum()) if q.occluded is not None else 0}
                if q.joints_m is not None:
                    e3 = np.linalg.norm(q.joints_m - a.keypoints_cam_m, axis=1) * 1000
                    row["err3d_mm"] = e3
                    row["rootrel_mm"] = root_relative_err_mm(q.joints_m, a.keypoints_cam_m)
                rows[w].append(row)
    res = {"folder": str(folder), "images": len(records), "size_px": [records[0].width_px, records[0].height_px],
           "machines": n_gt, "found": n_found,
           "rate_2d_hz": float(1.0 / np.mean(t2d)) if t2d else None}
    n_img = max(len(records), 1)
    for w in WAYS:
        rs = rows[w]
        e2 = np.concatenate([x["err_px"] for x in rs]) if rs else np.zeros(0)
        pct = np.concatenate([x["err_px"] / x["diag"] * 100 for x in rs]) if rs else np.zeros(0)
        e3 = np.concatenate([x["err3d_mm"] for x in rs if "err3d_mm" in x]) if rs else np.zeros(0)
        per_machine3 = [x["err3d_mm"].mean() for x in rs if "err3d_mm" in x]
        rr = np.concatenate([x["rootrel_mm"] for x in rs if "rootrel_mm" in x]) if rs else np.zeros(0)
        multi = [x for x in rs if x["n_machines"] >= 2]
        res[w] = {
            "err_px_mean": float(e2.mean()) if e2.size else None,
            "err_pct_diag_mean": float(pct.mean()) if pct.size else None,
            "pck_0_1": float(np.concatenate([x["pck"] for x in rs]).mean()) if rs else None,
            "machines_all_within_pck_0_1": float(np.mean([x["all_pck"] for x in rs])) if rs else None,
            "two_machine_all_within_pck_0_1": (float(sum(x["all_pck"] for x in multi) / n_gt_multi)
                                               if n_gt_multi else None),
            "err3d_mean_mm": float(e3.mean()) if e3.size else None,
            "err3d_median_keypoint_mm": float(np.median(e3)) if e3.size else None,
            "err3d_median_machine_mm": float(np.median(per_machine3)) if per_machine3 else None,
            "rootrel_mean_mm": float(rr.mean()) if rr.size else None,
            "gross_keypoints_over_500mm": int((e3 > GROSS_MM).sum()),
            "keypoints_3d": int(e3.size),
            "fits_failed": sum(1 for x in rs if "err3d_mm" not in x),
            "flagged_occluded": sum(x["occluded_flags"] for x in rs),
            "fit_ms_mean": float(np.mean(t3d[w]) * 1000) if t3d[w] else None,
            "rate_2d3d_hz": float(1.0 / (np.mean(t2d) + sum(t3d[w]) / n_img)) if t2d else None,
        }
    p, c = res["plain"]["gross_keypoints_over_500mm"], res["choose_prior"]["gross_keypoints_over_500mm"]
    res["gross_removed_share"] = float(1 - c / p) if p else None
    return res


def main(out: Path, folders: list[Path]) -> None:
    torch.set_num_threads(THREADS)
    limit = int(os.environ.get("KEYPOINTS_BENCH_N", "0"))
    model = load_model(None)
    sets = {}
    for d in folders:
        t0 = time.perf_counter()
        r = sets[Path(d).name] = run_set(Path(d), model, limit)
        keep = ("found", "machines", "gross_removed_share", "rate_2d_hz")
        print(Path(d).name, f"{time.perf_counter() - t0:.0f} s", {k: v for k, v in r.items() if k in keep})
        for w in WAYS:
            print("  ", w, {k: round(v, 3) if isinstance(v, float) else v for k, v in r[w].items()})
    write_json_atomic(out, {"threads": THREADS, "gross_mm": GROSS_MM, "model": str(model.path),
                            "note": "two_machine_all_within_pck_0_1: share of all true machines in images "
                                    "with two or more that were found with every keypoint within 0.1 box side",
                            "sets": sets})
    print(f"-> {out}")


if __name__ == "__main__":
    _a = bench_args(__doc__, None, ("folders", Path, None, "rendered image sets (`sitepose synth images`)", "+"))
    main(_a.out, _a.folders)
