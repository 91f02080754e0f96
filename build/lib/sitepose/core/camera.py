"""Pinhole camera with OpenCV's distortion model; OpenCV pixel convention (pixel centres on integers)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sitepose.errors import InputError

__all__ = ["PinholeCamera"]


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics ``fx, fy, cx, cy`` in px, image size in px, OpenCV distortion ``(k1, k2, p1, p2[, k3...])``."""

    fx: float
    fy: float
    cx: float
    cy: float
    width_px: int = 0
    height_px: int = 0
    dist: tuple[float, ...] = field(default=())

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{name}: must be > 0, got {v}")
        if len(self.dist) not in (0, 4, 5, 8, 12, 14):
            raise InputError(f"dist: expected 0, 4, 5, 8, 12 or 14 coefficients, got {len(self.dist)}")
        object.__setattr__(self, "dist", tuple(float(d) for d in self.dist))

    @classmethod
    def from_fov(cls, width_px: int, height_px: int, hfov_deg: float) -> PinholeCamera:
        """Square-pixel camera with the principal point at the image centre and horizontal FOV ``hfov_deg``."""
        f = 0.5 * width_px / np.tan(np.radians(hfov_deg) / 2)
        return cls(f, f, (width_px - 1) / 2, (height_px - 1) / 2, width_px, height_px)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def dist_array(self) -> np.ndarray:
        return np.asarray(self.dist if self.dist else np.zeros(5), dtype=float)

    @property
    def distorted(self) -> bool:
        return any(d != 0 for d in self.dist)

    def scaled(self, factor: float) -> PinholeCamera:
        """The same camera for an image resized by ``factor`` (pixel-centre convention kept)."""
        return PinholeCamera(
            self.fx * factor, self.fy * factor, (self.cx + 0.5) * factor - 0.5, (self.cy + 0.5) * factor - 0.5,
            round(self.width_px * factor), round(self.height_px * factor), self.dist,
        )

    def project(self, points_cam_m) -> np.ndarray:
        """Project camera-frame points (..., 3) to pixels (..., 2). Points behind the camera give NaN."""
        p = np.asarray(points_cam_m, dtype=float)
        shape = p.shape[:-1]
        flat = p.reshape(-1, 3)
        out = np.full((flat.shape[0], 2), np.nan)
        front = flat[:, 2] > 1e-9
        if np.any(front):
            if self.distorted:
                import cv2  # only distortion needs OpenCV; core stays NumPy/SciPy at import

                uv, _ = cv2.projectPoints(flat[front], np.zeros(3), np.zeros(3), self.K, self.dist_array)
                out[front] = uv.reshape(-1, 2)
            else:
                q = flat[front]
                out[front, 0] = self.fx * q[:, 0] / q[:, 2] + self.cx
                out[front, 1] = self.fy * q[:, 1] / q[:, 2] + self.cy
        return out.reshape(*shape, 2)

    def unproject(self, pixels_px, depth_m=1.0) -> np.ndarray:
        """Camera-frame points (..., 3) at z = ``depth_m`` for pixels (..., 2), distortion removed."""
        uv = np.asarray(pixels_px, dtype=float)
        shape = uv.shape[:-1]
        flat = uv.reshape(-1, 2)
        if self.distorted:
            import cv2  # only distortion needs OpenCV

            n = cv2.undistortPoints(flat.reshape(-1, 1, 2), self.K, self.dist_array).reshape(-1, 2)
        else:
            n = np.column_stack([(flat[:, 0] - self.cx) / self.fx, (flat[:, 1] - self.cy) / self.fy])
        rays = np.column_stack([n, np.ones(len(n))]).reshape(*shape, 3)
        return rays * np.asarray(depth_m, dtype=float)[..., None]

    def to_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "width_px": self.width_px, "height_px": self.height_px, "dist": list(self.dist)}

    @classmethod
    def from_dict(cls, d: dict) -> PinholeCamera:
        return cls(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]),
                   int(d.get("width_px", 0)), int(d.get("height_px", 0)), tuple(d.get("dist", ())))
