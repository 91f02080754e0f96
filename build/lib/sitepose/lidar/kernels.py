"""Compiled inner loops of the machine fit: box poses and point-to-box distances for many poses at once (numba).

Written by hand because the fit evaluates these a few dozen times per update on small arrays (about 200 points
x 8 boxes x 9 poses), where NumPy's per-call overhead, not arithmetic, dominates (tested against direct formulas).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["box_distances", "nearest_box_residuals_and_differences", "pose_boxes", "residuals_to_nearest_box"]


@numba.njit(cache=True)
def box_distances(points_m, centers_m, rotations, half_m, signed=False):
    """Distance (K, B, N) of points (N, 3) to the surfaces of B boxes in each of K poses, unsigned, or signed
    (negative inside) with ``signed``.

    ``centers_m`` (K, B, 3), ``rotations`` (K, B, 3, 3) with the box axes as columns, ``half_m`` (K, B, 3).
    """
    k, nb, n = centers_m.shape[0], centers_m.shape[1], points_m.shape[0]
    out = np.empty((k, nb, n))
    for a in range(k):
        for b in range(nb):
            c0, c1, c2 = centers_m[a, b, 0], centers_m[a, b, 1], centers_m[a, b, 2]
            for i in range(n):
                dx, dy, dz = points_m[i, 0] - c0, points_m[i, 1] - c1, points_m[i, 2] - c2
                outside, inner = 0.0, -np.inf
                for j in range(3):
                    q = abs(dx * rotations[a, b, 0, j] + dy * rotations[a, b, 1, j] + dz * rotations[a, b, 2, j])
                    q -= half_m[a, b, j]
                    inner = max(inner, q)
                    if q > 0.0:
                        outside += q * q
                d = np.sqrt(outside) + min(inner, 0.0)
                out[a, b, i] = d if signed else abs(d)
    return out


@numba.njit(cache=True)
def residuals_to_nearest_box(points_m, centers_m, rotations, half_m):
    """Distance (K, N) of each point to the nearest box surface of each of K poses."""
    d = box_distances(points_m, centers_m, rotations, half_m)
    k, nb, n = d.shape
    out = np.empty((k, n))
    for a in range(k):
        for i in range(n):
            m = d[a, 0, i]
            for b in range(1, nb):
                m = min(m, d[a, b, i])
            out[a, i] = m
    return out


@numba.njit(cache=True)
def nearest_box_residuals_and_differences(points_m, centers_m, rotations, half_m, eps):
    """Residuals (N,) of pose 0 and forward differences (N, K-1) of poses 1.. (pose 0 + eps along each
    parameter), each point against the box nearest to it in pose 0."""
    d = box_distances(points_m, centers_m, rotations, half_m)
    k, nb, n = d.shape
    r0 = np.empty(n)
    jac = np.empty((n, k - 1))
    for i in range(n):
        best = 0
        for b in range(1, nb):
            if d[0, b, i] < d[0, best, i]:
                best = b
        r0[i] = d[0, best, i]
        for a in range(1, k):
            jac[i, a - 1] = (d[a, best, i] - r0[i]) / eps
    return r0, jac


@numba.njit(cache=True)
def _yaw(rot, c, s):
    rot[0, 0], rot[0, 1], rot[1, 0], rot[1, 1], rot[2, 2] = c, -s, s, c, 1.0


@numba.njit(cache=True)
def pose_boxes(base_m, track_yaw_rad, q, opening_rad, grip, dims):
    """Box centres (K, B, 3) and rotations (K, B, 3, 3) of K machine poses (the closed form of
    :func:`sitepose.lidar.machine_model.machine_boxes_batch`, which documents the arguments).

    ``dims``: track height, house height, cab height, house length, house width, cab length, cab width, boom foot
    x, boom foot z, boom, stick and bucket lengths (m).
    """
    th, hh, ch, hl, hw, cab_l, cab_w, foot_x, foot_z, l1, l2, l3 = dims
    k = q.shape[0]
    nb = 7 if grip else 6
    centers = np.empty((k, nb, 3))
    rots = np.zeros((k, nb, 3, 3))
    body = ((-0.15 * hl, 0.0, th + hh / 2), (0.5 * hl - cab_l / 2, hw / 2 - cab_w / 2, th + hh + ch / 2))
    for i in range(k):
        bx, by, bz = base_m[i, 0], base_m[i, 1], base_m[i, 2]
        psi = track_yaw_rad[i]
        heading = psi + q[i, 0]
        c, s = np.cos(heading), np.sin(heading)
        centers[i, 0, 0], centers[i, 0, 1], centers[i, 0, 2] = bx, by, bz + th / 2
        _yaw(rots[i, 0], np.cos(psi), np.sin(psi))
        for j in range(2):
            ax, ay, az = body[j]
            centers[i, j + 1, 0] = bx + ax * c - ay * s
            centers[i, j + 1, 1] = by + ax * s + ay * c
            centers[i, j + 1, 2] = bz + az
            _yaw(rots[i, j + 1], c, s)
        a1 = q[i, 1]
        a2 = a1 + q[i, 2]
        a3 = a2 + q[i, 3]
        r1, z1 = foot_x + l1 * np.cos(a1), foot_z + l1 * np.sin(a1)            # boom-stick pin
        r2, z2 = r1 + l2 * np.cos(a2), z1 + l2 * np.sin(a2)                    # stick-bucket pin
        for j in range(nb - 3):
            if j == 0:
                ang, length, r0, z0 = a1, l1, foot_x, foot_z
            elif j == 1:
                ang, length, r0, z0 = a2, l2, r1, z1
            elif not grip:
                ang, length, r0, z0 = a3, l3, r2, z2
            else:                                                             # the fingers, +-opening/2
                ang = a3 + opening_rad[i] / 2 if j == 2 else a3 - opening_rad[i] / 2
                length, r0, z0 = l3, r2, z2
            ca, sa = np.cos(ang), np.sin(ang)
            mid = r0 + 0.5 * length * ca
            b = 3 + j
            centers[i, b, 0] = bx + mid * c
            centers[i, b, 1] = by + mid * s
            centers[i, b, 2] = bz + z0 + 0.5 * length * sa
            rot = rots[i, b]
            rot[0, 0], rot[1, 0], rot[2, 0] = ca * c, ca * s, sa
            rot[0, 1], rot[1, 1] = -s, c
            rot[0, 2], rot[1, 2], rot[2, 2] = -sa * c, -sa * s, ca
    return centers, rots
