"""Choose the predictor's detector threshold, minimum keypoint confidence and duplicate distance on validation
folders.

Each image is predicted once with permissive settings (threshold 0.02, no confidence gate, no duplicate
suppression); every (det_threshold, min_confidence, duplicate_dist) on a grid is then applied to those candidates
as `Predictor.predict` applies it (best score first) and scored: machines found, machines found with every
labelled keypoint within PCK 0.1, PCK@0.1 over all labelled keypoints (misses count as wrong) and false
detections per image.

Run: OMP_NUM_THREADS=1 .venv/bin/python benchmarks/keypoints_thresholds.py --model wide DIR [DIR ...]
(writes benchmarks/results/keypoints_thresholds.json)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

from sitepose.io.results import write_json_atomic
from sitepose.keypoints.dataset import load_coco
from sitepose.keypoints.evaluate import match_machines
from sitepose.keypoints.modelfile import load_model
from sitepose.keypoints.predict import Predictor, select_detections

DET = (0.05, 0.1, 0.15, 0.2, 0.3, 0.4)
CONF = (0.0, 0.15, 0.3)
DUP = (0.1, 0.2, 0.3, 0.4)


def collect(records, predictor) -> list[dict]:
    """Per image: candidates (score, keypoint confidences, box side, keypoints) and the truth."""
    out = []
    for r in records:
        img = cv2.imread(str(r.path), cv2.IMREAD_COLOR)
        preds = predictor.predict(img, fit=False)
        gts = [a for a in r.annotations if (a.keypoints[:, 2] > 0).any()]
        out.append({"score": np.array([p.score for p in preds]),
                    "conf": np.stack([p.confidence for p in preds]) if preds else np.zeros((0, 4)),
                    "side": np.array([max(p.bbox_px[2], p.bbox_px[3]) for p in preds]),
                    "pts": np.stack([p.keypoints_px for p in preds]) if preds else np.zeros((0, 4, 2)),
                    "gt": np.stack([a.keypoints for a in gts]) if gts else np.zeros((0, 4, 3)),
                    "size": np.array([max(a.bbox_px[2], a.bbox_px[3]) for a in gts])})
    return out


def kept(im: dict, det: float, conf: float, dup: float) -> np.ndarray:
    """Indices of the candidates the predictor would report with these settings (its own selection, replayed)."""
    above = np.flatnonzero(im["score"] >= det)
    chosen = select_detections(im["pts"][above], im["conf"][above], im["side"][above], conf, dup)
    return above[np.array(chosen, int)]


def score(images: list[dict], det: float, conf: float, dup: float) -> dict:
    n_gt = found = ok = hit = lab = false = 0
    for im in images:
        keep = kept(im, det, conf, dup)
        pts, gt = im["pts"][keep], im["gt"]
        vis = gt[..., 2] > 0
        n_gt += len(gt)
        lab += int(vis.sum())
        pairs = match_machines(pts, gt[..., :2], gt[..., 2], im["size"]) if len(gt) else []
        found += len(pairs)
        false += len(keep) - len(pairs)
        for i, j in pairs:
            good = np.linalg.norm(pts[i] - gt[j, :, :2], axis=1) <= 0.1 * im["size"][j]
            hit += int(good[vis[j]].sum())
            ok += int(good[vis[j]].all())
    return {"det_threshold": det, "min_confidence": conf, "duplicate_dist": dup, "found_rate": found / max(n_gt, 1),
            "found_with_pck0.1_rate": ok / max(n_gt, 1), "pck@0.1": hit / max(lab, 1),
            "false_per_image": false / max(len(images), 1)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="+", type=Path)
    ap.add_argument("--model", default="wide")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "keypoints_thresholds.json")
    a = ap.parse_args()
    torch.set_num_threads(1)
    predictor = Predictor(load_model(a.model), det_threshold=0.02, min_confidence=0.0, duplicate_dist=0.0)
    result = {"model": a.model, "data": [str(d) for d in a.data], "grid": {}}
    for d in a.data:
        images = collect(load_coco(d), predictor)
        rows = [score(images, t, c, u) for t in DET for c in CONF for u in DUP]
        result["grid"][d.name] = rows
        print(f"{d.name}: {len(images)} images")
        for row in rows:
            print("  " + "  ".join(f"{k} {v:.3f}" for k, v in row.items()))
    write_json_atomic(a.out, result)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
