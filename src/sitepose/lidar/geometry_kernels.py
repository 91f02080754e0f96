"""Compiled objectives of the geometry fits of a machine of unknown size (numba), many parameter vectors per call.

The arm refit (:mod:`sitepose.lidar.arm_fit`), the joint refinement of pose and geometry
(:mod:`sitepose.lidar.any_machine`) and the arm chain (:mod:`sitepose.lidar.arm_geometry`) are solved by SciPy's
trust-region least squares (:mod:`sitepose.lidar.trust_region`, its compiled twin) with forward-difference
Jacobians. Each row of a call here is one parameter vector, so a whole Jacobian (the vector and its P steps) is one
call (:func:`forward_difference`) where SciPy made P + 1 Python calls. The arithmetic is that of the NumPy functions
they replaced, operation for operation (tested equal).

Written by hand because each update evaluates these some 10,000 times on a few hundred points, where the NumPy
calls' overhead, not the arithmetic, took 3.2 of 3.6 s (docs/lab-notes/2026-12-25-lidar-stream-speed.md).
"""

from __future__ import annotations

import numba
import numpy as np

from sitepose.lidar.kernels import _box_distance, machine_residuals, soft_l1_residuals

__all__ = ["STICK_OF_BOOM", "TOOL_OF_BOOM", "arm_parts", "arm_rows", "chain_distances", "forward_difference",
           "refine_distances", "refine_rows"]

# The proportions' priors (mean, sigma) of the stick and of the tool (pin to tip) against the boom, as on the
# 1.5-40 t machines' data sheets: stick 0.40-0.55 and bucket 0.16-0.22 of the boom.
STICK_OF_BOOM = (0.48, 0.08)
TOOL_OF_BOOM = (0.19, 0.04)


@numba.njit(cache=True)
def _arm_row(v, pts, base_xy, foot_x, lw, bw, grip, n_links, r_out, cover_out):
    """One arm vector's point distances (N,) to its nearest box and its axis samples' distance beyond their reach
    from every point (M,), capped at 0.5 m: ``arm_fit.arm_boxes`` and ``arm_fit._axis_samples``."""
    lat, theta, fz, a1, l1, a2, l2, a3, l3 = v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8]
    b1 = a1
    b2 = a1 + a2
    b3 = a1 + a2 + a3
    p1s, p1z = foot_x + l1 * np.cos(b1), fz + l1 * np.sin(b1)
    p2s, p2z = p1s + l2 * np.cos(b2), p1z + l2 * np.sin(b2)
    dx, dy = np.cos(theta), np.sin(theta)
    nx, ny = -dy, dx
    ox, oy = base_xy[0] + lat * nx, base_xy[1] + lat * ny
    nb = 4 if grip else 3
    starts = np.empty((nb, 2))
    angles = np.empty(nb)
    lengths = np.empty(nb)
    halves = np.empty((nb, 3))
    starts[0, 0], starts[0, 1], angles[0], lengths[0] = foot_x, fz, b1, l1
    halves[0, 0], halves[0, 1], halves[0, 2] = l1 / 2, lw / 2, 0.65 * lw
    starts[1, 0], starts[1, 1], angles[1], lengths[1] = p1s, p1z, b2, l2
    halves[1, 0], halves[1, 1], halves[1, 2] = l2 / 2, lw / 2, lw / 2
    if grip:
        for j in range(2):
            starts[2 + j, 0], starts[2 + j, 1], lengths[2 + j] = p2s, p2z, l3
            angles[2 + j] = b3 + v[9] / 2 if j == 0 else b3 - v[9] / 2
            halves[2 + j, 0], halves[2 + j, 1], halves[2 + j, 2] = l3 / 2, 0.3 * bw, 0.06
    else:
        starts[2, 0], starts[2, 1], angles[2], lengths[2] = p2s, p2z, b3, l3
        halves[2, 0], halves[2, 1], halves[2, 2] = l3 / 2, bw / 2, 0.225 * l3
    centers = np.empty((nb, 3))
    rots = np.zeros((nb, 3, 3))
    for b in range(nb):
        ca, sa = np.cos(angles[b]), np.sin(angles[b])
        h = 0.5 * lengths[b]
        ms, mz = starts[b, 0] + h * ca, starts[b, 1] + h * sa
        centers[b, 0], centers[b, 1], centers[b, 2] = ox + ms * dx, oy + ms * dy, mz
        c0, c1 = ca * dx, ca * dy
        rots[b, 0, 0], rots[b, 0, 1], rots[b, 0, 2] = c0, nx, -(sa * ny)
        rots[b, 1, 0], rots[b, 1, 1], rots[b, 1, 2] = c1, ny, sa * nx
        rots[b, 2, 0], rots[b, 2, 2] = sa, c0 * ny - c1 * nx
    n = pts.shape[0]
    for i in range(n):
        m = np.inf
        for b in range(nb):
            m = min(m, abs(_box_distance(pts[i, 0], pts[i, 1], pts[i, 2], centers[b], rots[b], halves[b])))
        r_out[i] = m
    # The axis samples: n_links[0] on the boom, [1] on the stick, [2] on the bucket (half on each finger).
    k = 0
    for b in range(nb):
        count = n_links[min(b, 2)] // 2 if (grip and b >= 2) else n_links[min(b, 2)]
        reach = 0.5 * lw if b < 2 else (0.06 if grip else min(0.225 * l3, bw / 2))
        ca, sa = np.cos(angles[b]), np.sin(angles[b])
        for s in range(count):
            t = ((s + 0.5) / count) * lengths[b]
            ss, sz = starts[b, 0] + t * ca, starts[b, 1] + t * sa
            qx, qy = ox + ss * dx, oy + ss * dy
            best = np.inf
            for i in range(n):
                ex, ey, ez = pts[i, 0] - qx, pts[i, 1] - qy, pts[i, 2] - sz
                best = min(best, ex * ex + ey * ey + ez * ez)
            cover_out[k] = min(max(np.sqrt(best) - (reach + 0.07), 0.0), 0.5)
            k += 1


@numba.njit(cache=True)
def arm_parts(vs, pts, base_xy, foot_x, lw, bw, grip, n_links):
    """Point distances (K, N) to the arm's nearest box and axis-sample coverage terms (K, M) of K arm vectors
    (K, 9 or 10 with the gripper's opening): the two terms of ``arm_fit.arm_cost``. ``n_links``: the axis samples
    on the boom, the stick and the tool (each finger half of them)."""
    k, n = vs.shape[0], pts.shape[0]
    m = n_links[0] + n_links[1] + ((n_links[2] // 2) * 2 if grip else n_links[2])
    r = np.empty((k, n))
    cover = np.empty((k, m))
    for a in range(k):
        _arm_row(vs[a], pts, base_xy, foot_x, lw, bw, grip, n_links, r[a], cover[a])
    return r, cover


@numba.njit(cache=True)
def arm_rows(vs, pts, base_xy, foot_x, lw, bw, grip, n_links, scale_m, k_cov, lat0, theta0, ratio_prior):
    """The arm refit's residual rows (K, N + M + 2 or 4) of arm vectors (K, P): the soft-L1 residuals of the point
    distances, ``k_cov`` x the coverage terms (none where ``k_cov`` is 0), and the priors on the arm plane's
    offset and heading (against ``lat0``, ``theta0``) and, with ``ratio_prior``, on the stick and tool against the
    boom (``arm_fit.fit_arm``)."""
    r, cover = arm_parts(vs, pts, base_xy, foot_x, lw, bw, grip, n_links)
    rt, _ = soft_l1_residuals(r, scale_m)
    k, n = r.shape
    m = cover.shape[1] if k_cov != 0 else 0
    npri = 4 if ratio_prior else 2
    out = np.empty((k, n + m + npri))
    for a in range(k):
        out[a, :n] = rt[a]
        for i in range(m):
            out[a, n + i] = k_cov * cover[a, i]
        v = vs[a]
        out[a, n + m] = ((v[0] - lat0) / 0.15) * scale_m
        out[a, n + m + 1] = ((v[1] - theta0) / 0.1) * scale_m
        if ratio_prior:
            out[a, n + m + 2] = ((v[6] / v[4] - STICK_OF_BOOM[0]) / STICK_OF_BOOM[1]) * scale_m
            out[a, n + m + 3] = ((v[8] / v[4] - TOOL_OF_BOOM[0]) / TOOL_OF_BOOM[1]) * scale_m
    return out


@numba.njit(cache=True)
def refine_distances(us, pts, body, npose, grip, lo_g, hi_g):
    """Point-to-model distances (K, N) of K vectors (K, npose + 6) of pose and geometry (body scale, boom, stick,
    tool, boom foot z and x; clipped to ``lo_g``/``hi_g``): the box model of ``machine_model.box_dims`` for
    ``any_machine.scaled_geometry``. ``body``: the base machine's track length, width and height, house length,
    width and height, cab height, link and bucket widths (m)."""
    k, n = us.shape[0], pts.shape[0]
    out = np.empty((k, n))
    nb = 7 if grip else 6
    for a in range(k):
        g = np.empty(6)
        for j in range(6):
            g[j] = min(max(us[a, npose + j], lo_g[j]), hi_g[j])
        s = g[0]
        tl, tw, th, hl, hw, hh, ch, lw, bw = (body[0] * s, body[1] * s, body[2] * s, body[3] * s, body[4] * s,
                                              body[5] * s, body[6] * s, body[7] * s, body[8] * s)
        cab_l, cab_w = 0.45 * hl, 0.42 * hw
        l1, l2, l3 = g[1], g[2], g[3]
        dims = np.array([th, hh, ch, hl, hw, cab_l, cab_w, g[5], g[4], l1, l2, l3])
        halves = np.empty((nb, 3))
        halves[0, 0], halves[0, 1], halves[0, 2] = tl / 2, tw / 2, th / 2
        halves[1, 0], halves[1, 1], halves[1, 2] = hl / 2, hw / 2, hh / 2
        halves[2, 0], halves[2, 1], halves[2, 2] = cab_l / 2, cab_w / 2, ch / 2
        halves[3, 0], halves[3, 1], halves[3, 2] = l1 / 2, lw / 2, 0.65 * lw
        halves[4, 0], halves[4, 1], halves[4, 2] = l2 / 2, lw / 2, lw / 2
        if grip:
            for b in (5, 6):
                halves[b, 0], halves[b, 1], halves[b, 2] = l3 / 2, 0.3 * bw, 0.06
        else:
            halves[5, 0], halves[5, 1], halves[5, 2] = l3 / 2, bw / 2, 0.225 * l3
        out[a] = machine_residuals(np.ascontiguousarray(us[a:a + 1, :npose]), pts, dims, halves, grip)[0]
    return out


@numba.njit(cache=True)
def refine_rows(us, pts, body, npose, grip, lo_g, hi_g, scale_m, prior_mean, prior_sd):
    """The joint refinement's residual rows (K, N + 2 + G): the soft-L1 residuals of :func:`refine_distances`, the
    proportions' prior (stick and tool against the boom) and, where ``prior_mean`` is not empty, the stream's
    prior on each geometry entry (``any_machine._refine``)."""
    d = refine_distances(us, pts, body, npose, grip, lo_g, hi_g)
    rt, _ = soft_l1_residuals(d, scale_m)
    k, n = d.shape
    ng = prior_mean.shape[0]
    out = np.empty((k, n + 2 + ng))
    g = np.empty(6)
    for a in range(k):
        out[a, :n] = rt[a]
        for j in range(6):
            g[j] = min(max(us[a, npose + j], lo_g[j]), hi_g[j])
        out[a, n] = ((g[2] / g[1] - STICK_OF_BOOM[0]) / STICK_OF_BOOM[1]) * scale_m
        out[a, n + 1] = ((g[3] / g[1] - TOOL_OF_BOOM[0]) / TOOL_OF_BOOM[1]) * scale_m
        for j in range(ng):
            out[a, n + 2 + j] = ((g[j] - prior_mean[j]) / prior_sd[j]) * scale_m
    return out


@numba.njit(cache=True)
def chain_distances(us, sz):
    """Distance (K, M) of arm-plane points (M, 2) to the nearest of the three segments of K chains (K, 8): foot s,
    foot z, boom angle, boom length, stick angle, stick length, tool angle, tool length (``arm_geometry``)."""
    k, m = us.shape[0], sz.shape[0]
    out = np.empty((k, m))
    js = np.empty((4, 2))
    for a in range(k):
        fs, fz, a1, l1, a2, l2, a3, l3 = us[a, 0], us[a, 1], us[a, 2], us[a, 3], us[a, 4], us[a, 5], us[a, 6], us[a, 7]
        b2 = a1 + a2
        b3 = a1 + a2 + a3
        js[0, 0], js[0, 1] = fs, fz
        js[1, 0], js[1, 1] = fs + l1 * np.cos(a1), fz + l1 * np.sin(a1)
        js[2, 0], js[2, 1] = js[1, 0] + l2 * np.cos(b2), js[1, 1] + l2 * np.sin(b2)
        js[3, 0], js[3, 1] = js[2, 0] + l3 * np.cos(b3), js[2, 1] + l3 * np.sin(b3)
        for i in range(m):
            best = np.inf
            for s in range(3):
                ax, ay = js[s, 0], js[s, 1]
                abx, aby = js[s + 1, 0] - ax, js[s + 1, 1] - ay
                px, py = sz[i, 0] - ax, sz[i, 1] - ay
                t = min(max((px * abx + py * aby) / max(abx * abx + aby * aby, 1e-9), 0.0), 1.0)
                ex, ey = sz[i, 0] - (ax + t * abx), sz[i, 1] - (ay + t * aby)
                best = min(best, np.sqrt(ex * ex + ey * ey))
            out[a, i] = best
    return out


_EPS = float(np.sqrt(np.finfo(float).eps))


@numba.njit(cache=True)
def _steps(x, rel_step, lo, hi):
    """The (P + 1, P) stack of ``x`` and its forward steps, and the steps taken (P,): SciPy's '2-point' rule (the
    default relative step where ``rel_step`` is empty or its step vanishes; a step flipped back where it would leave
    the bounds, or cut to the farther bound where neither way fits)."""
    p = x.shape[0]
    xs = np.empty((p + 1, p))
    dx = np.empty(p)
    for i in range(p + 1):
        xs[i] = x
    for j in range(p):
        sign = 1.0 if x[j] >= 0 else -1.0
        default = _EPS * sign * max(1.0, abs(x[j]))
        h = default
        if rel_step.shape[0]:
            h = rel_step[j] * sign * abs(x[j])
            if (x[j] + h) - x[j] == 0:
                h = default
        below, above = x[j] - lo[j], hi[j] - x[j]
        fits = abs(h) <= max(below, above)
        if fits and ((x[j] + h) < lo[j] or (x[j] + h) > hi[j]):
            h = -h
        elif not fits:
            h = above if above >= below else -below
        xs[j + 1, j] = x[j] + h
        dx[j] = xs[j + 1, j] - x[j]
    return xs, dx


_NO_STEP = np.empty(0)


def _bound(b, x, default):
    """Bounds ``b`` (None, a scalar or (P,)) as a float array of ``x``'s shape."""
    if isinstance(b, np.ndarray) and b.shape == x.shape and b.dtype == float:
        return b
    return np.full(x.shape, default) if b is None else np.broadcast_to(np.asarray(b, float), x.shape)


def forward_difference(rows_fn, x, lower=None, upper=None, rel_step=None):
    """Function value (M,) and forward-difference Jacobian (M, P) at ``x`` from one call ``rows_fn(X)`` on the
    (P + 1, P) stack of ``x`` and its steps: the steps of SciPy's ``approx_derivative`` ('2-point', ``rel_step``
    None or per parameter, a step flipped backwards where it would leave the bounds), so ``least_squares(...,
    jac=...)`` follows the path it follows with ``jac="2-point"``."""
    x = np.asarray(x, float)
    xs, dx = _steps(x, _NO_STEP if rel_step is None else np.asarray(rel_step, float), _bound(lower, x, -np.inf),
                    _bound(upper, x, np.inf))
    f = rows_fn(xs)
    return f[0], ((f[1:] - f[0]) / dx[:, None]).T
