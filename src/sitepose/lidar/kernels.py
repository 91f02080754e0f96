"""Compiled inner loops of the machine fit (numba): box poses, point-to-box distances for many poses at once,
the arm-plane grid search and the Levenberg-Marquardt solver itself.

Written by hand because the fit evaluates these a few dozen times per update on small arrays (about 200 points
x 8 boxes x 9 poses), where NumPy's and SciPy's per-call overhead, not arithmetic, dominates (tested against
direct formulas and against SciPy's solver).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["arm_grid_search", "box_distances", "fit_machine_lm", "machine_residuals",
           "machine_residuals_and_differences", "pose_boxes", "sine_model", "soft_l1_residuals"]


@numba.njit(cache=True, inline="always")
def _box_distance(px, py, pz, c, rot, half):
    """Signed distance of one point to one box surface (negative inside): ``c`` (3,), ``rot`` (3, 3), ``half`` (3,)."""
    dx, dy, dz = px - c[0], py - c[1], pz - c[2]
    outside, inner = 0.0, -np.inf
    for j in range(3):
        q = abs(dx * rot[0, j] + dy * rot[1, j] + dz * rot[2, j]) - half[j]
        inner = max(inner, q)
        if q > 0.0:
            outside += q * q
    return np.sqrt(outside) + min(inner, 0.0)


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
            for i in range(n):
                d = _box_distance(points_m[i, 0], points_m[i, 1], points_m[i, 2], centers_m[a, b], rotations[a, b],
                                  half_m[a, b])
                out[a, b, i] = d if signed else abs(d)
    return out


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


@numba.njit(cache=True)
def _params_to_poses(xs, grip):
    """Bases (K, 3), track yaws (K,), joint angles (K, 4) and openings (K,) of parameter vectors (K, P): x, y,
    track yaw, arm heading, boom, stick, tool [, gripper opening]."""
    k = xs.shape[0]
    base = np.zeros((k, 3))
    q = np.empty((k, 4))
    opening = np.zeros(k)
    for i in range(k):
        base[i, 0], base[i, 1] = xs[i, 0], xs[i, 1]
        d = xs[i, 3] - xs[i, 2]
        q[i, 0] = np.arctan2(np.sin(d), np.cos(d))
        q[i, 1], q[i, 2], q[i, 3] = xs[i, 4], xs[i, 5], xs[i, 6]
        if grip:
            opening[i] = xs[i, 7]
    return base, xs[:, 2].copy(), q, opening


@numba.njit(cache=True)
def machine_residuals(xs, points_m, dims, half_m, grip):
    """Distance (K, N) of the points to the nearest box of the machine at each of K parameter vectors (K, P);
    ``dims`` as :func:`pose_boxes`, ``half_m`` (B, 3) the boxes' half sizes. A box posed as in the previous vector
    (grids that vary the arm only) keeps its distances."""
    base, psi, q, opening = _params_to_poses(xs, grip)
    centers, rots = pose_boxes(base, psi, q, opening, grip, dims)
    k, nb, n = centers.shape[0], centers.shape[1], points_m.shape[0]
    out = np.empty((k, n))
    d = np.empty((nb, n))
    for a in range(k):
        for b in range(nb):
            if a > 0 and np.all(centers[a, b] == centers[a - 1, b]) and np.all(rots[a, b] == rots[a - 1, b]):
                continue
            for i in range(n):
                d[b, i] = abs(_box_distance(points_m[i, 0], points_m[i, 1], points_m[i, 2], centers[a, b], rots[a, b],
                                            half_m[b]))
        for i in range(n):
            m = d[0, i]
            for b in range(1, nb):
                m = min(m, d[b, i])
            out[a, i] = m
    return out


@numba.njit(cache=True)
def machine_residuals_and_differences(x, points_m, dims, half_m, grip, eps):
    """Residuals (N,) at ``x`` and their forward differences (N, P), each point against its nearest box at ``x``."""
    p = x.shape[0]
    xs = np.empty((p + 1, p))
    for a in range(p + 1):
        xs[a] = x
        if a > 0:
            xs[a, a - 1] += eps
    base, psi, q, opening = _params_to_poses(xs, grip)
    centers, rots = pose_boxes(base, psi, q, opening, grip, dims)
    n, nb = points_m.shape[0], centers.shape[1]
    r0 = np.empty(n)
    jac = np.empty((n, p))
    for i in range(n):
        px, py, pz = points_m[i, 0], points_m[i, 1], points_m[i, 2]
        best, m = 0, np.inf
        for b in range(nb):
            d = abs(_box_distance(px, py, pz, centers[0, b], rots[0, b], half_m[b]))
            if d < m:
                best, m = b, d
        r0[i] = m
        for a in range(1, p + 1):
            jac[i, a - 1] = (abs(_box_distance(px, py, pz, centers[a, best], rots[a, best], half_m[best])) - m) / eps
    return r0, jac


@numba.njit(cache=True)
def soft_l1_residuals(r, scale_m):
    """Residuals ``sqrt(rho(r))`` whose squares are the soft-L1 loss ``rho = 2 s^2 (sqrt(1 + r^2 / s^2) - 1)``
    of distances ``r >= 0`` (an array), and their derivative ``d/dr`` (-> 1 as r -> 0): least squares on them
    minimises the robust cost exactly."""
    z = np.sqrt(1.0 + (r / scale_m) ** 2)
    return r * np.sqrt(2.0 / (1.0 + z)), np.sqrt((1.0 + z) / 2.0) / z   # z - 1 = (r/s)^2 / (z + 1): no cancellation


@numba.njit(cache=True)
def sine_model(u, lo, half, points_m, dims, half_m, grip, soft_scale_m):
    """The MINPACK pose fit's model at ``u`` (parameters 4.. as ``x = lo + half (1 + sin u)``): x, the residuals
    (N,) and their forward differences (N, P) in x (:func:`machine_residuals_and_differences`), the soft-L1
    residuals and their Jacobian in u."""
    x = _to_x(u, lo, half)
    r, jac = machine_residuals_and_differences(x, points_m, dims, half_m, grip, 1e-4)
    rt, d = soft_l1_residuals(r, soft_scale_m)
    jt = np.empty_like(jac)
    for j in range(u.shape[0]):
        dx = half[j - 4] * np.cos(u[j]) if j >= 4 else 1.0
        for i in range(r.shape[0]):
            jt[i, j] = d[i] * jac[i, j] * dx
    return x, r, jac, rt, jt


@numba.njit(cache=True)
def _sym_eig(a):
    """Eigenvalues (P,) and eigenvectors (columns, P x P) of a small symmetric matrix: cyclic Jacobi rotations
    (by hand: numba's LAPACK binding took seconds to compile for an 8 x 8 matrix)."""
    n = a.shape[0]
    a = a.copy()
    v = np.eye(n)
    scale = 0.0
    for i in range(n):
        for j in range(n):
            scale += a[i, j] * a[i, j]
    for _ in range(60):
        off = 0.0
        for i in range(n):
            for j in range(i + 1, n):
                off += a[i, j] * a[i, j]
        if off <= 1e-32 * scale:
            break
        for p in range(n):
            for q in range(p + 1, n):
                if a[p, q] == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * a[p, q])
                t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):
                    akp, akq = a[k, p], a[k, q]
                    a[k, p], a[k, q] = c * akp - s * akq, s * akp + c * akq
                for k in range(n):
                    apk, aqk = a[p, k], a[q, k]
                    a[p, k], a[q, k] = c * apk - s * aqk, s * apk + c * aqk
                for k in range(n):
                    vkp, vkq = v[k, p], v[k, q]
                    v[k, p], v[k, q] = c * vkp - s * vkq, s * vkp + c * vkq
    w = np.empty(n)
    for i in range(n):
        w[i] = a[i, i]
    return w, v


@numba.njit(cache=True)
def _trust_region_step(w, v, b, delta):
    """The scaled step ``-(A + lam I)^-1 g`` (A = V diag(w) V^T, ``b = V^T g``) with the least ``lam >= 0`` that
    keeps its length within ``delta``; returns (step, lam)."""
    n = w.shape[0]
    wmax = 1e-300
    for i in range(n):
        wmax = max(wmax, w[i])
    c = np.zeros(n)
    for i in range(n):
        if w[i] > 1e-12 * wmax:                           # Gauss-Newton, least squares where A is singular
            c[i] = b[i] / w[i]
    lam = 0.0
    if np.sqrt(np.sum(c * c)) > delta:
        lo, hi = 0.0, np.sqrt(np.sum(b * b)) / delta      # |p(hi)| <= |g| / hi = delta
        for _ in range(60):                               # bisection on the monotone |p(lam)|: to 0.1 delta
            lam = 0.5 * (lo + hi) if lo > 0 else np.sqrt(max(lo, 1e-12 * hi) * hi)
            for i in range(n):
                c[i] = b[i] / (max(w[i], 0.0) + lam)
            norm = np.sqrt(np.sum(c * c))
            if abs(norm - delta) <= 0.1 * delta:
                break
            if norm > delta:
                lo = lam
            else:
                hi = lam
    step = np.zeros(n)
    for i in range(n):
        for j in range(n):
            step[i] -= v[i, j] * c[j]
    return step, lam


@numba.njit(cache=True)
def _to_x(u, lo, half):
    x = u.copy()
    for j in range(4, u.shape[0]):
        x[j] = lo[j - 4] + half[j - 4] * (1.0 + np.sin(u[j]))
    return x


@numba.njit(cache=True)
def _scaled_system(u, r, jx, half, dg, soft_scale_m):
    """Robust residuals (N,) and their Jacobian in the scaled variables ``D u`` (N, P)."""
    rt, d = soft_l1_residuals(r, soft_scale_m)
    jh = np.empty_like(jx)
    for j in range(u.shape[0]):
        s = (half[j - 4] * np.cos(u[j]) if j >= 4 else 1.0) / dg[j]
        for i in range(r.shape[0]):
            jh[i, j] = d[i] * jx[i, j] * s
    return rt, jh


@numba.njit(cache=True)
def fit_machine_lm(u0, points_m, dims, half_m, grip, lo, hi, x_scale, max_nfev, xtol, ftol, soft_scale_m):
    """Levenberg-Marquardt fit of the machine's parameters to its points, compiled whole: the soft-L1 loss as
    the residual transform ``sqrt(rho(r))`` and the joint limits (parameters 4..) as
    ``x = lo + (hi - lo) (1 + sin u) / 2``. MINPACK's trust-region scheme (lmder: diagonal scaling ``1 / x_scale``,
    initial radius 100 |D u0|, its radius updates and its ftol / xtol tests), the step from an eigen-decomposition.

    Written by hand: MINPACK through SciPy spent 6 of the 7 ms of a fit in Python around a 0.2 ms model
    (measured on the benchmark's two-machine update). Returns x, residuals (N,) and Jacobian (N, P) in x at x,
    and the number of model evaluations.
    """
    p = u0.shape[0]
    half = (hi - lo) / 2.0
    eps = 1e-4
    dg = 1.0 / x_scale
    u = u0.copy()
    x = _to_x(u, lo, half)
    r, jx = machine_residuals_and_differences(x, points_m, dims, half_m, grip, eps)
    nfev = 1
    rt, jh = _scaled_system(u, r, jx, half, dg, soft_scale_m)
    fnorm = np.sqrt(np.sum(rt * rt))
    xnorm = np.sqrt(np.sum((dg * u) ** 2))
    delta = 100.0 * xnorm if xnorm > 0 else 100.0
    first = True
    n = r.shape[0]
    while nfev < max_nfev and fnorm > 0:
        a = np.zeros((p, p))
        g = np.zeros(p)
        for i in range(n):
            for j in range(p):
                g[j] += jh[i, j] * rt[i]
                for k in range(j, p):
                    a[j, k] += jh[i, j] * jh[i, k]
        for j in range(p):
            for k in range(j):
                a[j, k] = a[k, j]
        w, v = _sym_eig(a)
        b = np.zeros(p)
        for j in range(p):
            for k in range(p):
                b[j] += v[k, j] * g[k]
        ph, lam = _trust_region_step(w, v, b, delta)
        pnorm = np.sqrt(np.sum(ph * ph))
        if first:
            delta = min(delta, pnorm)
            first = False
        u_new = u + ph / dg
        x_new = _to_x(u_new, lo, half)
        r_new, jx_new = machine_residuals_and_differences(x_new, points_m, dims, half_m, grip, eps)
        nfev += 1
        rt_new, jh_new = _scaled_system(u_new, r_new, jx_new, half, dg, soft_scale_m)
        fnorm1 = np.sqrt(np.sum(rt_new * rt_new))
        actred = 1.0 - (fnorm1 / fnorm) ** 2 if 0.1 * fnorm1 < fnorm else -1.0
        jp = 0.0
        for i in range(n):
            e = 0.0
            for j in range(p):
                e += jh[i, j] * ph[j]
            jp += e * e
        t1 = np.sqrt(jp) / fnorm
        t2 = np.sqrt(lam) * pnorm / fnorm
        prered = t1 * t1 + 2.0 * t2 * t2
        dirder = -(t1 * t1 + t2 * t2)
        ratio = actred / prered if prered != 0 else 0.0
        if ratio <= 0.25:
            temp = 0.5 if actred >= 0 else 0.5 * dirder / (dirder + 0.5 * actred)
            if 0.1 * fnorm1 >= fnorm or temp < 0.1:
                temp = 0.1
            delta = temp * min(delta, pnorm / 0.1)
        elif lam == 0.0 or ratio >= 0.75:
            delta = pnorm / 0.5
        if ratio >= 1e-4:
            u, x, r, jx, rt, jh, fnorm = u_new, x_new, r_new, jx_new, rt_new, jh_new, fnorm1
            xnorm = np.sqrt(np.sum((dg * u) ** 2))
        if (abs(actred) <= ftol and prered <= ftol and 0.5 * ratio <= 1.0) or delta <= xtol * xnorm:
            break
    return x, r, jx, nfev


@numba.njit(cache=True, inline="always")
def _segment_distance(px, py, ax, ay, bx, by):
    ux, uy = bx - ax, by - ay
    t = min(max(((px - ax) * ux + (py - ay) * uy) / (ux * ux + uy * uy), 0.0), 1.0)
    ex, ey = px - ax - t * ux, py - ay - t * uy
    return np.sqrt(ex * ex + ey * ey)


@numba.njit(cache=True)
def arm_grid_search(s_m, z_m, foot_m, lengths_m, boom_rad, stick_rad, tool_rad, cap_m):
    """The (boom, stick, tool) angles of the grid ``boom_rad x stick_rad x tool_rad`` whose three link segments,
    from the boom foot ``foot_m`` (s, z) in the arm plane, lie nearest the arm points (s, z): the least mean of
    the points' distances to the nearest segment, each capped at ``cap_m`` (the first such cell on ties)."""
    n = s_m.shape[0]
    l1, l2, l3 = lengths_m[0], lengths_m[1], lengths_m[2]
    d1 = np.empty(n)
    d12 = np.empty(n)
    best, arg = np.inf, (0, 0, 0)
    for ib in range(boom_rad.shape[0]):
        a1 = boom_rad[ib]
        p1x, p1y = foot_m[0] + l1 * np.cos(a1), foot_m[1] + l1 * np.sin(a1)
        for i in range(n):
            d1[i] = _segment_distance(s_m[i], z_m[i], foot_m[0], foot_m[1], p1x, p1y)
        for js in range(stick_rad.shape[0]):
            a2 = a1 + stick_rad[js]
            p2x, p2y = p1x + l2 * np.cos(a2), p1y + l2 * np.sin(a2)
            for i in range(n):
                d12[i] = min(d1[i], _segment_distance(s_m[i], z_m[i], p1x, p1y, p2x, p2y))
            for kt in range(tool_rad.shape[0]):
                a3 = a2 + tool_rad[kt]
                p3x, p3y = p2x + l3 * np.cos(a3), p2y + l3 * np.sin(a3)
                total = 0.0
                for i in range(n):
                    total += min(d12[i], _segment_distance(s_m[i], z_m[i], p2x, p2y, p3x, p3y), cap_m)
                if total < best:
                    best, arg = total, (ib, js, kt)
    return np.array([boom_rad[arg[0]], stick_rad[arg[1]], tool_rad[arg[2]]])
