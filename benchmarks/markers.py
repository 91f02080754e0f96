"""Marker stage benchmark: frames per second end to end beside the raw AprilTag call, accuracy bars, backends.

The default backend (apriltag-python, libapriltag 3.4.5) times the end-to-end and raw figures; the ``backends``
section compares it with pupil-apriltags (libapriltag 3.1.0) on the same frames: raw detector time, corner error
against the renderer's exact corners, the official AprilTag test images, a sharp synthetic square.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/markers.py`` (one core). Writes benchmarks/results/markers.json.
Timings are the best of ``REPEATS`` passes over the same in-memory frames (the machine may be shared).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np

from _cli import bench_args
from sitepose.io.results import JsonlWriter, write_json_atomic
from sitepose.io.video import Frame
from sitepose.markers.detect import (
    APRILTAG_TO_OPENCV_PX,
    BACKENDS,
    DEFAULT_BACKEND,
    DetectorConfig,
    TagDetector,
    backend_info,
    read_luma_apriltag,
)
from sitepose.markers.rig import rig_from_dict
from sitepose.markers.track import MarkerTracker
from sitepose.studies.markers_sensitivity import BASE, evaluate_cell
from sitepose.synthetic.marker_scene import (
    make_marker_scene,
    render_marker_frame,
    scene_rig_dict,
    sweep_inclinations_deg,
)

N_FRAMES = 40
REPEATS = 3
OUT = Path(__file__).parent / "results" / "markers.json"
OFFICIAL = Path(__file__).parents[1] / "tests" / "data" / "apriltag"


def _best(fn, repeats=REPEATS) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def speed(width: int, height: int) -> dict:
    cv2.setNumThreads(1)
    scene = make_marker_scene(width_px=width, height_px=height, distance_m=6.0 if width > 640 else 4.0,
                              noise_sigma=3.0, blur_sigma_px=0.6, rng=0)
    truth, rates = sweep_inclinations_deg(N_FRAMES)
    frames = [render_marker_frame(scene, a, rates_deg_s=r, exposure_s=0.008, rng=i)
              for i, (a, r) in enumerate(zip(truth, rates, strict=True))]
    images = [f.image for f in frames]
    grays = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in images]
    out: dict = {"resolution": f"{width}x{height}", "frames": N_FRAMES, "backend": DEFAULT_BACKEND}
    base_rig = scene_rig_dict(scene)

    def tracker(method, roi):
        return MarkerTracker(rig_from_dict({**base_rig, "detector": {"roi_tracking": roi}}), method)

    # Raw detector and full-frame end to end interleaved frame by frame, so that a shared machine's load hits
    # both alike; the ratio is the sum over frames of the best of REPEATS passes.
    tk = tracker("planar", False)
    raw_t = np.full(N_FRAMES, np.inf)
    e2e_t = {m: np.full(N_FRAMES, np.inf) for m in ("planar", "pnp")}
    # The other binding's raw call on the same frames, in the same loop (a backend comparison, not a bar).
    others = {b: TagDetector(DetectorConfig(backend=b)) for b in BACKENDS if b != DEFAULT_BACKEND}
    other_t = {b: np.full(N_FRAMES, np.inf) for b in others}
    for _ in range(REPEATS):
        trackers = {m: tracker(m, False) for m in e2e_t}
        for i, (im, g) in enumerate(zip(images, grays, strict=True)):
            t0 = time.perf_counter()
            tk.detector.detect_raw(g)
            raw_t[i] = min(raw_t[i], time.perf_counter() - t0)
            for m, t in trackers.items():
                t0 = time.perf_counter()
                t.process(Frame(i, i / 30, im))
                e2e_t[m][i] = min(e2e_t[m][i], time.perf_counter() - t0)
            for b, det in others.items():
                t0 = time.perf_counter()
                det.detect_raw(g)
                other_t[b][i] = min(other_t[b][i], time.perf_counter() - t0)
    raw = raw_t.mean()
    out["raw_detector_ms_by_backend"] = {DEFAULT_BACKEND: 1e3 * raw, **{b: 1e3 * v.mean() for b, v in other_t.items()}}
    out["corner_error_px_by_backend"] = {b: corner_errors(TagDetector(DetectorConfig(backend=b)), frames)
                                         for b in BACKENDS}
    out["raw_detector_ms"] = 1e3 * raw
    out["raw_detector_fps"] = 1 / raw
    for m, v in e2e_t.items():
        out[f"{m}_ms"] = 1e3 * v.mean()
        out[f"{m}_fps"] = 1 / v.mean()
        out[f"{m}_ratio_to_raw"] = v.mean() / raw
    for method in ("planar", "pnp"):
        def run(method=method):
            t = tracker(method, True)
            for i, im in enumerate(images):
                t.process(Frame(i, i / 30, im))
        sec = _best(run) / N_FRAMES
        out[f"{method}_roi_ms"] = 1e3 * sec
        out[f"{method}_roi_fps"] = 1 / sec
        out[f"{method}_roi_ratio_to_raw"] = sec / raw
    with tempfile.TemporaryDirectory() as tmp:
        def run_io():
            t = tracker("planar", True)
            with JsonlWriter(Path(tmp) / "o.jsonl") as w:
                for i, im in enumerate(images):
                    w.write(t.process(Frame(i, i / 30, im)))
        sec = _best(run_io) / N_FRAMES
    out["planar_roi_jsonl_ms"] = 1e3 * sec
    out["planar_roi_jsonl_fps"] = 1 / sec
    return out


def corner_errors(det: TagDetector, frames) -> dict:
    """Corner distance (px) of the detector's corners to the renderer's exact ones, over all tags of the frames."""
    errs, missed = [], 0
    for f in frames:
        found = {d.tag_id: d for d in det.detect(f.image)}
        missed += len(set(f.visible) - set(found))
        errs += [np.linalg.norm(found[t].corners_px - f.corners_px[t], axis=1) for t in f.visible if t in found]
    e = np.concatenate(errs)
    return {"mean": float(e.mean()), "p95": float(np.percentile(e, 95)), "max": float(e.max()), "missed": missed}


def official_images(backend: str) -> dict:
    """The official AprilTag images with upstream's settings: tags found, false positives, worst coordinate error."""
    import re

    num = re.compile(r"-?\d+\.\d+")
    det = TagDetector(DetectorConfig(quad_decimate=1.0, refine_edges=False, min_decision_margin=0.0, max_hamming=2,
                                     backend=backend))
    worst, found_n, expected, false_pos = [], 0, 0, 0
    for path in sorted(OFFICIAL.glob("*.jpg")):
        ref = [(int(line.split(",")[0]), np.array([float(v) for v in num.findall(line)]).reshape(4, 2))
               for line in path.with_suffix(".txt").read_text().splitlines() if line.strip()]
        found = det.detect(read_luma_apriltag(path, backend))
        expected += len(ref)
        used = set()
        for tag_id, corners in ref:
            errs = [np.abs(d.corners_px - (corners + APRILTAG_TO_OPENCV_PX)).max()
                    if d.tag_id == tag_id and i not in used else np.inf for i, d in enumerate(found)]
            i = int(np.argmin(errs)) if errs else -1
            if i >= 0 and errs[i] < 2.0:
                used.add(i)
                found_n += 1
                worst.append(float(errs[i]))
        false_pos += len(found) - len(used)
    w = np.array(worst)
    return {"expected": expected, "found": found_n, "false_positives": false_pos, "max_coord_error_px": float(w.max()),
            "over_0.1px": int((w > 0.1).sum()), "median_coord_error_px": float(np.median(w))}


def square_edges(backend: str) -> dict:
    """Corner error (px) on a sharp axis-aligned tag whose edges lie exactly at 69.5 and 229.5 px (OpenCV)."""
    tag = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), 7, 8)
    canvas = np.full((300, 300), 255, np.uint8)
    canvas[50:250, 50:250] = cv2.resize(np.pad(tag, 1, constant_values=255), (200, 200),
                                        interpolation=cv2.INTER_NEAREST)
    edges = np.array([69.5, 69.5, 229.5, 229.5])
    out = {}
    for decimate in (1.0, 2.0):
        for refine in (True, False):
            (d,) = TagDetector(DetectorConfig(quad_decimate=decimate, refine_edges=refine, backend=backend)).detect(
                canvas)
            out[f"decimate{decimate:g}_refine_{str(refine).lower()}"] = float(max(
                np.abs(np.sort(d.corners_px[:, 0]) - edges).max(), np.abs(np.sort(d.corners_px[:, 1]) - edges).max()))
    return out


def backends() -> dict:
    return {b: {**backend_info(b), "official_images": official_images(b), "sharp_square_max_error_px": square_edges(b)}
            for b in BACKENDS}


def accuracy(frames: int = 40) -> dict:
    cells = {
        "normal_6m_6in": {**BASE},
        "off20_6m_6in": {**BASE, "off_normal_deg": 20.0},
        "off30_6m_6in": {**BASE, "off_normal_deg": 30.0},
        "normal_9m_8in": {**BASE, "distance_m": 9.0, "tag_in": 8.0},
        "moving_0.535rad_s": {**BASE, "rate_rad_s": 0.535},
    }
    rng = np.random.default_rng(0)
    return {k: evaluate_cell(c, frames, rng) for k, c in cells.items()}


def main() -> int:
    t0 = time.perf_counter()
    res = {"speed": [speed(1280, 720), speed(640, 480)], "accuracy": accuracy(), "backends": backends(),
           "cpu": os.cpu_count(), "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
           "load_avg_1min": os.getloadavg()[0]}
    acc = res["accuracy"]
    hd = res["speed"][0]
    bars = {
        "planar_normal_6m_mean_deg<=0.2": max(acc["normal_6m_6in"]["planar_boom_mean_deg"],
                                              acc["normal_6m_6in"]["planar_stick_mean_deg"]),
        "detection_normal_6m>=0.98": acc["normal_6m_6in"]["detection_rate"],
        "pnp_off20_mean_deg<=0.5": acc["off20_6m_6in"]["pnp_mean_deg"],
        "pnp_off30_mean_deg<=0.5": acc["off30_6m_6in"]["pnp_mean_deg"],
        "detection_9m_8in>=0.98": acc["normal_9m_8in"]["detection_rate"],
        "fps_1280x720_end_to_end>=30 (roi tracking)": hd["planar_roi_fps"],
        "fps_1280x720_full_frame_end_to_end": hd["planar_fps"],
        "overhead_full_frame_vs_raw<=1.15": hd["planar_ratio_to_raw"],
        "official_images_max_coord_error_px<=0.1": res["backends"][DEFAULT_BACKEND]["official_images"][
            "max_coord_error_px"],
        "official_images_found_of_47": res["backends"][DEFAULT_BACKEND]["official_images"]["found"],
        "official_images_false_positives": res["backends"][DEFAULT_BACKEND]["official_images"]["false_positives"],
    }
    res["bars"] = bars
    res["seconds"] = time.perf_counter() - t0
    write_json_atomic(OUT, res)
    for s in res["speed"]:
        print(f"{s['resolution']}: raw detector {s['raw_detector_ms']:.1f} ms ({s['raw_detector_fps']:.1f} fps); "
              f"end to end planar {s['planar_ms']:.1f} ms (x{s['planar_ratio_to_raw']:.3f}), pnp {s['pnp_ms']:.1f} ms "
              f"(x{s['pnp_ratio_to_raw']:.3f}); with ROI tracking planar {s['planar_roi_fps']:.1f} fps "
              f"(x{s['planar_roi_ratio_to_raw']:.3f}), pnp {s['pnp_roi_fps']:.1f} fps; "
              f"with JSONL writing {s['planar_roi_jsonl_fps']:.1f} fps")
        print("  raw detector by backend (ms): " + ", ".join(
            f"{b} {v:.1f}" for b, v in s["raw_detector_ms_by_backend"].items()) + "; corner error vs exact (px): "
            + ", ".join(f"{b} mean {v['mean']:.3f} p95 {v['p95']:.3f}" for b, v in
                        s["corner_error_px_by_backend"].items()))
    for b, v in res["backends"].items():
        o = v["official_images"]
        print(f"{b} ({v['package']} {v['version']}, {v['libapriltag']}): official images {o['found']}/{o['expected']}"
              f" found, {o['false_positives']} false positives, worst coordinate {o['max_coord_error_px']:.4f} px,"
              f" {o['over_0.1px']} over 0.1 px; sharp square {v['sharp_square_max_error_px']}")
    for k, v in acc.items():
        print(f"{k}: detected {100 * v['detection_rate']:.1f} %, planar {v['planar_mean_deg']:.4f} deg, "
              f"pnp {v['pnp_mean_deg']:.4f} deg")
    for k, v in bars.items():
        print(f"bar {k}: {v:.4g}")
    print(f"wrote {OUT} in {res['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    OUT = bench_args(__doc__, OUT).out
    sys.exit(main())
