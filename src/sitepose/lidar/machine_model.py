"""The excavator as a set of oriented boxes (tracks, house, cab, boom, stick, bucket or gripper fingers).

One shape model serves the simulator (meshes to ray-cast) and the estimator (the surface that points are fitted
to), posed by :func:`sitepose.core.kinematics.forward_kinematics`. Frames: world (scan) frame, z up; the machine
stands on the plane z = ``base_m[2]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np

from sitepose.core.kinematics import MachineGeometry, forward_kinematics
from sitepose.lidar.kernels import box_distances, pose_boxes

__all__ = ["BODY_PARTS", "SUPERSTRUCTURE", "BoxSet", "box_dims", "default_machine", "end_effector_point",
           "machine_boxes", "machine_boxes_batch", "signed_distance_boxes"]

BODY_PARTS = ("track", "house", "cab")
# The machine body that d3 measures to: the superstructure the tool can strike (house and cab).
SUPERSTRUCTURE = ("house", "cab")


@lru_cache(maxsize=1)
def default_machine() -> MachineGeometry:
    """The study-sized compact excavator shipped with the LiDAR stage (``models/small_excavator.yaml``)."""
    from sitepose.io.machines import load_machine

    return load_machine(str(resources.files("sitepose.lidar") / "models" / "small_excavator.yaml"))

@dataclass(frozen=True)
class BoxSet:
    """``B`` oriented boxes: centres (B, 3), rotations (B, 3, 3) whose columns are the box axes, half sizes (B, 3)."""

    centers_m: np.ndarray
    rotations: np.ndarray
    half_m: np.ndarray
    names: tuple

    def subset(self, names) -> BoxSet:
        idx = [i for i, n in enumerate(self.names) if n in names]
        return BoxSet(self.centers_m[idx], self.rotations[idx], self.half_m[idx], tuple(self.names[i] for i in idx))


def _set_yaw(rots: np.ndarray, c: np.ndarray, s: np.ndarray) -> None:
    """Fill rotations (K, 3, 3) about z with cosines ``c`` and sines ``s`` (K,)."""
    rots[:, 0, 0] = c
    rots[:, 0, 1] = -s
    rots[:, 1, 0] = s
    rots[:, 1, 1] = c
    rots[:, 2, 2] = 1.0


def box_dims(geometry: MachineGeometry, tool: str = "bucket") -> tuple[np.ndarray, np.ndarray, tuple]:
    """What poses the boxes of a machine: ``dims`` of :func:`sitepose.lidar.kernels.pose_boxes`, the boxes' half
    sizes (B, 3) and their names."""
    b = geometry.body   # typed attributes: a dict of the body per call cost 5 ms an update (175 calls)
    grip = tool == "gripper"
    names = ("track", "house", "cab", "boom", "stick", *(("finger_a", "finger_b") if grip else ("bucket",)))
    th, hh, ch = b.track_height_m, b.house_height_m, b.cab_height_m
    hl, hw = b.house_length_m, b.house_width_m
    cab_l, cab_w = 0.45 * hl, 0.42 * hw
    lw = b.link_width_m
    l1, l2, l3 = (float(x) for x in geometry.lengths_m)
    halves = [[b.track_length_m / 2, b.track_width_m / 2, th / 2], [hl / 2, hw / 2, hh / 2],
              [cab_l / 2, cab_w / 2, ch / 2], [l1 / 2, lw / 2, 0.65 * lw], [l2 / 2, lw / 2, lw / 2]]
    halves += ([[l3 / 2, 0.3 * b.bucket_width_m, 0.06]] * 2 if grip
               else [[l3 / 2, b.bucket_width_m / 2, 0.225 * geometry.bucket_m]])
    dims = np.array([th, hh, ch, hl, hw, cab_l, cab_w, geometry.boom_foot_x_m, geometry.boom_foot_z_m, l1, l2, l3])
    return dims, np.array(halves), names


def machine_boxes_batch(geometry: MachineGeometry, base_m, track_yaw_rad, q, tool: str = "bucket",
                        opening_rad=0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple]:
    """Boxes of ``K`` poses at once: centres (K, B, 3), rotations (K, B, 3, 3), half sizes (K, B, 3), names.

    ``base_m`` (K, 3), ``track_yaw_rad`` (K,), ``q`` (K, 4), ``opening_rad`` (K,) or scalar. The links follow
    :func:`sitepose.core.kinematics.forward_kinematics` in the arm plane placed along the heading; each link box's
    axes are (along the link, across the arm plane, the link's normal in the arm plane), written in closed form
    (this is evaluated a few hundred times per update by the machine fit).
    """
    base = np.asarray(base_m, float).reshape(-1, 3)
    q = np.asarray(q, float).reshape(-1, 4)
    k = len(q)
    psi = np.broadcast_to(np.asarray(track_yaw_rad, float), (k,))
    opening = np.broadcast_to(np.asarray(opening_rad, float), (k,))
    dims, halves, names = box_dims(geometry, tool)
    centers, rots = pose_boxes(np.ascontiguousarray(base), np.ascontiguousarray(psi, dtype=float),
                               np.ascontiguousarray(q), np.ascontiguousarray(opening, dtype=float),
                               tool == "gripper", dims)
    return centers, rots, np.broadcast_to(halves, (k, len(names), 3)), names


def machine_boxes(geometry: MachineGeometry, base_m, track_yaw_rad: float, q, tool: str = "bucket",
                  opening_rad: float = 0.0) -> BoxSet:
    """Boxes of one machine posed in the world.

    Parameters
    ----------
    base_m : (3,) swing axis at ground level, world frame.
    track_yaw_rad : heading of the tracks (the machine frame's x at zero swing).
    q : (4,) relative joint angles (swing, boom, stick, bucket), rad.
    tool : "bucket" or "gripper"; ``opening_rad`` is the angle between the gripper's two fingers.
    """
    c, r, h, names = machine_boxes_batch(geometry, np.asarray(base_m, float)[None], np.array([track_yaw_rad]),
                                         np.asarray(q, float)[None], tool, np.array([opening_rad]))
    return BoxSet(c[0], r[0], h[0], names)


def end_effector_point(geometry: MachineGeometry, base_m, track_yaw_rad: float, q, tool: str = "bucket",
                       opening_rad: float = 0.0) -> np.ndarray:
    """The end effector's reference point (3,), world: the bucket tip, or the midpoint of the gripper's finger tips."""
    c, s = np.cos(track_yaw_rad), np.sin(track_yaw_rad)
    kp = np.asarray(base_m, float) + forward_kinematics(geometry, np.asarray(q, float)) @ np.array(
        [[c, s, 0], [-s, c, 0], [0, 0, 1.0]])
    if tool == "gripper":
        return kp[2] + np.cos(opening_rad / 2) * (kp[3] - kp[2])
    return kp[3]


def signed_distance_boxes(points_m: np.ndarray, boxes: BoxSet) -> np.ndarray:
    """Signed distance (B, N) from each point to each box surface (negative inside), m."""
    p = np.ascontiguousarray(np.asarray(points_m, float).reshape(-1, 3))
    c = np.ascontiguousarray(np.asarray(boxes.centers_m, float).reshape(1, -1, 3))
    r = np.ascontiguousarray(np.asarray(boxes.rotations, float).reshape(1, -1, 3, 3))
    h = np.ascontiguousarray(np.asarray(boxes.half_m, float).reshape(1, -1, 3))
    return box_distances(p, c, r, h, True)[0]
