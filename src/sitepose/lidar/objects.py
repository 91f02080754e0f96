"""Target assets: centroid, yaw and size from the minimum-area box of the convex hull; distances d1, d2, d3.

References
----------
Freeman H., Shapira R. (1975), Determining the minimum-area encasing rectangle for an arbitrary closed curve,
Comm. ACM 18(7):409-413 (the rectangle has a side on the convex hull; OpenCV's ``minAreaRect`` implements it).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sitepose.core.poses import jsonable
from sitepose.errors import InputError

__all__ = ["TargetEstimate", "distance_to_plane", "estimate_target", "point_to_points", "top_face_only"]


@dataclass(frozen=True)
class TargetEstimate:
    """A target on the ground: box centre (3,), yaw of its long side (deg, in [-90, 90)), size (l, w, h) m."""

    centroid_m: np.ndarray
    yaw_deg: float
    size_m: np.ndarray
    n_points: int

    def to_dict(self) -> dict:
        return jsonable({"centroid_m": self.centroid_m, "yaw_deg": self.yaw_deg, "size_m": self.size_m,
                         "n_points": self.n_points})


def estimate_target(points_m, heights_m) -> TargetEstimate:
    """Box of one target from its points (N, 3) and their heights above the ground (N,).

    The footprint is the minimum-area rectangle of the points' convex hull seen from above (OpenCV); the height
    is the highest point above the ground, and the centre sits half that height above the ground under the
    rectangle's centre.
    """
    p = np.asarray(points_m, float)
    h = np.asarray(heights_m, float)
    if p.ndim != 2 or p.shape[1] < 3 or len(p) < 3 or h.shape != (len(p),):
        raise InputError(f"target points: need (N>=3, 3) points and (N,) heights, got {p.shape} and {h.shape}")
    hull = cv2.convexHull(p[:, :2].astype(np.float32))
    (cx, cy), (w, l_), ang = cv2.minAreaRect(hull)
    length, width, yaw = (w, l_, ang) if w >= l_ else (l_, w, ang + 90.0)
    yaw = (yaw + 90.0) % 180.0 - 90.0
    height = float(max(h.max(), 0.0))
    ground_z = float(np.median(p[:, 2] - h))
    return TargetEstimate(np.array([cx, cy, ground_z + height / 2]), float(yaw),
                          np.array([length, width, height]), len(p))


def top_face_only(heights_m, points_m, ground_points_m, scanner_xy_m=(0.0, 0.0), *, flat_m: float = 0.1,
                  max_top_m: float = 1.3) -> bool:
    """Whether a cluster is an object's top face seen alone because its sides lie below the scanner's lowest beam:
    flat (height spread under ``flat_m``), lower than ``max_top_m``, and nearer the scanner (median horizontal
    range) than the nearest ground return (``ground_points_m`` (M, 3); the ground there is out of view too)."""
    h = np.asarray(heights_m, float)
    g = np.asarray(ground_points_m, float).reshape(-1, 3)
    if len(h) == 0 or len(g) == 0 or np.ptp(h) >= flat_m or h.max() >= max_top_m:
        return False
    xy = np.asarray(scanner_xy_m, float)
    r = np.hypot(*(np.asarray(points_m, float)[:, :2] - xy).T)
    return bool(np.median(r) < np.hypot(*(g[:, :2] - xy).T).min())


def point_to_points(point_m, points_m) -> float:
    """Distance from a point (3,) to the nearest of points (N, 3); NaN when there are none."""
    pts = np.asarray(points_m, float).reshape(-1, 3)
    if len(pts) == 0:
        return float("nan")
    return float(np.sqrt(((pts - np.asarray(point_m, float)) ** 2).sum(1).min()))


def distance_to_plane(point_m, normal, offset_m: float) -> float:
    """Signed distance of a point above the plane ``normal . x = offset_m``."""
    n = np.asarray(normal, float)
    return float(np.asarray(point_m, float) @ n / np.linalg.norm(n) - offset_m)
