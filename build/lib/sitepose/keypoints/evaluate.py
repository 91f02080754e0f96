"""Evaluation on COCO-keypoints data with exact truth: the study's tables in its own form and standard metrics.

Per keypoint: mean Euclidean error in px, in % of the image diagonal and in mm at the keypoint's depth (px times
depth over focal length, the study's conversion); component (link) length error % in the image and in 3D; PCK at
0.05 and 0.1 of the box's longer side; COCO OKS AP through pycocotools, for all, visible and occluded keypoints;
3D error per keypoint (camera frame, mm) of the kinematic fit and of the lifting network, by camera distance, and
root-relative (the study's measure); machines found in multi-machine images; false detections (reported machines
that match none) per image, the whole story on images of empty sites; time per image. Medians stand beside the
means (the errors are heavy-tailed): of all labelled keypoints in px, and in 3D of each machine's mean over its
four joints.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from sitepose.core.camera import PinholeCamera
from sitepose.core.kinematics import KEYPOINT_NAMES
from sitepose.core.transforms import RigidTransform
from sitepose.errors import InputError
from sitepose.io.machines import load_machine
from sitepose.keypoints.dataset import ImageRecord
from sitepose.keypoints.lifting import NoiseModel
from sitepose.keypoints.predict import Predictor

__all__ = ["OKS_SIGMAS", "EvalResult", "coco_oks_ap", "evaluate", "match_machines", "measured_noise_model"]

OKS_SIGMAS = np.array([0.079, 0.079, 0.079, 0.079])  # COCO's value for wrists/ankles-like point joints
LINKS = (("boom", 0, 1), ("stick", 1, 2), ("bucket", 2, 3))


@dataclass(frozen=True)
class EvalResult:
    """Tables (``summary``) and per-keypoint rows (``rows``); ``records`` keep the per-machine matches."""

    summary: dict
    per_joint: list
    by_distance: list
    records: list

    def to_dict(self) -> dict:
        return {"summary": self.summary, "per_joint": self.per_joint, "by_distance": self.by_distance}


def match_machines(pred_pts: np.ndarray, gt_pts: np.ndarray, gt_vis: np.ndarray, gt_size: np.ndarray,
                   max_cost: float = 0.5) -> list[tuple[int, int]]:
    """Pairs (pred, gt) by the Hungarian method on the mean labelled-keypoint distance over the box size."""
    if len(pred_pts) == 0 or len(gt_pts) == 0:
        return []
    d = np.linalg.norm(pred_pts[:, None] - gt_pts[None], axis=-1)           # (P, G, 4)
    w = (gt_vis > 0)[None].astype(float)
    cost = (d * w).sum(-1) / np.maximum(w.sum(-1), 1) / gt_size[None]
    r, c = linear_sum_assignment(cost)
    return [(int(i), int(j)) for i, j in zip(r, c, strict=True) if cost[i, j] < max_cost]


def coco_oks_ap(records: list[ImageRecord], preds: dict[int, list], visibility: str = "all") -> dict:
    """COCO keypoint AP and AP50 (pycocotools) with GT restricted to ``visibility`` all / visible / occluded."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    images, anns, dets = [], [], []
    aid = 1
    for r in records:
        images.append({"id": r.image_id, "width": r.width_px, "height": r.height_px})
        for a in r.annotations:
            kp = a.keypoints.copy()
            if visibility == "visible":
                kp[kp[:, 2] != 2] = 0
            elif visibility == "occluded":
                kp[kp[:, 2] != 1] = 0
            n = int((kp[:, 2] > 0).sum())
            x, y, w, h = a.bbox_px
            anns.append({"id": aid, "image_id": r.image_id, "category_id": 1, "keypoints": kp.ravel().tolist(),
                         "num_keypoints": n, "bbox": [x, y, w, h], "area": float(w * h), "iscrowd": 0})
            aid += 1
        for p in preds.get(r.image_id, []):
            kp = np.column_stack([p.keypoints_px, np.ones(4)])
            dets.append({"image_id": r.image_id, "category_id": 1, "keypoints": kp.ravel().tolist(),
                         "score": float(p.score * p.confidence.mean())})
    if not dets or not any(a["num_keypoints"] for a in anns):
        return {"AP": None, "AP50": None}
    gt = COCO()
    gt.dataset = {"images": images, "annotations": anns,
                  "categories": [{"id": 1, "name": "excavator", "keypoints": list(KEYPOINT_NAMES)}]}
    with contextlib.redirect_stdout(io.StringIO()):
        gt.createIndex()
        dt = gt.loadRes(dets)
        ev = COCOeval(gt, dt, "keypoints")
        ev.params.kpt_oks_sigmas = OKS_SIGMAS
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return {"AP": float(ev.stats[0]), "AP50": float(ev.stats[1])}


def _mean(v) -> float | None:
    v = [x for x in v if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else None


def evaluate(records: list[ImageRecord], predictor: Predictor, *, three_d: bool = True, lift: bool = True,
             distance_bins=(5, 10, 15, 20, 30, 40), on_image: Callable[[], None] | None = None) -> EvalResult:
    """Run the predictor on every image and score it against the annotations (see the module docstring)."""
    import cv2

    rows, preds, t2d, t3d = [], {}, [], []
    n_gt, n_found, false = 0, 0, []
    for r in records:
        img = cv2.imread(str(r.path), cv2.IMREAD_COLOR)
        if img is None:
            continue
        cam = PinholeCamera.from_dict(r.camera) if r.camera else None
        wfc = RigidTransform.from_matrix(r.world_from_camera, "world", "camera") \
            if r.world_from_camera is not None else None
        t0 = time.perf_counter()
        out = predictor.predict(img, fit=False)
        t2d.append(time.perf_counter() - t0)
        preds[r.image_id] = out
        gts = [a for a in r.annotations if (a.keypoints[:, 2] > 0).sum() >= 1]
        n_gt += len(gts)
        if gts:
            gt_pts = np.stack([a.keypoints[:, :2] for a in gts])
            gt_vis = np.stack([a.keypoints[:, 2] for a in gts])
            size = np.array([max(a.bbox_px[2], a.bbox_px[3]) for a in gts])
            pp = np.stack([p.keypoints_px for p in out]) if out else np.zeros((0, 4, 2))
            pairs = match_machines(pp, gt_pts, gt_vis, size)
        else:
            pairs = []
        n_found += len(pairs)
        false.append(len(out) - len(pairs))
        diag = float(np.hypot(r.width_px, r.height_px))
        for i, j in pairs:
            a, p = gts[j], out[i]
            err = np.linalg.norm(p.keypoints_px - a.keypoints[:, :2], axis=1)
            vis = a.keypoints[:, 2]
            row = {"image_id": r.image_id, "machine": a.machine, "err_px": err, "vis": vis, "diag_px": diag,
                   "size_px": max(a.bbox_px[2], a.bbox_px[3]), "extent_px": _extent(a.keypoints),
                   "distance_m": r.extra.get("camera_distance_m"),
                   "style": r.extra.get("style", ""), "n_machines": len(gts)}
            if a.keypoints_cam_m is not None and cam is not None:
                row["err_mm"] = err * a.keypoints_cam_m[:, 2] / cam.fx * 1000
                true_len = np.array([np.linalg.norm(a.keypoints[k, :2] - a.keypoints[m, :2]) for _, k, m in LINKS])
                pred_len = np.array([np.linalg.norm(p.keypoints_px[k] - p.keypoints_px[m]) for _, k, m in LINKS])
                both = np.array([vis[k] > 0 and vis[m] > 0 for _, k, m in LINKS])
                row["len2d_pct"] = np.where(both, np.abs(pred_len - true_len) / np.maximum(true_len, 1e-6) * 100,
                                            np.nan)
                if three_d and wfc is not None and a.machine:
                    from sitepose.keypoints.kinematic_fit import fit_excavator

                    g = load_machine(a.machine)
                    t0 = time.perf_counter()
                    f = fit_excavator(p.keypoints_px, cam, wfc, g, p.confidence)
                    t3d.append(time.perf_counter() - t0)
                    truth = a.keypoints_cam_m
                    true3 = np.array([np.linalg.norm(truth[k] - truth[m]) for _, k, m in LINKS])
                    if f.success:
                        row["err3d_fit_mm"] = np.linalg.norm(f.keypoints_cam_m - truth, axis=1) * 1000
                        row["err3d_fit_rootrel_mm"] = root_relative_err_mm(f.keypoints_cam_m, truth)
                        kc = f.keypoints_cam_m
                        fl = np.array([np.linalg.norm(kc[k] - kc[m]) for _, k, m in LINKS])
                        row["len3d_fit_pct"] = np.abs(fl - true3) / true3 * 100
                    if lift and predictor.model.lifting is not None and np.isfinite(p.keypoints_px).all():
                        from sitepose.keypoints.lifting import lift as lift_fn

                        lp = lift_fn(predictor.model.lifting, p.keypoints_px, cam, g, wfc)
                        row["err3d_lift_mm"] = np.linalg.norm(lp - truth, axis=1) * 1000
                        row["err3d_lift_rootrel_mm"] = root_relative_err_mm(lp, truth)
                        ll = np.array([np.linalg.norm(lp[k] - lp[m]) for _, k, m in LINKS])
                        row["len3d_lift_pct"] = np.abs(ll - true3) / true3 * 100
            rows.append(row)
        if on_image is not None:
            on_image()
    return _summarise(records, rows, preds, n_gt, n_found, false, t2d, t3d, distance_bins)


def root_relative_err_mm(pred_m: np.ndarray, truth_m: np.ndarray) -> np.ndarray:
    """3D error of boom-stick, stick-bucket and bucket tip after both poses are moved to put the boom foot (the
    root) at the origin, mm: the study's 3D measure (its 144.65 mm is the mean of exactly these three joints)."""
    return np.linalg.norm((pred_m[1:] - pred_m[0]) - (truth_m[1:] - truth_m[0]), axis=1) * 1000


def _extent(kp: np.ndarray) -> float:
    """Diagonal of the labelled true keypoints' box, px (the lifting noise model's unit)."""
    p = kp[kp[:, 2] > 0, :2]
    return float(np.linalg.norm(p.max(0) - p.min(0))) if len(p) else 0.0


def _noise_model(rows) -> NoiseModel | None:
    rows = [r for r in rows if r["extent_px"] > 0]
    if not rows:
        return None
    return NoiseModel.from_errors(_stack(rows, "err_px"), np.array([r["extent_px"] for r in rows]),
                                  _stack(rows, "vis") > 0)


def measured_noise_model(result: EvalResult) -> NoiseModel:
    """The 2D error model (per-keypoint sigma, outlier rate) of the machines an evaluation found."""
    model = _noise_model(result.records)
    if model is None:
        raise InputError("no machine was found, so there are no 2D errors to model")
    return model


def _all_within(row: dict, alpha: float = 0.1) -> bool:
    """Every labelled keypoint of a found machine within ``alpha`` of its box's longer side."""
    return bool((row["err_px"][row["vis"] > 0] <= alpha * row["size_px"]).all())


def _by_machines_in_image(records, rows) -> list[dict]:
    """Machines found, found with every labelled keypoint within PCK 0.1, and the found machines' 2D error (mean
    px and the share of the summed error over every labelled keypoint), by machines in view per image."""
    in_view = [sum(1 for a in r.annotations if (a.keypoints[:, 2] > 0).any()) for r in records]
    total = sum(float(r["err_px"][r["vis"] > 0].sum()) for r in rows)
    out = []
    for n in sorted(set(in_view) - {0}):
        n_img = in_view.count(n)
        sel = [r for r in rows if r["n_machines"] == n]
        err = np.concatenate([r["err_px"][r["vis"] > 0] for r in sel]) if sel else np.zeros(0)
        out.append({"machines_in_image": n, "images": n_img, "machines": n * n_img,
                    "found_rate": len(sel) / (n * n_img),
                    "found_with_pck0.1_rate": sum(map(_all_within, sel)) / (n * n_img),
                    "mean_err_px": _mean(err), "share_of_err_sum": float(err.sum()) / total if total else None})
    return out


def _stack(rows, key, width: int = 4):
    v = [r[key] for r in rows if key in r]
    return np.stack(v) if v else np.zeros((0, width))


def _pck(rows, alpha, mask_fn=lambda v: v > 0):
    hit, tot = 0, 0
    for r in rows:
        m = mask_fn(r["vis"])
        hit += int((r["err_px"][m] <= alpha * r["size_px"]).sum())
        tot += int(m.sum())
    return hit, tot


def _summarise(records, rows, preds, n_gt, n_found, false, t2d, t3d, distance_bins) -> EvalResult:
    err = _stack(rows, "err_px")
    vis = _stack(rows, "vis")
    lab = vis > 0
    diag = np.array([r["diag_px"] for r in rows]) if rows else np.zeros(0)
    mm = _stack(rows, "err_mm")
    f3 = _stack(rows, "err3d_fit_mm")
    l3 = _stack(rows, "err3d_lift_mm")
    fr = _stack(rows, "err3d_fit_rootrel_mm", 3)
    lr = _stack(rows, "err3d_lift_rootrel_mm", 3)
    per_joint = []
    for k, name in enumerate(KEYPOINT_NAMES):
        m = lab[:, k] if len(lab) else np.zeros(0, bool)
        e = err[m, k] if len(err) else np.zeros(0)
        per_joint.append({
            "keypoint": name,
            "err_px": _mean(e), "err_pct_diag": _mean((e / diag[m]) * 100) if len(e) else None,
            "err_mm": _mean(mm[lab[:, k], k]) if len(mm) == len(lab) and len(mm) else None,
            "err_px_visible": _mean(err[vis[:, k] == 2, k]) if len(err) else None,
            "err_px_occluded": _mean(err[vis[:, k] == 1, k]) if len(err) else None,
            "err3d_fit_mm": _mean(f3[:, k]) if len(f3) else None,
            "err3d_lift_mm": _mean(l3[:, k]) if len(l3) else None,
            "err3d_fit_rootrel_mm": _mean(fr[:, k - 1]) if k and len(fr) else None,
            "err3d_lift_rootrel_mm": _mean(lr[:, k - 1]) if k and len(lr) else None,
        })
    # Missed machines count as wrong keypoints in PCK.
    missed = 0
    pck = {}
    for alpha in (0.05, 0.1):
        hit, tot = _pck(rows, alpha)
        n_lab_missing = 0
        for r in records:
            n_lab_missing += sum(int((a.keypoints[:, 2] > 0).sum()) for a in r.annotations)
        missed = n_lab_missing - tot
        pck[f"pck@{alpha}"] = hit / max(n_lab_missing, 1)
        hv, tv = _pck(rows, alpha, lambda v: v == 2)
        ho, to = _pck(rows, alpha, lambda v: v == 1)
        pck[f"pck@{alpha}_visible_matched"] = hv / tv if tv else None
        pck[f"pck@{alpha}_occluded_matched"] = ho / to if to else None
    all_ok = [_all_within(r) for r in rows]
    len2d = _stack(rows, "len2d_pct", 3)
    len3d = _stack(rows, "len3d_lift_pct", 3)
    len3f = _stack(rows, "len3d_fit_pct", 3)
    summary = {
        "images": len(records), "machines": n_gt, "machines_found": n_found,
        "found_rate": n_found / max(n_gt, 1),
        "machines_all_keypoints_pck0.1": int(sum(all_ok)), "found_with_pck0.1_rate": sum(all_ok) / max(n_gt, 1),
        "mean_err_px": _mean(err[lab]) if len(err) else None,
        "mean_err_pct_diag": _mean((err / diag[:, None])[lab] * 100) if len(err) else None,
        "mean_err_mm": _mean(mm[lab]) if len(mm) == len(lab) else None,
        "tip_over_foot": None,
        **pck,
        "labelled_keypoints_missed": missed,
        "component_len2d_err_pct": {n: _mean(len2d[:, i]) for i, (n, _, _) in enumerate(LINKS)} if len(len2d) else {},
        "component_len3d_fit_err_pct": {n: _mean(len3f[:, i]) for i, (n, _, _) in enumerate(LINKS)}
        if len(len3f) else {},
        "component_len3d_lift_err_pct": {n: _mean(len3d[:, i]) for i, (n, _, _) in enumerate(LINKS)}
        if len(len3d) else {},
        "mean_err3d_fit_mm": _mean(f3.ravel()) if len(f3) else None,
        "mean_err3d_lift_mm": _mean(l3.ravel()) if len(l3) else None,
        "median_err_px": float(np.median(err[lab])) if len(err) and lab.any() else None,
        "median_err3d_fit_mm": float(np.median(f3.mean(1))) if len(f3) else None,
        "median_err3d_lift_mm": float(np.median(l3.mean(1))) if len(l3) else None,
        "mean_err3d_fit_rootrel_mm": _mean(fr.ravel()) if len(fr) else None,
        "mean_err3d_lift_rootrel_mm": _mean(lr.ravel()) if len(lr) else None,
        "median_err3d_fit_rootrel_mm": float(np.median(fr.mean(1))) if len(fr) else None,
        "median_err3d_lift_rootrel_mm": float(np.median(lr.mean(1))) if len(lr) else None,
        "seconds_per_image_2d": _mean(t2d), "seconds_per_fit": _mean(t3d),
        "false_detections_per_image": _mean(false),
        "images_with_false_detection_rate": _mean([f > 0 for f in false]),
    }
    summary["by_machines_in_image"] = _by_machines_in_image(records, rows)
    noise = _noise_model(rows)
    if noise is not None:
        summary["noise_model"] = noise.to_dict()
    if per_joint[0]["err_px"] and per_joint[3]["err_px"]:
        summary["tip_over_foot"] = per_joint[3]["err_px"] / per_joint[0]["err_px"]
    for vis_name in ("all", "visible", "occluded"):
        summary[f"oks_{vis_name}"] = coco_oks_ap(records, preds, vis_name)
    by_distance = []
    dist = np.array([r.get("distance_m") or np.nan for r in rows], float)
    edges = list(distance_bins)
    for lo, hi in itertools.pairwise(edges):
        m = (dist >= lo) & (dist < hi)
        sel = [r for r, k in zip(rows, m, strict=True) if k]
        if not sel:
            continue
        f = _stack(sel, "err3d_fit_mm")
        li = _stack(sel, "err3d_lift_mm")
        fr = _stack(sel, "err3d_fit_rootrel_mm", 3)
        e = _stack(sel, "err_px")
        v = _stack(sel, "vis")
        by_distance.append({"distance_m": f"{lo}-{hi}", "machines": len(sel),
                            "err_px": _mean(e[v > 0]), "err3d_fit_mm": _mean(f.ravel()) if len(f) else None,
                            "err3d_lift_mm": _mean(li.ravel()) if len(li) else None,
                            "err3d_fit_rootrel_mm": _mean(fr.ravel()) if len(fr) else None})
    return EvalResult(summary, per_joint, by_distance, rows)
