"""Worker-to-machine proximity: the excavator as capsules (arm links) and boxes (house, tracks).

The machine is the shared kinematic model posed by joint angles (from markers, images or LiDAR); the worker is
the shared 18-joint skeleton (from the ergonomics stage). Point-to-capsule and point-to-box distances are closed
form and vectorised here: no collision library is needed for these primitives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitepose.core.kinematics import MachineGeometry, forward_kinematics
from sitepose.core.skeleton import JOINTS
from sitepose.core.transforms import RigidTransform
from sitepose.errors import InputError

__all__ = ["MachineShape", "ProximityResult", "machine_shape", "proximity", "zone_for"]

PARTS = ("boom", "stick", "bucket", "house", "tracks")


@dataclass(frozen=True)
class MachineShape:
    """Capsules (segment ends (3, 2, 3) and radii (3,)) for boom, stick, bucket; boxes for house and tracks.

    Boxes are (centre (3,), axes (3, 3) as columns, half sizes (3,)) in the world frame.
    """

    segments_m: np.ndarray
    radii_m: np.ndarray
    boxes: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]


def machine_shape(geometry: MachineGeometry, q, world_from_machine: RigidTransform | None = None) -> MachineShape:
    """Collision shape of a machine at joint angles ``q`` (4,) rad, in the world frame."""
    w = world_from_machine or RigidTransform.identity("world")
    kp = w.apply(forward_kinematics(geometry, q))
    body = geometry.body.to_dict()
    segs = np.stack([kp[0:2], kp[1:3], kp[2:4]])
    radii = np.array([body["link_width_m"] / 2, body["link_width_m"] / 2, body["bucket_width_m"] / 2])
    c, s = np.cos(q[0]), np.sin(q[0])
    house_axes = w.rotation @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    th, hh = body["track_height_m"], body["house_height_m"]
    house = (w.apply([0, 0, th + hh / 2]), house_axes,
             np.array([body["house_length_m"] / 2, body["house_width_m"] / 2, hh / 2]))
    tracks = (w.apply([0, 0, th / 2]), w.rotation, np.array([body["track_length_m"] / 2, body["track_width_m"] / 2,
                                                              th / 2]))
    return MachineShape(segs, radii, (house, tracks))


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0, 1)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def _point_box_distance(p: np.ndarray, centre: np.ndarray, axes: np.ndarray, half: np.ndarray) -> np.ndarray:
    local = (p - centre) @ axes
    outside = np.maximum(np.abs(local) - half, 0)
    inside = np.minimum(np.max(np.abs(local) - half, axis=-1), 0)
    return np.linalg.norm(outside, axis=-1) + inside


@dataclass(frozen=True)
class ProximityResult:
    """Clearance (m, negative inside) between a worker and a machine, the closest joint and machine part, a zone."""

    distance_m: float
    joint: str
    part: str
    zone: str

    def to_dict(self) -> dict:
        return {"distance_m": self.distance_m, "joint": self.joint, "part": self.part, "zone": self.zone}


def zone_for(distance_m: float, danger_m: float = 1.0, warning_m: float = 3.0) -> str:
    """``danger`` within ``danger_m`` of the machine's surface, ``warning`` within ``warning_m``, else ``safe``."""
    return "danger" if distance_m < danger_m else "warning" if distance_m < warning_m else "safe"


def proximity(joints_m, shape: MachineShape, danger_m: float = 1.0, warning_m: float = 3.0) -> ProximityResult:
    """Clearance from the observed (finite) joints of one worker (18, 3) to the machine's surface."""
    j = np.asarray(joints_m, dtype=float)
    if j.shape != (len(JOINTS), 3):
        raise InputError(f"joints_m: expected shape (18, 3), got {j.shape}")
    ok = np.all(np.isfinite(j), axis=1)
    if not ok.any():
        raise InputError("joints_m: no finite joint to measure from")
    d = np.full((len(PARTS), len(JOINTS)), np.inf)
    for k in range(3):
        d[k, ok] = _point_segment_distance(j[ok], *shape.segments_m[k]) - shape.radii_m[k]
    for k, box in enumerate(shape.boxes):
        d[3 + k, ok] = _point_box_distance(j[ok], *box)
    part, joint = np.unravel_index(np.argmin(d), d.shape)
    dist = float(d[part, joint])
    return ProximityResult(dist, JOINTS[joint], PARTS[part], zone_for(dist, danger_m, warning_m))
