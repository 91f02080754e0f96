"""3D pose of one machine over a sequence from a fixed camera, with the machine standing still (a dig cycle).

Per-frame fits (:func:`fit_excavator`) leave the machine's position free in every frame, and with four keypoints
the position takes up much of the 2D error. Here the frames share one ground position: a joint robust least-squares
problem over that position and each frame's heading, boom, stick and bucket (started from the per-frame fits and
their median position), then a running median over the frames on the joint angles to drop single-frame errors.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.ndimage import median_filter
from scipy.optimize import least_squares

from sitepose.core.camera import PinholeCamera
from sitepose.core.kinematics import MachineGeometry
from sitepose.core.rotations import wrap_rad
from sitepose.core.transforms import RigidTransform
from sitepose.errors import InputError, check_shape
from sitepose.keypoints.kinematic_fit import KinematicFit, _Reprojection, fit_excavator, keypoints_world

__all__ = ["fit_static_sequence", "link_static_tracks"]


def fit_static_sequence(points_px, camera: PinholeCamera, world_from_camera: RigidTransform,
                        geometry: MachineGeometry, confidences=None, *, median_window: int = 5,
                        ground_z_m: float = 0.0, f_scale_px: float = 3.0,
                        min_confidence: float = 0.05) -> list[KinematicFit]:
    """Fits (one per frame, in order) of a machine that stays where it is while its arm moves.

    ``points_px`` (N, 4, 2) and ``confidences`` (N, 4) are one machine's keypoints in consecutive frames of a fixed
    camera. Frames with fewer than three usable keypoints come back unsuccessful. ``median_window`` frames (odd;
    1: none) smooth heading and joint angles; the position is the shared one.
    """
    uv = check_shape("points_px", points_px, (-1, 4, 2))
    n = len(uv)
    w = np.ones((n, 4)) if confidences is None else check_shape("confidences", confidences, (n, 4))
    if median_window < 1 or median_window % 2 == 0:
        raise InputError(f"median_window: expected an odd number >= 1, got {median_window}")
    single = [fit_excavator(uv[i], camera, world_from_camera, geometry, w[i], ground_z_m=ground_z_m,
                            f_scale_px=f_scale_px, min_confidence=min_confidence) for i in range(n)]
    ok = [i for i in range(n) if single[i].success]
    if not ok:
        return single
    xy0 = np.median([single[i].position_m[:2] for i in ok], axis=0)
    cam_from_world = world_from_camera.inverse()
    probs, x0 = [], [xy0]
    for i in ok:
        probs.append(_Reprojection.of(uv[i], w[i], camera, cam_from_world, geometry, ground_z_m, False,
                                      min_confidence))
        start = fit_excavator(uv[i], camera, world_from_camera, geometry, w[i], ground_z_m=ground_z_m,
                              f_scale_px=f_scale_px, min_confidence=min_confidence, position_prior_m=xy0)
        x0.append(np.concatenate([[start.heading_rad], start.q_rad[1:]]))
    lim_lo = np.concatenate([[-np.inf], np.asarray(geometry.limits.lower_rad)[1:]])
    lim_hi = np.concatenate([[np.inf], np.asarray(geometry.limits.upper_rad)[1:]])
    lo = np.concatenate([[-np.inf, -np.inf], np.tile(lim_lo, len(ok))])
    hi = np.concatenate([[np.inf, np.inf], np.tile(lim_hi, len(ok))])
    x0 = np.clip(np.concatenate(x0), lo + 1e-9, hi - 1e-9)

    def frame_x(x, k):
        return np.concatenate([x[2 + 4 * k:6 + 4 * k], x[:2]])

    def residual(x):
        return np.concatenate([p.residual(frame_x(x, k)) for k, p in enumerate(probs)])

    def jacobian(x):
        # Each frame's rows touch only the shared position and its own four angles.
        blocks, rows, cols, row0 = [], [], [], 0
        for k, p in enumerate(probs):
            j = p.jacobian(frame_x(x, k))
            r = np.arange(row0, row0 + len(j))[:, None]
            c = np.concatenate([[0, 1], np.arange(2 + 4 * k, 6 + 4 * k)])[None, :]
            blocks.append(np.concatenate([j[:, 4:6], j[:, :4]], 1))
            rows.append(np.broadcast_to(r, blocks[-1].shape))
            cols.append(np.broadcast_to(c, blocks[-1].shape))
            row0 += len(j)
        return sparse.csr_matrix((np.concatenate([b.ravel() for b in blocks]),
                                  (np.concatenate([r.ravel() for r in rows]),
                                   np.concatenate([c.ravel() for c in cols]))), shape=(row0, len(x)))

    sol = least_squares(residual, x0, jac=jacobian, bounds=(lo, hi), loss="soft_l1", f_scale=f_scale_px,
                        method="trf", x_scale="jac", max_nfev=200)
    angles = sol.x[2:].reshape(-1, 4).copy()
    if median_window > 1:
        angles[:, 0] = np.unwrap(angles[:, 0])
        angles = median_filter(angles, size=(median_window, 1), mode="nearest")
    pos = np.array([*sol.x[:2], ground_z_m])
    out = list(single)
    for k, i in enumerate(ok):
        heading = float(wrap_rad(angles[k, 0]))
        kw = keypoints_world(geometry, heading, angles[k, 1:], pos)
        x = np.concatenate([[heading], angles[k, 1:], pos[:2]])
        r = probs[k].residual(x)
        q = np.concatenate([[heading], angles[k, 1:]])
        out[i] = KinematicFit(q, heading, 0.0, pos, kw, cam_from_world.apply(kw),
                              float(np.sqrt(np.mean(r**2))), bool(sol.status >= 0),  # 0: evaluations used up
                              None if sol.status >= 0 else f"the sequence fit did not converge: {sol.message}")
    return out


def link_static_tracks(boom_feet_px: list[np.ndarray], boxes_px: list[np.ndarray], max_shift: float = 0.35,
                       min_iou: float = 0.5) -> list[list[tuple[int, int]]]:
    """Tracks of machines that stand still before a fixed camera, as lists of (frame, detection) in frame order.

    ``boom_feet_px[t]`` (M_t, 2) are the boom-foot keypoints of frame t's detections and ``boxes_px[t]`` (M_t, 4)
    their boxes (x, y, w, h). A machine that stands still keeps its boom foot where it is in the image while the
    arm moves, and its box changes little from frame to frame. So a detection joins the track whose median boom
    foot lies within ``max_shift`` of its box's longer side, or whose last box it overlaps by ``min_iou`` (for a
    grossly wrong boom foot); the nearest such track, each track at most once a frame; else it starts a track.
    """
    from scipy.optimize import linear_sum_assignment

    tracks: list[list[tuple[int, int]]] = []
    feet: list[list[np.ndarray]] = []
    last: list[np.ndarray] = []
    for t, (pts, boxes) in enumerate(zip(boom_feet_px, boxes_px, strict=True)):
        pts = np.asarray(pts, float).reshape(-1, 2)
        boxes = np.asarray(boxes, float).reshape(-1, 4)
        taken = set()
        if tracks and len(pts):
            sides = boxes[:, 2:].max(1)
            centres = np.array([np.nanmedian(f, axis=0) if np.isfinite(f).any() else [np.nan, np.nan]
                                for f in map(np.array, feet)])
            with np.errstate(invalid="ignore"):
                cost = np.linalg.norm(pts[:, None] - centres[None], axis=-1) / np.maximum(sides[:, None], 1e-9)
            cost = np.where(np.isfinite(cost), cost, np.inf)
            overlap = _iou(boxes, np.array(last)) >= min_iou
            cost = np.where(overlap, np.minimum(cost, max_shift), cost)
            for i, k in zip(*linear_sum_assignment(np.where(np.isinf(cost), 1e9, cost)), strict=True):
                if cost[i, k] <= max_shift:
                    tracks[k].append((t, int(i)))
                    feet[k].append(pts[i])
                    last[k] = boxes[i]
                    taken.add(int(i))
        for i in range(len(pts)):
            if i not in taken:
                tracks.append([(t, i)])
                feet.append([pts[i]])
                last.append(boxes[i])
    return tracks


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection over union of boxes (N, 4) and (M, 4), (x, y, w, h): (N, M)."""
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, :2] + a[:, None, 2:], b[None, :, :2] + b[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=-1)
    union = a[:, None, 2:].prod(-1) + b[None, :, 2:].prod(-1) - inter
    return inter / np.maximum(union, 1e-12)
