"""Gaussian heatmap targets, sub-pixel decoding, and the affine maps between images, crops and heatmaps.

References
----------
Newell A., Yang K., Deng J. (2016), Stacked Hourglass Networks for Human Pose Estimation, ECCV (Gaussian targets).
Zhang F., Zhu X., Dai H., Ye M., Zhu C. (2020), Distribution-Aware Coordinate Representation for Human Pose
Estimation, CVPR (sub-pixel decoding from the log-heatmap's local quadratic).
"""

from __future__ import annotations

import cv2
import numpy as np

from sitepose.errors import InputError

__all__ = ["crop_transform", "decode_heatmaps", "gaussian_targets", "transform_points"]


def gaussian_targets(points_px, visible, size_px: int, sigma_px: float) -> np.ndarray:
    """Heatmaps (K, size, size) float32 with a unit-peak Gaussian at each visible point (heatmap pixels).

    ``points_px`` (K, 2) are in the heatmap's OpenCV pixel convention; an invisible point or one outside the map
    gives an all-zero map.
    """
    p = np.asarray(points_px, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(f"points_px: expected shape (K, 2), got {p.shape}")
    if not sigma_px > 0:
        raise InputError(f"sigma_px: must be > 0, got {sigma_px}")
    vis = np.asarray(visible, dtype=bool).reshape(len(p))
    grid = np.arange(size_px, dtype=np.float32)
    out = np.zeros((len(p), size_px, size_px), np.float32)
    for k in range(len(p)):
        x, y = p[k]
        if not vis[k] or not np.isfinite([x, y]).all() or not (-3 * sigma_px < x < size_px + 3 * sigma_px
                                                                 and -3 * sigma_px < y < size_px + 3 * sigma_px):
            continue
        gx = np.exp(-((grid - x) ** 2) / (2 * sigma_px**2))
        gy = np.exp(-((grid - y) ** 2) / (2 * sigma_px**2))
        out[k] = gy[:, None] * gx[None, :]
    return out


def decode_heatmaps(heatmaps) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel peak of each heatmap: points (..., K, 2) in heatmap pixels and confidences (..., K).

    The integer argmax is refined by a quadratic through the log of the peak and its neighbours along each axis,
    which is exact for a Gaussian peak (the DARK idea, per axis). The confidence is the peak value.
    """
    h = np.asarray(heatmaps, dtype=np.float64)
    if h.ndim < 3:
        raise InputError(f"heatmaps: expected shape (..., K, H, W), got {h.shape}")
    lead, (hh, ww) = h.shape[:-2], h.shape[-2:]
    flat = h.reshape(-1, hh, ww)
    idx = flat.reshape(len(flat), -1).argmax(axis=1)
    iy, ix = np.divmod(idx, ww)
    n = np.arange(len(flat))
    conf = flat[n, iy, ix]
    eps = 1e-10

    def offset(m1, m0, p1):
        # Vertex of the parabola through (-1, log m1), (0, log m0), (1, log p1).
        l1, l0, r1 = (np.log(np.maximum(v, eps)) for v in (m1, m0, p1))
        den = l1 - 2 * l0 + r1
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.where(den < -1e-12, 0.5 * (l1 - r1) / den, 0.0)
        return np.clip(d, -0.5, 0.5)

    x = ix.astype(float)
    y = iy.astype(float)
    inner_x = (ix > 0) & (ix < ww - 1)
    inner_y = (iy > 0) & (iy < hh - 1)
    ok = conf > 0
    sx = np.clip(ix, 1, ww - 2)
    sy = np.clip(iy, 1, hh - 2)
    dx = offset(flat[n, iy, sx - 1], flat[n, iy, sx], flat[n, iy, sx + 1])
    dy = offset(flat[n, sy - 1, ix], flat[n, sy, ix], flat[n, sy + 1, ix])
    x = x + np.where(inner_x & ok, dx, 0.0)
    y = y + np.where(inner_y & ok, dy, 0.0)
    return np.stack([x, y], -1).reshape(*lead, 2), conf.reshape(lead)


def crop_transform(center_px, side_px: float, out_px: int, rotation_deg: float = 0.0,
                   flip: bool = False) -> np.ndarray:
    """2x3 affine (OpenCV convention) mapping image pixels into a square crop of ``out_px``.

    The crop covers a square of ``side_px`` image pixels centred on ``center_px``, rotated by ``rotation_deg``
    (counter-clockwise in the image) and mirrored left-right when ``flip``.
    """
    if not side_px > 0:
        raise InputError(f"side_px: must be > 0, got {side_px}")
    cx, cy = (float(v) for v in np.asarray(center_px, float).reshape(2))
    s = out_px / side_px
    a = np.radians(rotation_deg)
    rot = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]]) * s
    if flip:
        rot[0] *= -1
    c_out = np.array([(out_px - 1) / 2, (out_px - 1) / 2])
    t = c_out - rot @ np.array([cx, cy])
    return np.hstack([rot, t[:, None]])


def transform_points(affine, points_px) -> np.ndarray:
    """Apply a 2x3 affine to points (..., 2)."""
    m = np.asarray(affine, float)
    p = np.asarray(points_px, float)
    return p @ m[:, :2].T + m[:, 2]


def invert_affine(affine) -> np.ndarray:
    """Inverse of a 2x3 affine."""
    return cv2.invertAffineTransform(np.asarray(affine, float))


def heatmap_from_input(input_px: int, heatmap_px: int) -> np.ndarray:
    """2x3 affine from input-crop pixels to heatmap pixels (pixel-centre convention kept)."""
    f = heatmap_px / input_px
    return np.array([[f, 0, 0.5 * f - 0.5], [0, f, 0.5 * f - 0.5]])
