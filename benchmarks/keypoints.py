"""Benchmark of the marker-less keypoint stage: speed (compact vs paper config, torch vs onnxruntime, batch 1 and
16), the full 2D+3D pipeline rate (torch and onnxruntime), the kinematic fit's time (analytic Jacobian against
SciPy's finite differences), accuracy on freshly rendered held-out images (small sets, for time; the
full 500-image evaluations are in benchmarks/results/keypoints_eval_*.json, made by `sitepose keypoints evaluate`),
and the kinematic fit's noise floor (true keypoints plus Gaussian noise).

Run: OMP_NUM_THREADS=2 .venv/bin/python benchmarks/keypoints.py   (writes benchmarks/results/keypoints.json)
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from _cli import bench_args
from sitepose.io.results import write_json_atomic
from sitepose.keypoints.evaluate import evaluate
from sitepose.keypoints.hourglass import StackedHourglass, get_config
from sitepose.keypoints.modelfile import load_model
from sitepose.keypoints.predict import Predictor

OUT = Path(__file__).parent / "results" / "keypoints.json"

THREADS = int(os.environ.get("OMP_NUM_THREADS", "2"))
N_EVAL = int(os.environ.get("KEYPOINTS_BENCH_N", "30"))


def _rate(fn, batch: int, min_s: float = 1.5, max_reps: int = 20) -> float:
    fn()
    t0, reps = time.perf_counter(), 0
    while reps < max_reps and (time.perf_counter() - t0 < min_s or reps < 2):
        fn()
        reps += 1
    return batch * reps / (time.perf_counter() - t0)


def speed(model) -> dict:
    import onnxruntime as ort

    from sitepose.keypoints.export import export_onnx
    from sitepose.keypoints.modelfile import KeypointModel

    out = {}
    default = f"{model.keypoints.config.name} (default)"
    nets = {default: model.keypoints}
    if model.keypoints.config.name != "compact":
        nets["compact"] = load_model("compact").keypoints
    nets["paper (untrained)"] = StackedHourglass(get_config("paper")).eval()
    with tempfile.TemporaryDirectory() as tmp:
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = THREADS
        sessions = {}
        for name, net in nets.items():
            if "paper" not in name:
                path = export_onnx(KeypointModel(net), Path(tmp) / name.split()[0])["keypoints"]
                sessions[name] = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        for batch in (1, 16):
            for name, net in nets.items():
                s = net.config.input_px
                x = torch.rand(batch, 3, s, s)
                with torch.no_grad():
                    r = _rate(lambda net=net, x=x: net(x), batch, max_reps=3 if "paper" in name and batch == 16
                              else 20)
                out[f"{name} torch batch {batch} (images/s)"] = r
                if name in sessions:
                    xn = np.random.default_rng(0).random((batch, 3, s, s), dtype=np.float32)
                    out[f"{name} onnxruntime batch {batch} (images/s)"] = _rate(
                        lambda xn=xn, sess=sessions[name]: sess.run(None, {"input": xn}), batch)
    for name in nets:
        if "paper" not in name:
            out[f"{name} / paper speed ratio, batch 1"] = (out[f"{name} torch batch 1 (images/s)"]
                                                          / out["paper (untrained) torch batch 1 (images/s)"])
    out["onnxruntime / torch ratio, batch 1 (default)"] = (out[f"{default} onnxruntime batch 1 (images/s)"]
                                                           / out[f"{default} torch batch 1 (images/s)"])
    return out


def accuracy(model, tmp: Path) -> dict:
    from sitepose.keypoints.dataset import load_coco
    from sitepose.synthetic.images import SynthOptions, write_dataset

    sets = {"lab": SynthOptions("lab"), "site_10m": SynthOptions("site", distance_m=(10.0, 10.0)),
            "site_5_40m": SynthOptions("site"), "two_machines": SynthOptions("site", machines=(2, 2))}
    out = {}
    for i, (name, opts) in enumerate(sets.items()):
        write_dataset(tmp / name, N_EVAL, opts, seed=5000 + i, workers=1)
        res = evaluate(load_coco(tmp / name), Predictor(model))
        out[name] = res.to_dict()
    return out


def fit_noise_floor(tmp: Path, sigmas_px=(0.5, 1.0, 2.0)) -> dict:
    """3D error of the kinematic fit on the true keypoints (all four, also the hidden ones) plus Gaussian noise of
    ``sigma`` px per axis: what a keypoint detector of that precision could reach at this image size."""
    import json

    from sitepose.core.camera import PinholeCamera
    from sitepose.core.transforms import RigidTransform
    from sitepose.io.machines import load_machine
    from sitepose.keypoints.kinematic_fit import fit_excavator

    out = {}
    for name in ("lab", "site_10m"):
        data = json.loads((tmp / name / "annotations.json").read_text())
        images = {im["id"]: im for im in data["images"]}
        res = {}
        for sigma in sigmas_px:
            rng = np.random.default_rng(0)
            errs = []
            for a in data["annotations"]:
                if any(p is None for p in a["keypoints_px_all"]):
                    continue  # a keypoint behind the camera
                im = images[a["image_id"]]
                cam = PinholeCamera.from_dict(im["camera"])
                wfc = RigidTransform.from_matrix(np.asarray(im["world_from_camera"]), "world", "camera")
                uv = np.asarray(a["keypoints_px_all"]) + rng.normal(0, sigma, (4, 2))
                f = fit_excavator(uv, cam, wfc, load_machine(a["machine"]))
                if f.success:
                    errs.append(np.linalg.norm(f.keypoints_cam_m - np.asarray(a["keypoints_cam_m"]), axis=1).mean())
            e = np.array(errs) * 1000
            res[f"sigma {sigma} px"] = {"mean_mm": float(e.mean()), "median_mm": float(np.median(e)),
                                        "machines": len(e)}
        out[name] = res
    return out


def fit_speed(tmp: Path, sigma_px: float = 1.0) -> dict:
    """Time per kinematic fit with the analytic Jacobian against SciPy's finite differences (the library
    baseline), on the same noisy true keypoints, and the largest difference between their 3D joints."""
    import json

    from sitepose.core.camera import PinholeCamera
    from sitepose.core.transforms import RigidTransform
    from sitepose.io.machines import load_machine
    from sitepose.keypoints.kinematic_fit import fit_excavator

    cases = []
    rng = np.random.default_rng(1)
    for name in ("lab", "site_10m"):
        data = json.loads((tmp / name / "annotations.json").read_text())
        images = {im["id"]: im for im in data["images"]}
        for a in data["annotations"]:
            if any(p is None for p in a["keypoints_px_all"]):
                continue
            im = images[a["image_id"]]
            cases.append((np.asarray(a["keypoints_px_all"]) + rng.normal(0, sigma_px, (4, 2)),
                          PinholeCamera.from_dict(im["camera"]),
                          RigidTransform.from_matrix(np.asarray(im["world_from_camera"]), "world", "camera"),
                          load_machine(a["machine"])))
    out, joints = {}, {}
    for jac in ("analytic", "2-point"):
        t0 = time.perf_counter()
        joints[jac] = [fit_excavator(uv, cam, wfc, g, jac=jac).keypoints_world_m for uv, cam, wfc, g in cases]
        out[f"{jac} Jacobian ms per fit"] = (time.perf_counter() - t0) / len(cases) * 1000
    out["speed ratio analytic / finite differences"] = out["2-point Jacobian ms per fit"] / out[
        "analytic Jacobian ms per fit"]
    diff = [np.abs(a - b).max() for a, b in zip(joints["analytic"], joints["2-point"], strict=True)]
    out["median / max 3D difference mm"] = [float(np.median(diff) * 1000), float(np.max(diff) * 1000)]
    out["fits"] = len(cases)
    return out


def pipeline_rate(model, tmp: Path, det_threshold: float | None = None, backend: str = "onnxruntime",
                  rotations_deg: tuple[float, ...] | None = None) -> dict:
    import cv2

    from sitepose.core.camera import PinholeCamera
    from sitepose.core.transforms import RigidTransform
    from sitepose.io.machines import load_machine
    from sitepose.keypoints.dataset import load_coco

    recs = load_coco(tmp / "site_10m")[:10]
    pred = Predictor(model, det_threshold=det_threshold, backend=backend, rotations_deg=rotations_deg)
    items = []
    for r in recs:
        items.append((cv2.imread(str(r.path)), PinholeCamera.from_dict(r.camera),
                      RigidTransform.from_matrix(r.world_from_camera, "world", "camera"),
                      load_machine(r.annotations[0].machine)))
    pred.predict(*items[0], fit=True)  # warm-up: the first call pays for allocation
    reps = 3
    t0 = time.perf_counter()
    for _ in range(reps):
        for img, cam, wfc, g in items:
            pred.predict(img, cam, wfc, g, fit=True)
    full = reps * len(items) / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _ in range(reps):
        for img, *_ in items:
            pred.predict(img)
    two_d = reps * len(items) / (time.perf_counter() - t0)
    return {"2D (detector + keypoints) Hz": two_d, "2D + 3D kinematic fit Hz": full}


def main() -> int:
    torch.set_num_threads(THREADS)
    model = load_model()
    results = {"threads": THREADS, "n_eval_images_per_set": N_EVAL, "cpu_count": os.cpu_count(),
               "note": "timings on a shared 2-core machine are pessimistic"}
    results["speed"] = speed(model)
    with tempfile.TemporaryDirectory() as tmp:
        results["accuracy"] = accuracy(model, Path(tmp))
        results["fit_noise_floor"] = fit_noise_floor(Path(tmp))
        results["fit_speed"] = fit_speed(Path(tmp))
        name = model.keypoints.config.name
        t = Path(tmp)
        results["pipeline"] = {
            f"{name} (default: onnxruntime)": pipeline_rate(model, t),
            f"{name}, torch": pipeline_rate(model, t, backend="torch"),
            f"{name}, onnxruntime, --det-threshold 0.3": pipeline_rate(model, t, 0.3),
            f"{name}, onnxruntime, --rotations=-12,12": pipeline_rate(model, t, rotations_deg=(-12.0, 12.0)),
            f"{name}, torch, --rotations=-12,12": pipeline_rate(model, t, backend="torch",
                                                               rotations_deg=(-12.0, 12.0))}
        if name != "compact":
            compact = load_model("compact")
            results["pipeline"]["compact, onnxruntime"] = pipeline_rate(compact, t)
            results["pipeline"]["compact, torch"] = pipeline_rate(compact, t, backend="torch")
    for k, v in results["speed"].items():
        print(f"{k}: {v:.2f}")
    for name, res in results["accuracy"].items():
        s = res["summary"]
        print(f"{name}: err {s['mean_err_px']} px ({s['mean_err_pct_diag']} % diag), PCK@0.1 {s['pck@0.1']:.3f}, "
              f"found {s['found_rate']:.2f}, 3D fit {s['mean_err3d_fit_mm']} mm, lifting {s['mean_err3d_lift_mm']} mm")
    for name, res in results["fit_noise_floor"].items():
        for k, v in res.items():
            print(f"fit on true keypoints + noise, {name}, {k}: mean {v['mean_mm']:.0f} mm, "
                  f"median {v['median_mm']:.0f} mm")
    for k, v in results["fit_speed"].items():
        print(f"kinematic fit, {k}: {v}")
    for name, rates in results["pipeline"].items():
        for k, v in rates.items():
            print(f"{name} pipeline {k}: {v:.2f}")
    path = OUT
    write_json_atomic(path, results)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    OUT = bench_args(__doc__, OUT).out
    sys.exit(main())
