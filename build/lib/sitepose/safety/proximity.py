"""Worker-to-machine proximity: the excavator as capsules (arm links) and boxes (house, tracks, cab).

The machine is the shared kinematic model posed by joint angles (from markers, images or LiDAR); the worker is
the shared 18-joint skeleton (from the ergonomics stage). Point-to-capsule and point-to-box distances are closed
form and vectorised here: no collision library is needed for these primitives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitepose.core.kinematics import MachineGeometry, forward_kinematics
from sitepose.core.shapes import body_boxes
from sitepose.core.skeleton import JOINTS
from sitepose.core.transforms import RigidTransform
from sitepose.errors import InputError

__all__ = ["MachineShape", "ProximityResult", "machine_shape", "proximity", "zone_for"]

PARTS = ("boom", "stick", "bucket", "house", "tracks", "cab")


@dataclass(frozen=True)
class MachineShape:
    """Capsules (segment ends (3, 2, 3) and radii (3,)) for boom, stick, bucket; boxes for house, tracks and cab.

    Boxes are (centre (3,), axes (3, 3) as columns, half sizes (3,)) in the world frame.
    """

    segments_m: np.ndarray
    radii_m: np.ndarray
    boxes: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]


def machine_shape(geometry: MachineGeometry, q, world_from_machine: RigidTransform | None = None) -> MachineShape:
    """Collision shape of a machine at joint angles ``q`` (4,) rad, in the world frame.

    Built on the machine's boxes (:func:`sitepose.core.shapes.body_boxes`): house, tracks and cab are those boxes;
    each link is the capsule along its box's pin-to-pin axis whose radius is half the larger side of the box's
    cross-section, so the capsule spans the box's width and depth.
    """
    w = world_from_machine or RigidTransform.identity("world")
    kp = w.apply(forward_kinematics(geometry, q))
    boxes = {b.name: b for b in body_boxes(geometry, q)}
    segs = np.stack([kp[0:2], kp[1:3], kp[2:4]])
    radii = np.array([boxes[n].half_m[1:].max() for n in PARTS[:3]])
    world = tuple((w.apply(boxes[n].center_m), w.rotation @ boxes[n].axes, boxes[n].half_m)
                  for n in ("house", "track", "cab"))
    return MachineShape(segs, radii, world)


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
