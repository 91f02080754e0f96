"""Person-detector recall on rendered workers: HOG (OpenCV's people SVM) against BlazePose's detector
(``BlazePosePeopleDetector``, ships in the mediapipe wheel), CenterNet's raw person boxes (``CenterNetPeopleDetector``,
ships in the package), the default backend's discovery (BlazePose's detections and CenterNet's boxes, each checked by
the landmark model) and its chain (HOG, then discovery on what HOG missed), for bent, crouched, kneeling and sitting
postures, the same with the lower body hidden behind a panel, and scenes of three workers. Writes
benchmarks/results/ergonomics_detector.json. Run with OMP_NUM_THREADS=1.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from _cli import bench_args
from sitepose.core.transforms import look_at
from sitepose.ergonomics.backends.centernet import CenterNetPeopleDetector
from sitepose.ergonomics.backends.detect import HogPeopleDetector, iou, overlap
from sitepose.ergonomics.backends.mediapipe import BlazePosePeopleDetector, MediaPipeBackend
from sitepose.synthetic.workers import activity_motion, pose_skeleton, render_worker_frames

OUT = Path(__file__).parent / "results" / "ergonomics_detector.json"
POSTURES = ("drilling_bent_over", "squatting", "kneeling", "sitting_bent", "nailing_one_knee", "tying_rebar",
            "shoveling", "lifting_both_hands", "installing_windows")  # the last is upright, a control
W, H, F = 640, 480, 550.0


def truth_boxes(joints, eye, target) -> list[tuple]:
    """Boxes of the projected joints (the renderer's camera), padded by 12 % for the dressed body."""
    cam = look_at(eye, target).as_matrix()
    out = []
    for j in joints:
        p = (np.linalg.inv(cam) @ np.c_[j, np.ones(len(j))].T)[:3].T
        u, v = F * p[:, 0] / p[:, 2] + W / 2, F * p[:, 1] / p[:, 2] + H / 2
        x0, y0, x1, y1 = u.min(), v.min(), u.max(), v.max()
        px, py = 0.12 * (x1 - x0) + 6, 0.12 * (y1 - y0) + 6
        out.append((max(x0 - px, 0), max(y0 - py, 0), min(x1 + px, W - 1), min(y1 + py, H - 1)))
    return out


def scenes():
    """(kind, posture, image, truth boxes)."""
    rng = np.random.default_rng(0)
    for name in POSTURES:
        for yaw in (150.0,):
            for dist in (5.0,):
                m = activity_motion(name, 1, rng=rng)
                m.params["yaw_deg"][:] = yaw
                j = pose_skeleton(m.params)
                eye, target = (dist, 0.6, 1.3), (0.0, 0.0, 0.7)
                (img,) = render_worker_frames(j, eye_m=eye, target_m=target)
                (box,) = truth_boxes(j, eye, target)
                yield "single", name, img, [box]
                occ = img.copy()
                x0, y0, x1, y1 = (int(v) for v in box)
                occ[int(y0 + 0.55 * (y1 - y0)):y1 + 1, max(x0 - 20, 0):x1 + 21] = (90, 95, 100)  # a panel
                yield "occluded", name, occ, [box]
    for k in range(3):
        names = rng.choice(POSTURES, 3, replace=False)
        js = []
        for p, name in enumerate(names):
            m = activity_motion(str(name), 1, rng=rng)
            m.params["yaw_deg"][:] = rng.uniform(120, 260)
            js.append(pose_skeleton(m.params, root_xy_m=(rng.uniform(-0.8, 0.8), -1.6 + 1.6 * p)))
        eye, target = (6.5, 0.3 * k, 1.5), (0.0, 0.0, 0.7)
        j = np.concatenate(js)  # (3, 18, 3): three people in one frame
        (img,) = render_worker_frames(j[None], eye_m=eye, target_m=target)
        yield "multi", "+".join(names), img, truth_boxes(j, eye, target)


def _match(b, t) -> bool:
    """A box finds a person when it lies mostly on the person (intersection over the smaller box >= 0.6, its centre
    inside the person's box) and is not a box around a crowd (at most twice the person's area). A box on part of the
    person counts: the backend's tracking grows it to the whole body from the landmarks."""
    cx, cy = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2
    area = (b[2] - b[0]) * (b[3] - b[1])
    return (overlap(b, t) >= 0.6 and t[0] <= cx <= t[2] and t[1] <= cy <= t[3]
            and area <= 2 * (t[2] - t[0]) * (t[3] - t[1]))


def recall(found, truth) -> int:
    free = list(found)
    hits = 0
    for t in truth:
        best = max(free, key=lambda b: iou(b, t), default=None)
        if best is not None and _match(best, t):
            free.remove(best)
            hits += 1
    return hits


def main() -> None:
    t0 = time.perf_counter()
    hog, blaze, net = HogPeopleDetector(), BlazePosePeopleDetector(), CenterNetPeopleDetector()
    disc = MediaPipeBackend(max_people=6, detect_widths_px=(), discover=False)  # discovery with CenterNet
    names = ("hog", "blazepose", "centernet", "discovery", "chain")
    rows = []
    times: dict[str, list] = {"hog": [], "blazepose": [], "centernet": [], "discovery": []}
    for kind, name, img, truth in scenes():
        found = {}
        for key, fn in (("hog", hog), ("blazepose", blaze), ("centernet", net.boxes), ("discovery", disc.find_people)):
            t = time.perf_counter()
            found[key] = fn(img)
            times[key].append(time.perf_counter() - t)
        # the backend's chain: HOG boxes, then discovery's people that are not HOG's
        found["chain"] = found["hog"] + disc.find_people(img, found["hog"])
        hits = {k: recall(v, truth) for k, v in found.items()}
        rows.append({"kind": kind, "posture": name, "people": len(truth), **hits,
                     **{f"false_{k}": len(found[k]) - hits[k] for k in names},
                     "truth_px": [[round(v) for v in t] for t in truth],
                     **{f"{k}_px": [[round(v) for v in x] for x in found[k]] for k in names}})
        print({k: v for k, v in rows[-1].items() if not k.endswith('_px')})
    disc.close()
    blaze.close()
    res: dict = {"groups": {}}
    for kind in ("single", "occluded", "multi"):
        r = [x for x in rows if x["kind"] == kind]
        n = sum(x["people"] for x in r)
        res["groups"][kind] = {"people": n, **{f"recall_{d}": sum(x[d] for x in r) / n for d in names},
                               **{f"false_boxes_{d}": sum(x[f"false_{d}"] for x in r) for d in names}}
    for name in POSTURES:
        r = [x for x in rows if x["posture"] == name]
        res["groups"][name] = {f"recall_{d}": sum(x[d] for x in r) / sum(x["people"] for x in r) for d in names}
    res["ms_per_image"] = {k: 1000 * float(np.median(v)) for k, v in times.items()}
    res["rows"] = rows
    res["note"] = ("640x480 rendered capsule workers (pyrender), 5 m, heading 150 deg; occluded = a panel over "
                   "the lower 45 % of the body; multi = three workers in different postures; a person is found by a "
                   "box lying mostly on the box of its projected joints (padded 12 %): intersection over the smaller "
                   "box >= 0.6, centre inside, area at most twice the person's")
    res["seconds"] = time.perf_counter() - t0
    res["machine"] = f"{os.cpu_count()} CPUs, shared with other jobs while measured"
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps(res["groups"], indent=1), f"{res['seconds']:.0f} s -> {OUT}")


if __name__ == "__main__":
    OUT = bench_args(__doc__, OUT).out
    main()
