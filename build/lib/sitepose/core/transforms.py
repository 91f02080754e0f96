"""Rigid transforms that carry the names of their frames.

``world_from_camera`` maps points given in the camera frame into the world frame; composing
``a_from_b @ b_from_c`` gives ``a_from_c`` and a mismatch of frame names is an error.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sitepose.core.rotations import is_rotation
from sitepose.errors import InputError

__all__ = ["RigidTransform", "look_at"]


@dataclass(frozen=True)
class RigidTransform:
    """``to_frame``-from-``from_frame`` rigid transform: ``p_to = rotation @ p_from + translation_m``."""

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    to_frame: str = "world"
    from_frame: str = "body"

    def __post_init__(self) -> None:
        r = np.asarray(self.rotation, dtype=float)
        t = np.asarray(self.translation_m, dtype=float).reshape(-1)
        if r.shape != (3, 3) or not is_rotation(r, atol=1e-6):
            raise InputError(f"rotation: must be a 3x3 rotation matrix, got shape {r.shape}")
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise InputError(f"translation_m: must be 3 finite numbers, got {t.tolist()}")
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation_m", t)

    @classmethod
    def from_matrix(cls, matrix, to_frame: str = "world", from_frame: str = "body") -> RigidTransform:
        m = np.asarray(matrix, dtype=float)
        if m.shape != (4, 4):
            raise InputError(f"matrix: expected shape (4, 4), got {m.shape}")
        return cls(m[:3, :3], m[:3, 3], to_frame, from_frame)

    @classmethod
    def identity(cls, frame: str = "world") -> RigidTransform:
        return cls(np.eye(3), np.zeros(3), frame, frame)

    def as_matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation_m
        return m

    def apply(self, points_m) -> np.ndarray:
        """Map points (..., 3) from ``from_frame`` into ``to_frame``."""
        p = np.asarray(points_m, dtype=float)
        return p @ self.rotation.T + self.translation_m

    def apply_vector(self, vectors) -> np.ndarray:
        """Rotate direction vectors (..., 3) without translating them."""
        return np.asarray(vectors, dtype=float) @ self.rotation.T

    def inverse(self) -> RigidTransform:
        r_t = self.rotation.T
        return RigidTransform(r_t, -r_t @ self.translation_m, self.from_frame, self.to_frame)

    def __matmul__(self, other: RigidTransform) -> RigidTransform:
        if self.from_frame != other.to_frame:
            raise InputError(
                f"compose: {self.to_frame}_from_{self.from_frame} @ {other.to_frame}_from_{other.from_frame}"
                " does not chain"
            )
        return RigidTransform(
            self.rotation @ other.rotation,
            self.rotation @ other.translation_m + self.translation_m,
            self.to_frame,
            other.from_frame,
        )


def look_at(eye_m, target_m, up=(0.0, 0.0, 1.0), world: str = "world", camera: str = "camera") -> RigidTransform:
    """``world_from_camera`` for an OpenCV camera (x right, y down, z forward) at ``eye_m`` looking at ``target_m``."""
    eye = np.asarray(eye_m, dtype=float)
    z = np.asarray(target_m, dtype=float) - eye
    if np.linalg.norm(z) < 1e-12:
        raise InputError("look_at: eye and target coincide")
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))
    if np.linalg.norm(x) < 1e-9:
        raise InputError("look_at: viewing direction is parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return RigidTransform(np.column_stack([x, y, z]), eye, world, camera)
