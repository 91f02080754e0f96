"""People found in real photographs (tests/data/ergo/photos, 23 photos, 58 people listed by eye): the default
backend (HOG, BlazePose's detector on windows and padded views, CenterNet's person boxes, every candidate checked by
the landmark model) against the same backend without CenterNet, in the same run. A listed person is found when a
found person's box centre lies in its box (one found person each, the smallest listed box first); a found person on
no listed box is "real, not listed" when it lies in a region of real people left off the list (too small, blurred,
behind others), else "unlisted" (looked at by eye); both lists are in tests/data/ergo/photos/people.json. Each photo
is also seen as a video of a still scene (10 repeated frames): do the tracks hold the people found (with and without
``follow``)? Writes
benchmarks/results/ergonomics_photos.json and an overlay sheet beside it (ergonomics_photos.jpg: listed people
found green, missed red, others yellow). Run with OMP_NUM_THREADS=1.

The COCO photos are not unseen by CenterNet (trained on COCO 2017's training split, which holds most of val2014);
bus.jpg, zidane.jpg and grace_hopper.jpg are not COCO images.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from _cli import bench_args
from sitepose.io.results import write_bytes_atomic, write_text_atomic

PHOTOS = Path(__file__).resolve().parents[1] / "tests" / "data" / "ergo" / "photos"
OUT = Path(__file__).parent / "results" / "ergonomics_photos.json"
# The listed people and the regions of real people left off the list (tests/data/ergo/photos/people.json).
_LIST = json.loads((PHOTOS / "people.json").read_text())
PEOPLE = {k: [tuple(b) for b in v] for k, v in _LIST["people"].items()}
ALSO_REAL = {k: [tuple(b) for b in v] for k, v in _LIST["also_real"].items()}


def _inside(box, ref) -> bool:
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    return ref[0] <= cx <= ref[2] and ref[1] <= cy <= ref[3]


def count(found: list, refs: list, also: list) -> tuple[list, list, list]:
    """(listed boxes found, listed boxes missed, found boxes on no listed person, each "real" or "unlisted")."""
    free, hit, missed = list(range(len(found))), [], []
    for r in sorted(refs, key=lambda r: (r[2] - r[0]) * (r[3] - r[1])):
        k = next((k for k in free if _inside(found[k], r)), None)
        if k is None:
            missed.append(r)
        else:
            free.remove(k)
            hit.append(r)
    others = [(found[k], "real" if any(_inside(found[k], a) for a in also) else "unlisted") for k in free]
    return hit, missed, others


def run(variant: dict, images: dict) -> dict:
    from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend

    rows, times = {}, []
    for name, img in images.items():
        backend = MediaPipeBackend(**variant)
        t = time.perf_counter()
        people = backend(img)
        times.append(time.perf_counter() - t)
        backend.close()
        hit, missed, others = count([p.box_px for p in people], PEOPLE[name], ALSO_REAL.get(name, []))
        rows[name] = {"found": [list(map(int, r)) for r in hit], "missed": [list(map(int, r)) for r in missed],
                      "others": [{"box_px": [round(v) for v in b], "kind": k} for b, k in others]}
    n = sum(len(v) for v in PEOPLE.values())
    found = sum(len(r["found"]) for r in rows.values())
    others = [o["kind"] for r in rows.values() for o in r["others"]]
    return {"found": found, "people": n, "recall": found / n, "real_not_listed": others.count("real"),
            "unlisted": others.count("unlisted"), "frame_s_median": float(np.median(times)),
            "frame_s_max": float(max(times)), "photos": rows}


def still(variant: dict, images: dict, frames: int = 10) -> dict:
    """Each photo seen as a video of a still scene (``frames`` repeated frames, one backend): listed people found and
    unlisted finds on each frame, summed over the photos."""
    from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend

    found, unlisted, rows = np.zeros(frames, int), np.zeros(frames, int), {}
    for name, img in images.items():
        backend = MediaPipeBackend(**variant)
        row = []
        for k in range(frames):
            hit, _, others = count([p.box_px for p in backend(img)], PEOPLE[name], ALSO_REAL.get(name, []))
            found[k] += len(hit)
            unlisted[k] += sum(kind == "unlisted" for _, kind in others)
            row.append(len(hit))
        backend.close()
        rows[name] = row
    return {"frames": frames, "found_per_frame": found.tolist(), "unlisted_per_frame": unlisted.tolist(),
            "found_per_photo": rows}


def sheet(images: dict, rows: dict) -> bytes:
    """The photos side by side (each 256 px wide), listed people found green, missed red, other finds yellow."""
    import cv2

    tiles = []
    for name, img in images.items():
        im = img.copy()
        r = rows[name]
        for boxes, colour in ((r["found"], (0, 200, 0)), (r["missed"], (0, 0, 255)),
                              ([o["box_px"] for o in r["others"]], (0, 220, 255))):
            for b in boxes:
                cv2.rectangle(im, (int(b[0]), int(b[1])), (int(b[2]), int(b[3])), colour, 3)
        s = 256 / im.shape[1]
        tiles.append(cv2.resize(im, (256, round(im.shape[0] * s))))
    cols = 6
    rows_px = [max(t.shape[0] for t in tiles[i:i + cols]) for i in range(0, len(tiles), cols)]
    canvas = np.full((sum(rows_px), 256 * cols, 3), 255, np.uint8)
    for i, t in enumerate(tiles):
        y, x = sum(rows_px[:i // cols]), (i % cols) * 256
        canvas[y:y + t.shape[0], x:x + 256] = t
    ok, buf = cv2.imencode(".jpg", canvas, [cv2.IMWRITE_JPEG_QUALITY, 75])
    if not ok:
        raise RuntimeError("the overlay sheet could not be encoded")
    return buf.tobytes()


def main(out: Path) -> None:
    import cv2

    t0 = time.perf_counter()
    images = {name: cv2.imread(str(PHOTOS / name)) for name in sorted(PEOPLE)}
    res = {"default": run({}, images), "without_centernet": run({"discover_net": False}, images)}
    for k, v in res.items():
        print(k, {kk: vv for kk, vv in v.items() if kk != "photos"})
    res["still_video"] = {"default": still({}, images), "without_follow": still({"follow": False}, images)}
    for k, v in res["still_video"].items():
        print("still video,", k, "listed people found per frame:", v["found_per_frame"], "unlisted:",
              v["unlisted_per_frame"])
    res["seconds"] = time.perf_counter() - t0
    res["machine"] = f"{os.cpu_count()} CPUs, shared with other jobs while measured"
    write_text_atomic(out, json.dumps(res, indent=1) + "\n")
    write_bytes_atomic(out.with_suffix(".jpg"), sheet(images, res["default"]["photos"]))
    print(f"{res['seconds']:.0f} s -> {out}")


if __name__ == "__main__":
    main(bench_args(__doc__, OUT).out)
