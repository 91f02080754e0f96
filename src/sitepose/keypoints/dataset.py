"""COCO-keypoints data from ``sitepose synth images`` and the training samples cut from it.

Two sample kinds: keypoint crops (top-down: one machine, a square around its box, augmented by scale, rotation,
flip, colour and synthetic occluders) and detector images (the whole image letterboxed, with a centre heatmap and
box size per machine).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from sitepose.core.kinematics import KEYPOINT_NAMES
from sitepose.errors import InputError
from sitepose.keypoints.heatmaps import crop_transform, gaussian_targets, heatmap_from_input, transform_points

__all__ = [
    "CROP_MARGIN",
    "Annotation",
    "CropSampler",
    "DetectorSampler",
    "ImageRecord",
    "crop_box",
    "letterbox_transform",
    "load_coco",
]

CROP_MARGIN = 1.25  # crop side = margin x the longer side of the machine's box


@dataclass(frozen=True)
class Annotation:
    """One machine in one image: box (x, y, w, h) px, keypoints (4, 3) as (x, y, visibility 0/1/2) and truth."""

    bbox_px: np.ndarray
    keypoints: np.ndarray
    keypoints_cam_m: np.ndarray | None = None
    joint_angles_deg: dict | None = None
    machine: str = ""
    ann_id: int = 0


@dataclass(frozen=True)
class ImageRecord:
    """One image with its camera, pose and machines."""

    path: Path
    image_id: int
    width_px: int
    height_px: int
    camera: dict | None = None
    world_from_camera: np.ndarray | None = None
    annotations: tuple[Annotation, ...] = field(default_factory=tuple)
    extra: dict = field(default_factory=dict, compare=False)


def load_coco(folder: str | Path) -> list[ImageRecord]:
    """Read ``folder/annotations.json`` (COCO keypoints, the synthetic renderer's format) into records."""
    folder = Path(folder)
    ann_path = folder / "annotations.json" if folder.is_dir() else folder
    root = ann_path.parent
    if not ann_path.is_file():
        raise InputError(f"{ann_path}: no such annotations file (expected COCO keypoints JSON)")
    from sitepose.io.config import load_json_file

    data = load_json_file(ann_path, "COCO keypoints")
    try:
        images, anns = data["images"], data["annotations"]
        if not isinstance(images, list) or not isinstance(anns, list):
            raise TypeError("'images' and 'annotations' must be lists")
    except (KeyError, TypeError) as exc:
        raise InputError(f"{ann_path}: (top level): not a COCO keypoints file ({exc})") from None
    cats = data.get("categories") or []
    if (isinstance(cats, list) and cats and isinstance(cats[0], dict) and cats[0].get("keypoints")
            and list(cats[0]["keypoints"])[:4] != list(KEYPOINT_NAMES)):
        raise InputError(f"{ann_path}: categories[0].keypoints: must be {KEYPOINT_NAMES}, got {cats[0]['keypoints']}")
    n_kp = len(KEYPOINT_NAMES)
    by_image: dict[int, list[Annotation]] = {}
    for n, a in enumerate(anns):
        where = f"{ann_path}: annotations[{n}]"
        key = "keypoints"
        try:
            if not isinstance(a, dict):
                raise TypeError("not an object")
            flat = np.asarray(a["keypoints"], float).ravel()
            if flat.size < 3 * n_kp or flat.size % 3:
                raise InputError(f"{where}: keypoints: expected {n_kp} x (x, y, v) = {3 * n_kp} numbers, "
                                 f"got {flat.size}")
            kp = flat.reshape(-1, 3)[:n_kp]
            key = "bbox"
            bbox = np.asarray(a["bbox"], float)
            if bbox.shape != (4,):
                raise InputError(f"{where}: bbox: expected [x, y, w, h], got {a['bbox']!r}")
            key = "keypoints_cam_m"
            cam = a.get("keypoints_cam_m")
            cam = None if cam is None else np.asarray(cam, float).reshape(n_kp, 3)
            key = "id"
            ident = int(a.get("id", 0))
            key = "image_id"
            image_id = a["image_id"]
            hash(image_id)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{where}: {key}: {type(exc).__name__}: {exc}") from None
        by_image.setdefault(image_id, []).append(Annotation(
            bbox, kp, cam, a.get("joint_angles_deg"), str(a.get("machine", "")), ident))
    out = []
    for n, im in enumerate(images):
        where = f"{ann_path}: images[{n}]"
        try:
            path = Path(im["file_name"])
            if not path.is_absolute():
                path = root / path if (root / path).exists() else root / "images" / path
            wfc = im.get("world_from_camera")
            out.append(ImageRecord(path, int(im["id"]), int(im["width"]), int(im["height"]), im.get("camera"),
                                   None if wfc is None else np.asarray(wfc, float).reshape(4, 4),
                                   tuple(by_image.get(im["id"], [])),
                                   {k: v for k, v in im.items() if k not in ("file_name", "id", "width", "height",
                                                                              "camera", "world_from_camera")}))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise InputError(f"{where}: {type(exc).__name__}: {exc}") from None
    return out


def crop_box(bbox_px) -> tuple[np.ndarray, float]:
    """Centre (2,) and square side (px) of the crop around a box (x, y, w, h)."""
    x, y, w, h = np.asarray(bbox_px, float)
    return np.array([x + w / 2 - 0.5, y + h / 2 - 0.5]), float(max(w, h) * CROP_MARGIN)


def letterbox_transform(width_px: int, height_px: int, out_px: int) -> np.ndarray:
    """2x3 affine fitting a whole image into an ``out_px`` square (aspect kept, centred, padded)."""
    side = max(width_px, height_px)
    return crop_transform(((width_px - 1) / 2, (height_px - 1) / 2), side, out_px)


def _colour_jitter(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV).astype(np.float32)
    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-8, 8)) % 180
    hsv[..., 1] *= rng.uniform(0.7, 1.3)
    hsv[..., 2] = hsv[..., 2] * rng.uniform(0.6, 1.4) + rng.uniform(-20, 20)
    out = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2BGR)
    if rng.random() < 0.3:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.3, 1.2))
    if rng.random() < 0.3:
        out = np.clip(out + rng.normal(0, rng.uniform(2, 8), out.shape), 0, 255).astype(np.uint8)
    return out


def _occlude(img: np.ndarray, rng: np.random.Generator, max_n: int = 2) -> np.ndarray:
    """Paste a few random filled rectangles or ellipses (synthetic occluders)."""
    out = img.copy()
    s = img.shape[0]
    for _ in range(int(rng.integers(0, max_n + 1))):
        w, h = rng.uniform(0.08, 0.3, 2) * s
        cx, cy = rng.uniform(0, s, 2)
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        if rng.random() < 0.5:
            cv2.rectangle(out, (int(cx - w / 2), int(cy - h / 2)), (int(cx + w / 2), int(cy + h / 2)), colour, -1)
        else:
            cv2.ellipse(out, (int(cx), int(cy)), (int(w / 2), int(h / 2)), float(rng.uniform(0, 180)), 0, 360,
                        colour, -1)
    return out


def noise_image(size_px: int, rng: np.random.Generator) -> np.ndarray:
    """A random image with no machine in it (a detector negative; written by hand, no library draws these):
    per-pixel uniform noise, Gaussian noise about a random grey, or smooth random colour blobs."""
    kind = int(rng.integers(3))
    if kind == 0:
        return rng.integers(0, 256, (size_px, size_px, 3), dtype=np.uint8)
    if kind == 1:
        grey = rng.uniform(40, 215)
        return np.clip(grey + rng.uniform(5, 60) * rng.standard_normal((size_px, size_px, 3)), 0, 255).astype(np.uint8)
    n = int(rng.integers(2, 17))
    small = rng.integers(0, 256, (n, n, 3), dtype=np.uint8)
    return cv2.resize(small, (size_px, size_px), interpolation=cv2.INTER_CUBIC)


class _ImageCache:
    def __init__(self, max_items: int = 4000) -> None:
        self.max_items = max_items
        self.items: dict[Path, np.ndarray] = {}

    def get(self, path: Path) -> np.ndarray:
        img = self.items.get(path)
        if img is None:
            img = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if img is None:
                raise InputError(f"{path}: cannot decode image (corrupt or not an image)")
            if len(self.items) < self.max_items:
                self.items[path] = img
        return img


class CropSampler:
    """Keypoint training samples: (image (3, S, S) float32 in [0, 1], heatmaps (K, S/4, S/4), weights (K,)).

    Sample ``i`` of epoch ``e`` is drawn with ``default_rng([seed, e, i])``: the same seed gives the same data.
    """

    def __init__(self, records: list[ImageRecord], input_px: int, sigma_px: float, *, augment: bool = True,
                 seed: int = 0) -> None:
        self.items = [(r, a) for r in records for a in r.annotations if (a.keypoints[:, 2] > 0).sum() >= 2]
        if not self.items:
            raise InputError("data: no annotated machine with at least 2 labelled keypoints")
        self.input_px, self.sigma_px, self.augment, self.seed = input_px, sigma_px, augment, seed
        self.cache = _ImageCache()
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int):
        rec, ann = self.items[i]
        rng = np.random.default_rng([self.seed, self.epoch, i])
        img = self.cache.get(rec.path)
        centre, side = crop_box(ann.bbox_px)
        rot, flip = 0.0, False
        if self.augment:
            # Log-uniform 0.78-1.3: the detector's box sizes err by up to about 30 %.
            side *= float(np.exp(rng.uniform(np.log(0.78), np.log(1.3))))
            centre = centre + rng.normal(0, 0.05, 2) * side
            rot = float(np.clip(rng.normal(0, 12), -30, 30))
            flip = bool(rng.random() < 0.5)  # the four keypoints have no left/right pair: names stay
        m = crop_transform(centre, side, self.input_px, rot, flip)
        crop = cv2.warpAffine(img, m, (self.input_px, self.input_px), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=(114, 114, 114))
        if self.augment:
            crop = _colour_jitter(crop, rng)
            if rng.random() < 0.4:
                crop = _occlude(crop, rng)
        hm_px = self.input_px // 4
        pts = transform_points(heatmap_from_input(self.input_px, hm_px), transform_points(m, ann.keypoints[:, :2]))
        vis = ann.keypoints[:, 2] > 0
        target = gaussian_targets(pts, vis, hm_px, self.sigma_px)
        inside = vis & (pts >= 0).all(1) & (pts <= hm_px - 1).all(1)
        return (np.ascontiguousarray(crop[..., ::-1].transpose(2, 0, 1), dtype=np.float32) / 255.0, target,
                inside.astype(np.float32))


class DetectorSampler:
    """Detector samples: the whole image letterboxed to ``input_px``; targets (C, S/4, S/4) = centre heatmap and
    log box width / height (fraction of the input side) and, with ``pose`` (C = 3 + 2 K), each keypoint's offset
    from the box centre as a fraction of the box's longer side (the CenterNet multi-pose idea: an estimate of
    where each machine's joints are that knows which machine it belongs to); mask (1 + K, S/4, S/4): where the
    size (0) and each keypoint's offset (1 + k) are supervised, or (S/4, S/4) without ``pose``.

    Images without a machine (``synth images --machines 0``: empty sites) are negatives, all-zero targets; with
    ``noise_prob`` that share of the samples is a :func:`noise_image` instead, also with zero targets."""

    def __init__(self, records: list[ImageRecord], input_px: int, sigma_px: float = 1.5, *, augment: bool = True,
                 seed: int = 0, pose: bool = False, noise_prob: float = 0.0) -> None:
        annotated = [r for r in records if r.annotations]
        if not annotated:
            raise InputError("data: no image with an annotated machine")
        if not 0 <= noise_prob < 1:
            raise InputError(f"noise_prob: must be within 0 to 1 (excluded), got {noise_prob}")
        self.records = list(records)
        self.pose = pose
        self.n_kp = len(annotated[0].annotations[0].keypoints) if pose else 0
        self.noise_prob = noise_prob
        self.input_px, self.sigma_px, self.augment, self.seed = input_px, sigma_px, augment, seed
        self.cache = _ImageCache()
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int):
        rec = self.records[i]
        rng = np.random.default_rng([self.seed, self.epoch, i, 7])
        hm, n_kp = self.input_px // 4, self.n_kp
        target = np.zeros((3 + 2 * n_kp, hm, hm), np.float32)
        mask = np.zeros((1 + n_kp, hm, hm), np.float32)
        if self.noise_prob and rng.random() < self.noise_prob:
            x = noise_image(self.input_px, rng)
            return (np.ascontiguousarray(x.transpose(2, 0, 1), dtype=np.float32) / 255.0, target,
                    mask if self.pose else mask[0])
        img = self.cache.get(rec.path)
        h, w = img.shape[:2]
        m = letterbox_transform(w, h, self.input_px)
        if self.augment:
            s = rng.uniform(0.8, 1.25)
            shift = rng.normal(0, 0.05, 2) * self.input_px
            m = np.vstack([m, [0, 0, 1]])
            c = (self.input_px - 1) / 2
            aug = np.array([[s, 0, c - s * c + shift[0]], [0, s, c - s * c + shift[1]], [0, 0, 1]])
            if rng.random() < 0.5:
                aug = np.array([[-1, 0, self.input_px - 1], [0, 1, 0], [0, 0, 1]]) @ aug
            m = (aug @ m)[:2]
        x = cv2.warpAffine(img, m, (self.input_px, self.input_px), flags=cv2.INTER_AREA,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=(114, 114, 114))
        if self.augment:
            x = _colour_jitter(x, rng)
        to_hm = heatmap_from_input(self.input_px, hm)
        scale = abs(np.linalg.det(m[:, :2])) ** 0.5
        for a in rec.annotations:
            bx, by, bw, bh = a.bbox_px
            c_in = transform_points(m, [bx + bw / 2 - 0.5, by + bh / 2 - 0.5])
            c = transform_points(to_hm, c_in)
            heat = gaussian_targets(c[None], [True], hm, self.sigma_px)[0]
            target[0] = np.maximum(target[0], heat)
            ix, iy = (int(v) for v in np.rint(c))
            if 0 <= ix < hm and 0 <= iy < hm:
                y0, y1, x0, x1 = max(iy - 1, 0), min(iy + 2, hm), max(ix - 1, 0), min(ix + 2, hm)
                target[1, y0:y1, x0:x1] = np.log(max(bw * scale, 1.0) / self.input_px)
                target[2, y0:y1, x0:x1] = np.log(max(bh * scale, 1.0) / self.input_px)
                mask[0, y0:y1, x0:x1] = 1.0
                side = max(bw, bh, 1.0) * scale
                offsets = (transform_points(m, a.keypoints[:, :2]) - c_in) / side
                for k in np.flatnonzero(a.keypoints[:n_kp, 2] > 0):
                    target[3 + 2 * k:5 + 2 * k, y0:y1, x0:x1] = offsets[k][:, None, None]
                    mask[1 + k, y0:y1, x0:x1] = 1.0
        return (np.ascontiguousarray(x[..., ::-1].transpose(2, 0, 1), dtype=np.float32) / 255.0, target,
                mask if self.pose else mask[0])
