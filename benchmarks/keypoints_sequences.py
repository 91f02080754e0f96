"""3D from image sequences of a fixed camera: per-frame kinematic fits against the static-machine sequence fit
(`sitepose.keypoints.sequence_fit`), on freshly rendered dig cycles (12 sequences x 40 frames, lab and site at
10 m), with the shipped model's detected keypoints.

Two ways to form each machine's frames: by the truth (each detection assigned to a true machine by the
evaluation's matching), and as `predict --static-camera` does, by `link_static_tracks` on the detections alone
(then each fitted detection is scored against the true machine it matches, false detections are left out).

Run: OMP_NUM_THREADS=1 .venv/bin/python benchmarks/keypoints_sequences.py
(writes benchmarks/results/keypoints_sequences.json)
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from collections import defaultdict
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
from sitepose.keypoints.evaluate import match_machines
from sitepose.keypoints.kinematic_fit import fit_excavator
from sitepose.keypoints.modelfile import load_model
from sitepose.keypoints.predict import Predictor
from sitepose.keypoints.sequence_fit import fit_static_sequence, link_static_tracks
from sitepose.synthetic.images import SynthOptions, write_dataset

OUT = Path(__file__).parent / "results" / "keypoints_sequences.json"

THREADS = int(os.environ.get("OMP_NUM_THREADS", "1"))
SETS = {"lab": (SynthOptions("lab", sequence_frames=40), 301),
        "site_10m": (SynthOptions("site", distance_m=(10.0, 10.0), sequence_frames=40), 300)}


def _tracks(folder: Path, predictor: Predictor) -> tuple[dict, dict]:
    """Detected keypoints per (sequence, true machine), in frame order, with the truth; and per sequence every
    frame's detections with, for each, its true match or None."""
    raw = json.loads((folder / "annotations.json").read_text())
    index = defaultdict(list)                      # image id -> (camera-frame keypoints, ground position)
    for a in raw["annotations"]:
        index[a["image_id"]].append((np.asarray(a["keypoints_cam_m"]), np.asarray(a["world_from_machine"])[:2, 3]))
    tracks = defaultdict(list)
    frames = defaultdict(list)
    for r in load_coco(folder):
        preds = predictor.predict(cv2.imread(str(r.path)))
        gts = [a for a in r.annotations if (a.keypoints[:, 2] > 0).any() and a.keypoints_cam_m is not None]
        truth_of = [None] * len(preds)
        frames[r.extra["sequence"]].append({"frame": r.extra["frame"], "preds": preds, "truth": truth_of,
                                            "camera": r.camera, "wfc": r.world_from_camera,
                                            "machine": r.annotations[0].machine if r.annotations else None})
        if not preds or not gts:
            continue
        pairs = match_machines(np.stack([p.keypoints_px for p in preds]), np.stack([a.keypoints[:, :2] for a in gts]),
                               np.stack([a.keypoints[:, 2] for a in gts]),
                               np.array([max(a.bbox_px[2:]) for a in gts]))
        for i, j in pairs:
            a = gts[j]
            xy = next(xy for kc, xy in index[r.image_id] if np.allclose(kc, a.keypoints_cam_m))
            key = (r.extra["sequence"], tuple(np.round(xy, 2)))
            truth_of[i] = (a.keypoints_cam_m, xy)
            tracks[key].append({"frame": r.extra["frame"], "uv": preds[i].keypoints_px, "conf": preds[i].confidence,
                                "truth_cam_m": a.keypoints_cam_m, "xy": xy, "camera": r.camera,
                                "wfc": r.world_from_camera, "machine": a.machine})
    return tracks, frames


def _linked_errors(frames: dict) -> dict:
    """3D error of the sequence fit on tracks linked from the detections alone (as predict --static-camera)."""
    err, pos, n_tracks, seconds, n_frames = [], [], 0, 0.0, 0
    for items in frames.values():
        items.sort(key=lambda f: f["frame"])
        items = [f for f in items if f["machine"]]
        if not items:
            continue
        cam = PinholeCamera.from_dict(items[0]["camera"])
        wfc = RigidTransform.from_matrix(items[0]["wfc"], "world", "camera")
        g = load_machine(items[0]["machine"])
        t0 = time.perf_counter()
        tracks = link_static_tracks([np.array([p.keypoints_px[0] for p in f["preds"]]).reshape(-1, 2) for f in items],
                                    [np.array([p.bbox_px for p in f["preds"]]).reshape(-1, 4) for f in items])
        n_tracks += len(tracks)
        for track in tracks:
            preds = [items[t]["preds"][i] for t, i in track]
            fits = fit_static_sequence(np.stack([p.keypoints_px for p in preds]), cam, wfc, g,
                                       np.stack([p.confidence for p in preds]))
            for (t, i), f in zip(track, fits, strict=True):
                truth = items[t]["truth"][i]
                if f.success and truth is not None:
                    err.append(np.linalg.norm(f.keypoints_cam_m - truth[0], axis=1).mean() * 1000)
                    pos.append(np.linalg.norm(f.position_m[:2] - truth[1]))
        seconds += time.perf_counter() - t0
        n_frames += sum(len(f["preds"]) for f in items)
    e = np.array(err)
    return {"mean_err3d_mm": float(e.mean()), "median_err3d_mm": float(np.median(e)), "machines_fitted": len(e),
            "position_err_median_m": float(np.median(pos)), "tracks": n_tracks,
            "ms_per_detection": seconds / max(n_frames, 1) * 1000}


def _errors(tracks: dict) -> dict:
    err = defaultdict(list)
    pos = defaultdict(list)
    seconds = defaultdict(float)
    frames = 0
    for items in tracks.values():
        items.sort(key=lambda t: t["frame"])
        cam = PinholeCamera.from_dict(items[0]["camera"])
        wfc = RigidTransform.from_matrix(items[0]["wfc"], "world", "camera")
        g = load_machine(items[0]["machine"])
        uv = np.stack([t["uv"] for t in items])
        conf = np.stack([t["conf"] for t in items])
        frames += len(items)
        t0 = time.perf_counter()
        single = [fit_excavator(u, cam, wfc, g, c) for u, c in zip(uv, conf, strict=True)]
        seconds["per-frame fit"] += time.perf_counter() - t0
        runs = {"per-frame fit": single}
        for window in (1, 5):
            name = f"sequence fit, median over {window} frames" if window > 1 else "sequence fit, no median"
            t0 = time.perf_counter()
            runs[name] = fit_static_sequence(uv, cam, wfc, g, conf, median_window=window)
            seconds[name] += time.perf_counter() - t0
        for name, fits in runs.items():
            for f, t in zip(fits, items, strict=True):
                if f.success:
                    err[name].append(np.linalg.norm(f.keypoints_cam_m - t["truth_cam_m"], axis=1).mean() * 1000)
                    pos[name].append(np.linalg.norm(f.position_m[:2] - t["xy"]))
    out = {}
    for name, e in err.items():
        e = np.array(e)
        out[name] = {"mean_err3d_mm": float(e.mean()), "median_err3d_mm": float(np.median(e)),
                     "machines_fitted": len(e), "position_err_median_m": float(np.median(pos[name])),
                     "ms_per_frame": seconds[name] / max(frames, 1) * 1000}
    out["tracks"] = len(tracks)
    out["frames"] = frames
    return out


def main() -> int:
    torch.set_num_threads(THREADS)
    predictor = Predictor(load_model())
    results = {"threads": THREADS, "note": "12 dig cycles x 40 frames per set, fixed camera and machines; "
               "detections assigned to true machines by matching"}
    with tempfile.TemporaryDirectory() as tmp:
        for name, (opts, seed) in SETS.items():
            write_dataset(Path(tmp) / name, 480, opts, seed=seed, workers=1)
            tracks, frames = _tracks(Path(tmp) / name, predictor)
            results[name] = _errors(tracks)
            results[name]["sequence fit on linked tracks (as predict --static-camera)"] = _linked_errors(frames)
            for k, v in results[name].items():
                print(f"{name} {k}: {v}")
    path = OUT
    write_json_atomic(path, results)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    OUT = bench_args(__doc__, OUT).out
    sys.exit(main())
