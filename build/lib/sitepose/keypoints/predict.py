"""Top-down inference: find each machine (centre-heatmap detector), crop it, predict its four keypoints, and
optionally lift them to 3D (kinematic fit and/or the lifting network)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import cv2
import numpy as np
import torch

from sitepose.core.camera import PinholeCamera
from sitepose.core.kinematics import KEYPOINT_NAMES, MachineGeometry
from sitepose.core.poses import jsonable
from sitepose.core.transforms import RigidTransform
from sitepose.errors import InputError
from sitepose.keypoints.candidates import Candidates, heatmap_peaks
from sitepose.keypoints.dataset import CROP_MARGIN, crop_box, letterbox_transform
from sitepose.keypoints.heatmaps import (
    crop_transform,
    decode_heatmaps,
    heatmap_from_input,
    invert_affine,
    transform_points,
)
from sitepose.keypoints.modelfile import KeypointModel

__all__ = ["BACKENDS", "Detection", "MachinePrediction", "Predictor", "decode_detections", "select_detections"]

BACKENDS = ("torch", "onnxruntime")


@dataclass(frozen=True)
class Detection:
    """A machine box (x, y, w, h) px in the image, the detector's centre-peak score and, from a detector with
    keypoint offsets, its own estimate of the machine's keypoints (4, 2) px."""

    bbox_px: np.ndarray
    score: float
    keypoints_px: np.ndarray | None = None


@dataclass(frozen=True)
class MachinePrediction:
    """One machine: box, keypoints (4, 2) px with confidences (4,), and 3D where asked (camera frame, m)."""

    bbox_px: np.ndarray
    score: float
    keypoints_px: np.ndarray
    confidence: np.ndarray
    joints_m: np.ndarray | None = None
    joints_lifted_m: np.ndarray | None = None
    fit: dict = field(default_factory=dict)
    candidates: Candidates | None = None
    detector_keypoints_px: np.ndarray | None = None
    occluded: np.ndarray | None = None
    source: tuple[str, ...] | None = None

    def to_dict(self) -> dict:
        d = {"bbox_px": self.bbox_px, "score": self.score,
             "keypoints_px": {n: [*self.keypoints_px[i], self.confidence[i]] for i, n in enumerate(KEYPOINT_NAMES)}}
        if self.joints_m is not None:
            d["joints_m"] = dict(zip(KEYPOINT_NAMES, self.joints_m, strict=True))
        if self.joints_lifted_m is not None:
            d["joints_lifted_m"] = dict(zip(KEYPOINT_NAMES, self.joints_lifted_m, strict=True))
        if self.occluded is not None:
            d["occluded"] = {n: bool(v) for n, v in zip(KEYPOINT_NAMES, self.occluded, strict=True)}
            d["keypoint_source"] = dict(zip(KEYPOINT_NAMES, self.source, strict=True))
        if self.fit:
            d["fit"] = self.fit
        return jsonable(d)


def _to_tensor(images: list[np.ndarray]) -> torch.Tensor:
    arr = np.stack([im[..., ::-1].transpose(2, 0, 1) for im in images]).astype(np.float32) / 255.0
    return torch.from_numpy(np.ascontiguousarray(arr))


def decode_detections(output: np.ndarray, affine: np.ndarray, input_px: int, threshold: float = 0.3,
                      max_machines: int = 10) -> list[Detection]:
    """Boxes from a detector output (C, H, W): local maxima of channel 0 above ``threshold``, log sizes in 1, 2,
    and, where C = 3 + 2 K, each keypoint's offset from the centre (fraction of the box's longer side) in 3:.

    ``affine`` is the letterbox map image -> input used to make the input.
    """
    heat = output[0]
    hm = heat.shape[0]
    peaks = (heat == cv2.dilate(heat.astype(np.float32), np.ones((3, 3), np.uint8))) & (heat > threshold)
    ys, xs = np.nonzero(peaks)
    order = np.argsort(-heat[ys, xs])[:max_machines]
    inv = invert_affine(affine)
    from_hm = invert_affine(heatmap_from_input(input_px, hm))
    scale = np.sqrt(abs(np.linalg.det(affine[:, :2])))
    out = []
    for i in order:
        y, x = int(ys[i]), int(xs[i])
        patch = np.zeros((3, 3))
        y0, x0 = max(y - 1, 0), max(x - 1, 0)
        sub = heat[y0:y + 2, x0:x + 2]
        patch[y0 - (y - 1):y0 - (y - 1) + sub.shape[0], x0 - (x - 1):x0 - (x - 1) + sub.shape[1]] = sub
        (dxy,), _ = decode_heatmaps(patch[None])  # sub-pixel refinement on the 3x3 neighbourhood
        c_in = transform_points(from_hm, [x + dxy[0] - 1, y + dxy[1] - 1])
        c_img = transform_points(inv, c_in)
        w, h = np.exp(output[1, y, x]) * input_px / scale, np.exp(output[2, y, x]) * input_px / scale
        kps = None
        if len(output) > 3:
            kps = transform_points(inv, c_in + output[3:, y, x].reshape(-1, 2) * max(w, h) * scale)
        out.append(Detection(np.array([c_img[0] + 0.5 - w / 2, c_img[1] + 0.5 - h / 2, w, h]), float(heat[y, x]),
                             kps))
    return out


def select_detections(points_px: np.ndarray, confidence: np.ndarray, sides_px, min_confidence: float,
                      duplicate_dist: float) -> list[int]:
    """Indices of the detections (best score first) to report: mean keypoint confidence at least
    ``min_confidence``, and no kept detection whose keypoints lie within ``duplicate_dist`` of the larger box side
    (mean distance)."""
    kept: list[int] = []
    for i in range(len(points_px)):
        if confidence[i].mean() < min_confidence:
            continue
        if any(np.linalg.norm(points_px[i] - points_px[j], axis=1).mean() < duplicate_dist * max(sides_px[i],
                                                                                                 sides_px[j])
               for j in kept):
            continue
        kept.append(i)
    return kept


class Predictor:
    """Keypoints (and 3D) of every excavator in an image.

    Parameters
    ----------
    model : a loaded :class:`KeypointModel`.
    det_threshold : detector peak score needed to report a machine. Each of these settings left as None takes the
        model file's ``meta["predictor"]`` value (chosen on the validation sets for that model), else ``DEFAULTS``.
    min_confidence : mean keypoint confidence below which a detection is dropped as no excavator.
    flip_test : also run the detector's image and each crop mirrored left-right and fuse the two outputs, flipped
        back: keypoint heatmaps and box sizes are averaged, the centre heatmap takes the larger value (a peak
        either view sees is kept). The four keypoints have no left/right pair, so no channels are swapped.
    duplicate_dist : two detections whose keypoints lie within this mean distance (fraction of the larger box's
        longer side) of each other are one machine: the lower-scored one is dropped.
    rotations_deg : extra views of each crop, rotated by these angles (test-time augmentation, e.g. (-12, 12));
        their heatmaps are warped back onto the upright crop's grid and averaged with it (and with the mirrored
        views under the flip test). Each angle adds one keypoint-network pass (two with the flip test) per machine.
    backend : "onnxruntime" (the default: the networks exported to ONNX in memory when the predictor is made, about
        0.5 s; the same keypoints as torch within 1e-4 px, about 3 x faster on a CPU: benchmarks/keypoints.py), or
        "torch".
    choose : with a camera, choose each keypoint among candidates (the top ``max_peaks`` heatmap peaks and the
        detector's own keypoint, score ``detector_weight``) by the combination the excavator model explains
        (:func:`sitepose.keypoints.candidates.choose_candidates`, at most ``max_hypotheses`` fits, inliers within
        ``inlier_frac`` of the box side; with ``detector_prior`` the detector's keypoints order the candidates:
        off by default, measured lower PCK on 4 of 6 small sets).
        Off (the default: on small rendered test sets it removed no gross 3D error and raised the 3D mean,
        benchmarks/results/keypoints_candidates_*.json): one fit on the top peaks.
    """

    DEFAULTS: ClassVar[dict] = {"det_threshold": 0.15, "min_confidence": 0.15, "flip_test": True,
                                "duplicate_dist": 0.1, "rotations_deg": ()}

    def __init__(self, model: KeypointModel, det_threshold: float | None = None, min_confidence: float | None = None,
                 flip_test: bool | None = None, duplicate_dist: float | None = None,
                 rotations_deg: tuple[float, ...] | None = None, backend: str = "onnxruntime", *,
                 choose: bool = False, max_peaks: int = 3, detector_weight: float = 0.3,
                 detector_prior: bool = False,
                 inlier_frac: float = 0.05, max_hypotheses: int = 9) -> None:
        if backend not in BACKENDS:
            raise InputError(f"backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
        if not (max_peaks >= 1 and 0 <= detector_weight <= 1 and 0 < inlier_frac < 1 and max_hypotheses >= 1):
            raise InputError(f"max_peaks, detector_weight, inlier_frac, max_hypotheses: need >= 1, in [0, 1], in "
                             f"(0, 1), >= 1; got {max_peaks}, {detector_weight}, {inlier_frac}, {max_hypotheses}")
        self.model = model
        self.backend = backend
        self.choose, self.max_peaks, self.detector_weight = bool(choose), int(max_peaks), float(detector_weight)
        self.detector_prior, self.inlier_frac = bool(detector_prior), float(inlier_frac)
        self.max_hypotheses = int(max_hypotheses)
        self._sessions = {}
        if backend == "onnxruntime":
            from sitepose.keypoints.export import onnx_session

            self._sessions = {name: onnx_session(getattr(model, name)) for name in ("detector", "keypoints")
                              if getattr(model, name) is not None}
        given = {"det_threshold": det_threshold, "min_confidence": min_confidence, "flip_test": flip_test,
                 "duplicate_dist": duplicate_dist, "rotations_deg": rotations_deg}
        shipped = {**self.DEFAULTS, **model.meta.get("predictor", {})}
        for key in self.DEFAULTS:
            setattr(self, key, shipped[key] if given[key] is None else given[key])
        self.rotations_deg = tuple(float(r) for r in self.rotations_deg)

    def _forward(self, name: str, images: list[np.ndarray]) -> np.ndarray:
        """The last stack's output of network ``name`` (detector or keypoints) on a batch of BGR images."""
        x = _to_tensor(images)
        if name in self._sessions:
            return self._sessions[name].run(None, {"input": x.numpy()})[0][:, -1]
        with torch.no_grad():
            return getattr(self.model, name)(x)[:, -1].numpy()

    def detect(self, image: np.ndarray) -> list[Detection]:
        """Machine boxes; without a detector in the model, the whole image is one box."""
        h, w = image.shape[:2]
        if self.model.detector is None:
            bw, bh = w / CROP_MARGIN, h / CROP_MARGIN
            return [Detection(np.array([(w - bw) / 2, (h - bh) / 2, bw, bh]), 1.0)]
        s = self.model.detector.config.input_px
        m = letterbox_transform(w, h, s)
        x = warp_area(image, m, s)
        if self.flip_test:
            both = self._forward("detector", [x, x[:, ::-1]])
            mirrored = both[1, :, :, ::-1].copy()
            mirrored[3::2] *= -1                                # keypoint offsets along x change sign
            out = 0.5 * (both[0] + mirrored)
            out[0] = np.maximum(both[0, 0], both[1, 0, :, ::-1])  # keep every peak either view sees
        else:
            out = self._forward("detector", [x])[0]
        return decode_detections(out, m, s, self.det_threshold)

    def heatmaps(self, image: np.ndarray, boxes: list[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
        """Fused keypoint heatmaps (N, 4, hm, hm) of the crops around ``boxes`` and each crop's image -> input
        affine (flip test and rotated views fused as the class docstring says)."""
        s = self.model.keypoints.config.input_px
        hm = self.model.keypoints.config.heatmap_px
        to_hm = np.vstack([heatmap_from_input(s, hm), [0, 0, 1]])
        angles = (0.0, *self.rotations_deg)
        crops, affines = [], []                                            # (box, angle) order
        for b in boxes:
            c, side = crop_box(b)
            for a in angles:
                m = crop_transform(c, side, s, rotation_deg=a)
                crops.append(warp_area(image, m, s))
                affines.append(m)
        batch = crops + [c[:, ::-1] for c in crops] if self.flip_test else crops
        heat = self._forward("keypoints", batch)
        if self.flip_test:
            # A mirrored crop's heatmap mirrored back lies on the same pixel grid (pixel-centre convention).
            heat = 0.5 * (heat[:len(crops)] + heat[len(crops):, :, :, ::-1])
        heat = heat.reshape(len(boxes), len(angles), *heat.shape[1:])
        upright = affines[::len(angles)]
        fused = heat[:, 0].copy()
        for i, j in np.ndindex(len(boxes), len(angles) - 1):
            # The rotated view's heatmap grid -> the upright one's: image -> upright heatmap after rotated -> image.
            back = (to_hm @ np.vstack([upright[i], [0, 0, 1]])
                    @ np.linalg.inv(to_hm @ np.vstack([affines[i * len(angles) + j + 1], [0, 0, 1]])))[:2]
            fused[i] += cv2.warpAffine(heat[i, j + 1].transpose(1, 2, 0), back, (hm, hm),
                                       flags=cv2.INTER_LINEAR).reshape(hm, hm, -1).transpose(2, 0, 1)
        fused /= len(angles)
        return fused, upright

    def _to_image(self, affine: np.ndarray, points_hm: np.ndarray) -> np.ndarray:
        """Heatmap pixels of the crop made by ``affine`` -> image pixels."""
        s = self.model.keypoints.config.input_px
        hm = self.model.keypoints.config.heatmap_px
        return transform_points(invert_affine(affine), transform_points(invert_affine(heatmap_from_input(s, hm)),
                                                                         points_hm))

    def keypoints(self, image: np.ndarray, boxes: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Keypoints (N, 4, 2) px and confidences (N, 4) for the crops around ``boxes`` (x, y, w, h)."""
        pts, conf, _ = self._keypoints_and_candidates(image, boxes, [None] * len(boxes))
        return pts, conf

    def _keypoints_and_candidates(self, image, boxes, det_kps):
        if not boxes:
            return np.zeros((0, 4, 2)), np.zeros((0, 4)), []
        fused, upright = self.heatmaps(image, boxes)
        pts, conf = decode_heatmaps(fused)
        out = np.stack([self._to_image(m, p) for m, p in zip(upright, pts, strict=True)])
        cands = []
        for i, m in enumerate(upright):
            peaks, vals = heatmap_peaks(fused[i], self.max_peaks)
            p_img = np.where(np.isfinite(peaks), self._to_image(m, np.nan_to_num(peaks)), np.nan)
            names = tuple(f"heatmap_{j + 1}" for j in range(self.max_peaks))
            vals = np.clip(vals, 0.0, 1.0)
            if det_kps[i] is not None and self.detector_weight > 0:
                p_img = np.concatenate([p_img, np.asarray(det_kps[i], float)[:, None]], 1)
                vals = np.concatenate([vals, np.full((4, 1), self.detector_weight)], 1)
                names = (*names, "detector")
            cands.append(Candidates(p_img, vals, names))
        return out, np.clip(conf, 0.0, 1.0), cands

    def fit_3d(self, pred: MachinePrediction, camera: PinholeCamera, world_from_camera: RigidTransform,
               geometry: MachineGeometry) -> MachinePrediction:
        """``pred`` with its 3D by the kinematic fit: over the candidates (:mod:`sitepose.keypoints.candidates`)
        when ``choose`` is on and the prediction has them (keypoints no candidate explains become the fit's
        projection, flagged ``occluded``), else on the plain keypoints."""
        from dataclasses import replace

        from sitepose.keypoints.kinematic_fit import fit_excavator

        if self.choose and pred.candidates is not None:
            from sitepose.keypoints.candidates import choose_candidates

            side = float(max(pred.bbox_px[2], pred.bbox_px[3]))
            prior = pred.detector_keypoints_px if self.detector_prior else None
            ch = choose_candidates(pred.candidates, camera, world_from_camera, geometry, side,
                                   inlier_frac=self.inlier_frac, max_hypotheses=self.max_hypotheses, prior_px=prior)
            f = ch.fit
            info = {k: v for k, v in f.to_dict().items() if k not in ("joints_m", "joints_world_m")}
            info["hypotheses"] = ch.n_hypotheses
            return replace(pred, keypoints_px=ch.points_px, confidence=ch.confidence, occluded=ch.occluded,
                           source=ch.source, joints_m=f.keypoints_cam_m if f.success else None, fit=info)
        f = fit_excavator(pred.keypoints_px, camera, world_from_camera, geometry, pred.confidence)
        info = {k: v for k, v in f.to_dict().items() if k not in ("joints_m", "joints_world_m")}
        return replace(pred, joints_m=f.keypoints_cam_m if f.success else None, fit=info)

    def predict(self, image, camera: PinholeCamera | None = None, world_from_camera: RigidTransform | None = None,
                geometry: MachineGeometry | None = None, *, fit: bool = True,
                lift: bool = False) -> list[MachinePrediction]:
        """Every machine in a BGR uint8 image; 3D when camera, camera pose and machine geometry are given."""
        if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise InputError(f"image: expected a BGR uint8 array (H, W, 3), got "
                             f"{getattr(image, 'shape', type(image).__name__)}")
        dets = self.detect(image)
        pts, conf, cands = self._keypoints_and_candidates(image, [d.bbox_px for d in dets],
                                                          [d.keypoints_px for d in dets])
        results = []
        sides = [max(d.bbox_px[2], d.bbox_px[3]) for d in dets]
        for i in select_detections(pts, conf, sides, self.min_confidence, self.duplicate_dist):
            d = dets[i]
            pred = MachinePrediction(d.bbox_px, d.score, pts[i], conf[i], candidates=cands[i],
                                     detector_keypoints_px=d.keypoints_px)
            if camera is not None and world_from_camera is not None and geometry is not None:
                if fit:
                    pred = self.fit_3d(pred, camera, world_from_camera, geometry)
                if lift and self.model.lifting is not None:
                    from dataclasses import replace

                    from sitepose.keypoints.lifting import lift as lift_fn

                    pred = replace(pred, joints_lifted_m=lift_fn(self.model.lifting, pred.keypoints_px, camera,
                                                                 geometry, world_from_camera))
            results.append(pred)
        return results


def warp_area(image: np.ndarray, affine: np.ndarray, out_px: int) -> np.ndarray:
    """``cv2.warpAffine`` into an ``out_px`` square, anti-aliased where it shrinks the image by 3 or more.

    OpenCV's warpAffine has no area filter (INTER_AREA falls back to bilinear), so a 1920 px frame letterboxed to
    128 px, or a 600 px machine cropped to 128 px, would alias; the covered region is first shrunk by the integer
    factor with ``cv2.resize(INTER_AREA)`` and the affine composed with that shrink.
    """
    m = np.asarray(affine, float)
    scale = float(np.sqrt(abs(np.linalg.det(m[:, :2]))))
    factor = int(np.floor(1.0 / scale)) if scale > 0 else 1
    if factor < 3:
        return cv2.warpAffine(image, m, (out_px, out_px), flags=cv2.INTER_LINEAR, borderValue=(114, 114, 114))
    h, w = image.shape[:2]
    corners = transform_points(invert_affine(m), np.array([[-1, -1], [out_px, -1], [-1, out_px], [out_px, out_px]]))
    x0, y0 = (int(np.clip(np.floor(v), 0, lim)) for v, lim in zip(corners.min(0), (w, h), strict=True))
    x1, y1 = (int(np.clip(np.ceil(v) + 1, 0, lim)) for v, lim in zip(corners.max(0), (w, h), strict=True))
    ws, hs = (x1 - x0) // factor, (y1 - y0) // factor
    if ws < 1 or hs < 1:
        return cv2.warpAffine(image, m, (out_px, out_px), flags=cv2.INTER_LINEAR, borderValue=(114, 114, 114))
    x1, y1 = x0 + ws * factor, y0 + hs * factor
    small = cv2.resize(image[y0:y1, x0:x1], (ws, hs), interpolation=cv2.INTER_AREA)
    # small px -> image px: x = (xs + 0.5) * factor - 0.5 + x0 (pixel-centre convention)
    up = np.array([[factor, 0, 0.5 * factor - 0.5 + x0], [0, factor, 0.5 * factor - 0.5 + y0], [0, 0, 1.0]])
    m2 = (np.vstack([m, [0, 0, 1]]) @ up)[:2]
    return cv2.warpAffine(small, m2, (out_px, out_px), flags=cv2.INTER_LINEAR, borderValue=(114, 114, 114))
