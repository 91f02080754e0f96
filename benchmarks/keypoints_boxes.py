"""The keypoint stage on images from a second, independent generator (tests/boxes_camera.py): excavators of random
geometry and layout (1.5-40 t, bucket or gripper; tests/lidar_boxes_scene.py's box machines), ray-cast per pixel
with other shapes, colours, lighting and camera placement than the renderer the networks were trained on.

Per set and shipped model: machines found, 2D error (% of the image diagonal), PCK@0.1 of the box's longer side over
all four keypoints and over the seen ones, machines with every keypoint within PCK 0.1, and 3D by the kinematic fit
given the true camera and the machine's true link lengths (camera-frame error per keypoint, mean and median per
machine, share of keypoints off by more than 500 mm); and the fit's 3D error from the exact keypoints plus Gaussian
noise of 0.5-5 px (what 2D error a 3D figure needs at this resolution). Sets: ``side`` (60-120 deg off the arm's
heading, as the study's camera), ``any`` (0-180 deg: front and rear views too), both from a camera 1.5-3 m up, and
``pole`` (side views from 6-10 m up); 256 x 256 px, 8-16 m away. Writes benchmarks/results/keypoints_boxes.json and
an overlay sheet beside it (keypoints_boxes.jpg: truth green, prediction red, the side set's first 12 images). Run
with OMP_NUM_THREADS=1.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from _cli import bench_args
from sitepose.io.results import write_bytes_atomic, write_json_atomic
from sitepose.keypoints.evaluate import match_machines
from sitepose.keypoints.modelfile import load_model
from sitepose.keypoints.predict import Predictor

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from boxes_camera import build_image, truth_inputs

OUT = Path(__file__).parent / "results" / "keypoints_boxes.json"
SETS = {"side": {"azimuth_deg": (60.0, 120.0)}, "any": {"azimuth_deg": (0.0, 180.0)},
        "pole": {"azimuth_deg": (60.0, 120.0), "height_m": (6.0, 10.0)}}
SIZE_PX = 256
GROSS_MM = 500.0


def run_set(predictor: Predictor, n: int, opts: dict, first_seed: int = 0) -> tuple[dict, list]:
    rows, shown = [], []
    for seed in range(first_seed, first_seed + n):
        img, t = build_image(seed, SIZE_PX, **opts)
        cam, wfc, geom = truth_inputs(t, SIZE_PX)
        out = predictor.predict(img, cam, wfc, geom)
        side = float(max(t["box_px"][2:]))
        pairs = match_machines(np.array([p.keypoints_px for p in out]).reshape(-1, 4, 2), t["keypoints_px"][None],
                               np.ones((1, 4)), np.array([side]))
        p = out[pairs[0][0]] if pairs else None
        if len(shown) < 12:
            shown.append((img, t["keypoints_px"], None if p is None else p.keypoints_px))
        if p is None:
            rows.append({"seed": seed, "found": False})
            continue
        e = np.linalg.norm(p.keypoints_px - t["keypoints_px"], axis=1)
        row = {"seed": seed, "found": True, "mass_t": t["mass_t"], "tool": t["tool"], "err_frac": e / side,
               "err_pct_diag": e / np.hypot(SIZE_PX, SIZE_PX) * 100, "visible": t["visible"]}
        if p.joints_m is not None:
            row["err3d_mm"] = np.linalg.norm(p.joints_m - t["keypoints_cam_m"], axis=1) * 1000
        rows.append(row)
    found = [r for r in rows if r["found"]]
    frac = np.concatenate([r["err_frac"] for r in found])
    seen = np.concatenate([r["visible"] for r in found])
    e3 = [r["err3d_mm"] for r in found if "err3d_mm" in r]
    e3a = np.concatenate(e3) if e3 else np.zeros(0)
    res = {"images": n, "found": len(found),
           "err_pct_diag_mean": float(np.mean(np.concatenate([r["err_pct_diag"] for r in found]))),
           "err_pct_diag_median": float(np.median(np.concatenate([r["err_pct_diag"] for r in found]))),
           "pck0.1": float(np.mean(frac < 0.1)), "pck0.1_seen": float(np.mean(frac[seen] < 0.1)),
           "pck0.1_per_keypoint": [float(v) for v in np.mean(np.stack([r["err_frac"] for r in found]) < 0.1, 0)],
           "machines_all_within_pck0.1": float(np.mean([(r["err_frac"] < 0.1).all() for r in found])),
           "fitted_3d": len(e3),
           "err3d_mm_mean": float(e3a.mean()) if e3 else None,
           "err3d_mm_median_per_machine": float(np.median([x.mean() for x in e3])) if e3 else None,
           "gross_3d_share": float(np.mean(e3a > GROSS_MM)) if e3 else None,
           "err3d_mm_mean_per_keypoint": [float(v) for v in np.mean(np.stack(e3), 0)] if e3 else None,
           "err3d_mm_per_machine": [round(float(x.mean())) for x in e3]}
    return res, shown


def noise_sensitivity(n: int, sigmas_px=(0.5, 1.0, 2.0, 3.0, 5.0), seed: int = 0) -> dict:
    """The fit's 3D error per machine (mean of its keypoints, mm) from the exact keypoints plus Gaussian noise of
    each sigma (px, per coordinate), true camera and lengths, the side set's images: what 2D error a 3D figure
    needs at this resolution and distance."""
    from sitepose.keypoints.kinematic_fit import fit_excavator

    rng = np.random.default_rng(seed)
    truths = [build_image(s, SIZE_PX, **SETS["side"])[1] for s in range(n)]
    out = {}
    for sigma in sigmas_px:
        per = []
        for t in truths:
            cam, wfc, geom = truth_inputs(t, SIZE_PX)
            f = fit_excavator(t["keypoints_px"] + rng.normal(0.0, sigma, (4, 2)), cam, wfc, geom, np.ones(4))
            per.append(np.linalg.norm(f.keypoints_cam_m - t["keypoints_cam_m"], axis=1).mean() * 1000
                       if f.success else np.inf)
        out[f"{sigma}"] = {"median_mm": float(np.median(per)), "mean_mm": float(np.mean(per)),
                           "p90_mm": float(np.percentile(per, 90)), "failed": int(np.isinf(per).sum())}
    return out


def sheet(shown: list) -> bytes:
    import cv2

    tiles = []
    for img, truth, pred in shown:
        im = img.copy()
        for pts, colour in ((truth, (0, 200, 0)), (pred, (0, 0, 255))):
            if pts is not None:
                cv2.polylines(im, [np.round(pts).astype(np.int32)], False, colour, 1, cv2.LINE_AA)
                for x, y in pts:
                    cv2.circle(im, (round(x), round(y)), 3, colour, -1, cv2.LINE_AA)
        tiles.append(im)
    rows = [np.hstack(tiles[i:i + 6]) for i in range(0, len(tiles), 6)]
    ok, buf = cv2.imencode(".jpg", np.vstack(rows), [cv2.IMWRITE_JPEG_QUALITY, 85])
    if not ok:
        raise RuntimeError("the overlay sheet could not be encoded")
    return buf.tobytes()


def main(out: Path, n: int) -> None:
    t0 = time.perf_counter()
    res: dict = {"generator": "tests/boxes_camera.py (box machines of tests/lidar_boxes_scene.py, ray-cast)",
                 "size_px": SIZE_PX, "distance_m": [8.0, 16.0]}
    first_sheet = None
    for model in ("wide", "compact", "randomised"):
        predictor = Predictor(load_model(model))
        for name, opts in SETS.items():
            r, shown = run_set(predictor, n, {**opts})
            res[f"{model}_{name}"] = r
            first_sheet = first_sheet or shown
            print(model, name, {k: v for k, v in r.items() if not isinstance(v, list)}, flush=True)
    res["exact_2d_plus_noise_px"] = noise_sensitivity(n)
    print("noise", res["exact_2d_plus_noise_px"])
    res["seconds"] = time.perf_counter() - t0
    write_json_atomic(out, res)
    write_bytes_atomic(out.with_suffix(".jpg"), sheet(first_sheet))
    print(f"{res['seconds']:.0f} s -> {out}")


if __name__ == "__main__":
    a = bench_args(__doc__, OUT, ("images", int, 60, "images per set"))
    main(a.out, a.images)
