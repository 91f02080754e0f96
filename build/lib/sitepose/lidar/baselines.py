"""Baselines of the study's Table 2: simple least-squares line fitting, and ICP of an end-effector model.

Both start from the same segmented machine points as the main estimator; distances use the same definitions
(d1 to the nearest target point, d2 to the local ground plane, d3 to the machine body, here the points of the
house and cab).

References
----------
Besl P.J., McKay N.D. (1992), A method for registration of 3-D shapes, IEEE PAMI 14(2):239-256 (ICP; Open3D's
``registration_icp`` is used).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitepose.core.kinematics import MachineGeometry
from sitepose.errors import InputError
from sitepose.lidar.excavator import ground_frame

__all__ = ["BaselineEstimate", "icp_end_effector", "icp_register", "line_fit_end_effector", "tool_model_points"]


@dataclass(frozen=True)
class BaselineEstimate:
    end_effector_m: np.ndarray
    base_m: np.ndarray
    body_points_m: np.ndarray
    direction: np.ndarray
    reason: str = ""

    def __bool__(self) -> bool:
        return not self.reason


def _split(points_m, geometry, normal, offset):
    r_g, o_g = ground_frame(normal, offset)
    pg = (np.asarray(points_m, float) - o_g) @ r_g.T
    b = geometry.body
    body_top = b.track_height_m + b.house_height_m
    low = pg[pg[:, 2] < body_top]
    base = np.median((low if len(low) >= 5 else pg)[:, :2], axis=0)
    rad = np.hypot(*(pg[:, :2] - base).T)
    reach_body = 0.5 * np.hypot(b.track_length_m, b.track_width_m)
    arm = rad > reach_body + 0.2
    body = ~arm & (pg[:, 2] > b.track_height_m + 0.05)     # house and cab, as d3 measures
    return r_g, o_g, pg, base, arm, body


def line_fit_end_effector(points_m, geometry: MachineGeometry, normal=(0, 0, 1), offset_m=0.0) -> BaselineEstimate:
    """The arm as one least-squares 3D line (SVD) through the points beyond the body; the end effector is the
    outermost point of the arm projected on that line."""
    r_g, o_g, pg, base, arm, body = _split(points_m, geometry, normal, offset_m)
    if arm.sum() < 5:
        return BaselineEstimate(np.full(3, np.nan), np.full(3, np.nan), np.zeros((0, 3)), np.full(3, np.nan),
                                "line fit: fewer than 5 arm points")
    a = pg[arm]
    c = a.mean(0)
    _, _, vt = np.linalg.svd(a - c, full_matrices=False)
    d = vt[0]
    if (c[:2] - base) @ d[:2] < 0:
        d = -d
    t = (a - c) @ d
    ee_g = c + t.max() * d
    to_scan = r_g.T
    return BaselineEstimate(to_scan @ ee_g + o_g, to_scan @ np.r_[base, 0.0] + o_g,
                            pg[body] @ r_g + o_g, to_scan @ d)


def tool_model_points(geometry: MachineGeometry, spacing_m: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Surface points of the bucket box in its own frame (x from the stick pin to the tip), and the tip (3,)."""
    b = geometry.body
    half = np.array([geometry.bucket_m / 2, b.bucket_width_m / 2, 0.45 * geometry.bucket_m / 2])
    g = [np.arange(-h, h + 1e-9, spacing_m) for h in half]
    pts = []
    for axis in range(3):
        others = [i for i in range(3) if i != axis]
        u, v = np.meshgrid(g[others[0]], g[others[1]], indexing="ij")
        for sign in (-1, 1):
            p = np.zeros((u.size, 3))
            p[:, axis] = sign * half[axis]
            p[:, others[0]], p[:, others[1]] = u.ravel(), v.ravel()
            pts.append(p)
    model = np.concatenate(pts) + [half[0], 0, 0]
    return model, np.array([geometry.bucket_m, 0.0, 0.0])


def icp_register(source_m, target_m, init=None, max_distance_m: float = 0.5, iterations: int = 50,
                 point_to_plane: bool = False, normal_radius_m: float = 1.0) -> dict:
    """Open3D ICP of ``source_m`` onto ``target_m`` (point to point, or point to plane with target normals from
    ``normal_radius_m`` neighbourhoods); returns the 4x4 ``transform`` (target from source), fitness, rmse."""
    import open3d as o3d

    s, t = np.asarray(source_m, float), np.asarray(target_m, float)
    if s.ndim != 2 or s.shape[1] != 3 or t.ndim != 2 or t.shape[1] != 3 or len(s) < 3 or len(t) < 3:
        raise InputError(f"icp: need (N>=3, 3) source and target points, got {s.shape} and {t.shape}")
    ps, pt = o3d.geometry.PointCloud(), o3d.geometry.PointCloud()
    ps.points, pt.points = o3d.utility.Vector3dVector(s), o3d.utility.Vector3dVector(t)
    reg = o3d.pipelines.registration
    if point_to_plane:
        pt.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius_m, max_nn=30))
    res = reg.registration_icp(
        ps, pt, max_distance_m, np.eye(4) if init is None else np.asarray(init, float),
        reg.TransformationEstimationPointToPlane() if point_to_plane else reg.TransformationEstimationPointToPoint(),
        reg.ICPConvergenceCriteria(max_iteration=iterations))
    return {"transform": np.asarray(res.transformation), "fitness": float(res.fitness),
            "rmse_m": float(res.inlier_rmse)}


def icp_end_effector(points_m, geometry: MachineGeometry, normal=(0, 0, 1), offset_m=0.0) -> BaselineEstimate:
    """A bucket model placed at the line fit's end, along its line, then refined by ICP on the nearby points."""
    line = line_fit_end_effector(points_m, geometry, normal, offset_m)
    if not line:
        return line
    model, tip = tool_model_points(geometry)
    d = line.direction / np.linalg.norm(line.direction)
    side = np.cross([0, 0, 1.0], d)
    side = side / max(np.linalg.norm(side), 1e-9)
    rot = np.stack([d, side, np.cross(d, side)], 1)
    init = np.eye(4)
    init[:3, :3] = rot
    init[:3, 3] = line.end_effector_m - rot @ tip
    p = np.asarray(points_m, float)
    near = p[np.linalg.norm(p - line.end_effector_m, axis=1) < 1.5 * geometry.bucket_m + 0.5]
    if len(near) < 10:
        return line
    t = icp_register(model, near, init, max_distance_m=0.3)["transform"]
    ee = t[:3, :3] @ tip + t[:3, 3]
    return BaselineEstimate(ee, line.base_m, line.body_points_m, line.direction)


