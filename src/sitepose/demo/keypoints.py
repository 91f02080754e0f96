"""Demo section: predicted skeletons on freshly rendered held-out images, 3D by the kinematic fit and the lifting
network against the truth, per-frame against sequence fits over a dig cycle, and the IMU trajectory comparison."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from sitepose.io.report import Section, metrics_table, save_figure, table_html

STUDY_3D_MM = 144.65   # the study's mean 3D error at 10 m (lab)


def demo_section(out_dir: Path, rng: np.random.Generator) -> Section:
    import cv2
    import matplotlib.pyplot as plt
    import torch

    from sitepose.core.camera import PinholeCamera
    from sitepose.core.transforms import RigidTransform
    from sitepose.io.machines import load_machine
    from sitepose.keypoints.dataset import load_coco
    from sitepose.keypoints.draw import draw_machines
    from sitepose.keypoints.lifting import NoiseModel, lift
    from sitepose.keypoints.modelfile import load_model
    from sitepose.keypoints.predict import Predictor
    from sitepose.studies.imu_compare import compare_trajectory
    from sitepose.synthetic.images import SynthOptions, write_dataset

    torch.set_num_threads(2)
    out_dir.mkdir(parents=True, exist_ok=True)
    seed = int(rng.integers(10_000, 1_000_000))  # held out: training used seeds 0-2
    data = out_dir / "keypoints_data"
    write_dataset(data / "site", 3, SynthOptions("site", distance_m=(10.0, 10.0), hard=()), seed, workers=1)
    write_dataset(data / "lab", 2, SynthOptions("lab", hard=()), seed + 1, workers=1)
    write_dataset(data / "multi", 1, SynthOptions("site", machines=(2, 2), hard=()), seed + 2, workers=1)
    records = load_coco(data / "site") + load_coco(data / "lab") + load_coco(data / "multi")
    model = load_model()
    predictor = Predictor(model)
    fig, axes = plt.subplots(2, 3, figsize=(12, 8))
    rows, err2d, err_fit, err_lift, times = [], [], [], [], []
    for ax, r in zip(axes.ravel(), records, strict=True):
        img = cv2.imread(str(r.path))
        cam = PinholeCamera.from_dict(r.camera)
        wfc = RigidTransform.from_matrix(r.world_from_camera, "world", "camera")
        t0 = time.perf_counter()
        preds = predictor.predict(img)
        times.append(time.perf_counter() - t0)
        truth = np.stack([a.keypoints[:, :2] for a in r.annotations]) if r.annotations else None
        ax.imshow(draw_machines(img, preds, truth)[..., ::-1])
        ax.set_title(f"{r.path.parent.parent.name}/{r.path.name}: {len(preds)} found, {len(r.annotations)} "
                     "in the image", fontsize=9)
        ax.axis("off")
        for a in r.annotations:
            if not preds:
                continue
            p = min(preds, key=lambda p: np.nanmean(np.linalg.norm(p.keypoints_px - a.keypoints[:, :2], axis=1)))
            lab = a.keypoints[:, 2] > 0
            e = np.linalg.norm(p.keypoints_px - a.keypoints[:, :2], axis=1)[lab]
            err2d.append(e.mean())
            g = load_machine(a.machine)
            from sitepose.keypoints.kinematic_fit import fit_excavator

            f = fit_excavator(p.keypoints_px, cam, wfc, g, p.confidence)
            ef = np.linalg.norm(f.keypoints_cam_m - a.keypoints_cam_m, axis=1).mean() * 1000 if f else np.nan
            el = np.nan
            if model.lifting is not None:
                el = np.linalg.norm(lift(model.lifting, p.keypoints_px, cam, g, wfc) - a.keypoints_cam_m,
                                    axis=1).mean() * 1000
            err_fit.append(ef)
            err_lift.append(el)
            rows.append({"image": f"{r.path.parent.parent.name}/{r.path.name}", "style": r.extra.get("style"),
                         "machine": a.machine,
                         "distance (m)": float(r.extra.get("camera_distance_m", np.nan)),
                         "2D error (px)": float(e.mean()), "3D fit (mm)": float(ef), "3D lifting (mm)": float(el)})
    fig.suptitle("predicted skeletons (colour) and truth (white) on held-out renders")
    save_figure(fig, out_dir / "keypoints_skeletons.png")
    seq = _sequence_figure(out_dir, data / "cycle", seed + 3, predictor)
    dist = _error_distribution(out_dir, data / "dist", seed + 4, predictor)
    noise = NoiseModel(**model.meta["noise_model"]) if model.meta.get("noise_model") else NoiseModel()
    comp = compare_trajectory(load_machine("kuka-kr120"), noise, lifting_net=model.lifting, repeats=2, rng=rng)
    save_figure(comp.figure(), out_dir / "keypoints_trajectory.png")
    comp.write_csv(out_dir / "keypoints_trajectory.csv")
    summ = comp.summary()
    body = ("<p>The shipped default stacked-hourglass model on images rendered now (not seen in training): a "
            "centre-heatmap detector finds each machine, the hourglass places its four keypoints, and a robust "
            "kinematic fit (camera pose and link lengths known) turns them into 3D; the lifting network (the "
            "study's method) is shown beside it.</p><img src='keypoints_skeletons.png'>" + table_html(rows, {
                "distance (m)": "{:.1f}", "2D error (px)": "{:.1f}", "3D fit (mm)": "{:.0f}",
                "3D lifting (mm)": "{:.0f}"})
            + "<p>The distribution of the 3D error (kinematic fit) over freshly rendered lab images at 10 m, the "
              "study's setting: a few gross errors (a hidden arm, a wrong keypoint) set the mean far above the "
              "median.</p><img src='keypoints_3d_distribution.png'>" + metrics_table(dist, {
                "lab10_machines": "machines (lab renders at 10 m)",
                "lab10_not_fitted": "machines not found or not fitted",
                "lab10_3d_median_mm": "3D error, median (mm)", "lab10_3d_mean_mm": "3D error, mean (mm)",
                "lab10_3d_p90_mm": "3D error, 90th percentile (mm)",
                "lab10_share_under_study_mean_pct": "machines within the study's mean of 145 mm (%)"})
            + "<p>The study's trajectory comparison (16 points, here 2 of the 10 repeats for time) on the KUKA lab "
              "arm: vision from the measured 2D error model, IMUs simulated with bias, noise, magnetic disturbance "
              "and dropouts.</p><img src='keypoints_trajectory.png'>" + metrics_table(summ, {
                "mean_tip_err_vision_fit_mm": "bucket tip error, vision with the kinematic fit, mean (mm)",
                "mean_tip_err_imu_mm": "bucket tip error, IMUs, mean (mm)",
                "mean_tip_err_vision_lifting_mm": "bucket tip error, vision with the lifting network, mean (mm)"})
            + "<p>A dig cycle seen by a fixed camera: 3D error of each frame's own fit against the sequence fit "
              "(one shared ground position for the standing machine, a running median over 5 frames; "
              "<code>predict --static-camera</code>).</p><img src='keypoints_sequence.png'>"
            + metrics_table(seq, {"sequence_per_frame_fit_mm": "3D error, each frame fitted alone, mean (mm)",
                                  "sequence_fit_mm": "3D error, the sequence fit, mean (mm)"}))
    metrics = {"mean_2d_err_px": float(np.mean(err2d)) if err2d else None,
               "mean_3d_fit_mm": float(np.nanmean(err_fit)) if err_fit else None,
               "mean_3d_lift_mm": float(np.nanmean(err_lift)) if err_lift else None,
               "seconds_per_image": float(np.mean(times)), **summ, **seq, **dist}
    return Section("Marker-less keypoints", body, metrics, ok=bool(err2d))


def _plain_log_axis(axis) -> None:
    """A log axis labelled 20, 50, 100, 200, ... (not 10^2)."""
    from matplotlib.ticker import FixedLocator, NullFormatter, ScalarFormatter

    axis.axes.set_xscale("log") if axis is axis.axes.xaxis else axis.axes.set_yscale("log")
    axis.set_major_locator(FixedLocator([10, 20, 50, 100, 200, 500, 1000, 2000, 5000]))
    axis.set_major_formatter(ScalarFormatter())
    axis.set_minor_formatter(NullFormatter())


def _error_distribution(out_dir: Path, folder: Path, seed: int, predictor, n: int = 24) -> dict:
    """3D error of the kinematic fit per machine on ``n`` fresh lab renders at 10 m: a histogram and its figures."""
    import cv2
    import matplotlib.pyplot as plt

    from sitepose.core.camera import PinholeCamera
    from sitepose.core.transforms import RigidTransform
    from sitepose.io.machines import load_machine
    from sitepose.keypoints.dataset import load_coco
    from sitepose.keypoints.kinematic_fit import fit_excavator
    from sitepose.synthetic.images import SynthOptions, write_dataset

    write_dataset(folder, n, SynthOptions("lab", distance_m=(10.0, 10.0), hard=()), seed, workers=1)
    errs, missed = [], 0
    for r in load_coco(folder):
        preds = predictor.predict(cv2.imread(str(r.path)))
        cam = PinholeCamera.from_dict(r.camera)
        wfc = RigidTransform.from_matrix(r.world_from_camera, "world", "camera")
        for a in r.annotations:
            if not preds:
                missed += 1
                continue
            p = min(preds, key=lambda p: np.nanmean(np.linalg.norm(p.keypoints_px - a.keypoints[:, :2], axis=1)))
            f = fit_excavator(p.keypoints_px, cam, wfc, load_machine(a.machine), p.confidence)
            if f is None:
                missed += 1
                continue
            errs.append(np.linalg.norm(f.keypoints_cam_m - a.keypoints_cam_m, axis=1).mean() * 1000)
    e = np.array(errs)
    fig, ax = plt.subplots(figsize=(8, 3.2))
    if len(e):
        ax.hist(e, bins=np.geomspace(max(e.min(), 5.0) * 0.9, e.max() * 1.1, 20), color="tab:blue", alpha=0.8)
        _plain_log_axis(ax.xaxis)
        for v, style, name in ((np.median(e), "-", "median"), (e.mean(), "--", "mean"),
                               (STUDY_3D_MM, ":", "study's mean")):
            ax.axvline(v, color="k", ls=style, lw=1.2, label=f"{name} {v:.0f} mm")
        ax.legend(fontsize=8, loc="upper left")
    ax.set_xlabel("3D error of the kinematic fit, mean over the 4 keypoints (mm, log scale)")
    ax.set_ylabel("machines")
    ax.set_title(f"{len(e)} machines on {n} lab renders at 10 m, 256 px (held out)", fontsize=10)
    save_figure(fig, out_dir / "keypoints_3d_distribution.png")
    if not len(e):
        return {"lab10_machines": 0}
    return {"lab10_machines": len(e), "lab10_not_fitted": missed, "lab10_3d_median_mm": float(np.median(e)),
            "lab10_3d_mean_mm": float(e.mean()), "lab10_3d_p90_mm": float(np.percentile(e, 90)),
            "lab10_share_under_study_mean_pct": float(100 * (e <= STUDY_3D_MM).mean())}


def _sequence_figure(out_dir: Path, folder: Path, seed: int, predictor) -> dict:
    """Per-frame against sequence fits on a freshly rendered 24-frame dig cycle (lab arm, fixed camera)."""
    import cv2
    import matplotlib.pyplot as plt

    from sitepose.core.camera import PinholeCamera
    from sitepose.core.transforms import RigidTransform
    from sitepose.io.machines import load_machine
    from sitepose.keypoints.dataset import load_coco
    from sitepose.keypoints.kinematic_fit import fit_excavator
    from sitepose.keypoints.sequence_fit import fit_static_sequence
    from sitepose.synthetic.images import SynthOptions, write_dataset

    write_dataset(folder, 24, SynthOptions("lab", sequence_frames=24), seed, workers=1)
    frames, pts, conf, truth = [], [], [], []
    for r in load_coco(folder):
        preds = predictor.predict(cv2.imread(str(r.path)))
        if not preds or not r.annotations:
            continue
        a = r.annotations[0]
        p = min(preds, key=lambda p: np.nanmean(np.linalg.norm(p.keypoints_px - a.keypoints[:, :2], axis=1)))
        frames.append(r.extra["frame"])
        pts.append(p.keypoints_px)
        conf.append(p.confidence)
        truth.append(a.keypoints_cam_m)
    if len(frames) < 3:
        return {}
    cam = PinholeCamera.from_dict(r.camera)
    wfc = RigidTransform.from_matrix(r.world_from_camera, "world", "camera")
    g = load_machine(r.annotations[0].machine)

    def err(f, t):
        return np.linalg.norm(f.keypoints_cam_m - t, axis=1).mean() * 1000 if f else np.nan

    single = [err(fit_excavator(p, cam, wfc, g, c), t) for p, c, t in zip(pts, conf, truth, strict=True)]
    joint = [err(f, t) for f, t in zip(fit_static_sequence(np.stack(pts), cam, wfc, g, np.stack(conf)), truth,
                                       strict=True)]
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(frames, single, "o-", label=f"per-frame fit (mean {np.nanmean(single):.0f} mm)")
    ax.plot(frames, joint, "s-", label=f"sequence fit (mean {np.nanmean(joint):.0f} mm)")
    ax.set_xlabel("frame of the dig cycle")
    ax.set_ylabel("3D error, mean over\nthe 4 keypoints (mm)")
    _plain_log_axis(ax.yaxis)
    ax.legend()
    ax.set_title("one dig cycle, fixed camera 10 m away")
    save_figure(fig, out_dir / "keypoints_sequence.png")
    return {"sequence_per_frame_fit_mm": float(np.nanmean(single)), "sequence_fit_mm": float(np.nanmean(joint))}
