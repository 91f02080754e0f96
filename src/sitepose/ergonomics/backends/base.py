"""What a 3D pose backend returns for one person in one frame, and the world-frame conversion of camera axes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PersonPose3D", "camera_to_world_level"]


@dataclass(frozen=True)
class PersonPose3D:
    """One person: 18 joints (m, z-up world frame, root at the pelvis), 2D joints (px), per-joint confidence, box.

    ``joints_m`` and ``keypoints_px`` follow :data:`sitepose.core.skeleton.JOINTS`; NaN where undefined.
    ``box_px`` is (x0, y0, x1, y1).
    """

    joints_m: np.ndarray
    keypoints_px: np.ndarray
    confidence: np.ndarray
    box_px: tuple
    track_id: int = 0
    keypoints_pred_px: np.ndarray | None = None  # the model's 2D of every joint, seen or not (for 2D-to-3D lifting)


def camera_to_world_level(points_cam, pitch_down_deg: float = 0.0) -> np.ndarray:
    """Camera-axis points (x right, y down, z away from the camera) to a z-up world frame (x away, y left).

    ``pitch_down_deg``: how far the camera looks below the horizon (0 for a level camera); the camera is assumed
    to have no roll.
    """
    p = np.asarray(points_cam, dtype=float)
    a = np.radians(pitch_down_deg)
    # undo the pitch: rotate about the camera x axis so that y is the gravity direction (a camera looking down sees
    # world up as (0, -cos a, -sin a): up leans away from its optical axis)
    c, s = np.cos(a), np.sin(a)
    y = c * p[..., 1] + s * p[..., 2]
    z = -s * p[..., 1] + c * p[..., 2]
    return np.stack([z, -p[..., 0], -y], axis=-1)


def camera_to_world_rotated(points_cam, world_from_camera_rot) -> np.ndarray:
    """Camera-axis points to the same z-up frame as :func:`camera_to_world_level` (x away from the camera along
    the ground, y left), through a measured camera rotation (3 x 3, world z up, e.g. ``sitepose markers
    ground-pose``): pitch and roll both undone."""
    R = np.asarray(world_from_camera_rot, float)
    w = np.asarray(points_cam, float) @ R.T
    heading = np.arctan2(R[1, 2], R[0, 2])          # the optical axis's direction along the ground
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([c * w[..., 0] + s * w[..., 1], -s * w[..., 0] + c * w[..., 1], w[..., 2]], axis=-1)


def to_level_world(points_cam, pitch_down_deg: float = 0.0, world_from_camera_rot=None) -> np.ndarray:
    """Camera-axis points to the level z-up frame of :class:`PersonPose3D`: through a measured camera rotation
    (:func:`camera_to_world_rotated`, pitch and roll) where there is one, else through the pitch alone."""
    if world_from_camera_rot is not None:
        return camera_to_world_rotated(points_cam, world_from_camera_rot)
    return camera_to_world_level(points_cam, pitch_down_deg)
