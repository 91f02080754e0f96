"""Excavator pose from its LiDAR points: the shared kinematic model fitted to the machine's surface.

The machine is the box model of :mod:`sitepose.lidar.machine_model` posed by ``core.kinematics``; its base
(x, y), track yaw, arm heading, boom, stick and bucket angles (and the gripper opening) are fitted to the points by
robust least squares (soft-L1 loss, Levenberg-Marquardt compiled in :mod:`sitepose.lidar.kernels`) of
point-to-surface distances. The start comes from
the study's steps: the base from the minimum-area box of the body, the arm heading from the points beyond the
body, and the boom/stick/bucket angles from a coarse search in the arm plane. The end effector then follows from
the joint angles, even where the tool itself is sparse or hidden. Uncertainty: the fit's covariance
``s^2 (J^T J)^-1`` propagated to the end effector.

References
----------
Chen J., Fang Y., Cho Y.K. (2017/2018), LiDAR-based workspace modelling of excavators for teleoperation (the
study whose pipeline this follows: RANSAC boom, PCA arm, outermost-points end effector, min-area boxes).
Lundeen K.M. et al. (2016), Automation in Construction 65:51-64 (the kinematic chain).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from types import SimpleNamespace

import cv2
import numpy as np
from scipy.optimize import leastsq

from sitepose.core.kinematics import MachineGeometry
from sitepose.lidar.kernels import (
    arm_grid_search,
    fit_machine_lm,
    machine_residuals,
    machine_residuals_and_differences,
    sine_model,
    soft_l1_residuals,
)
from sitepose.lidar.machine_model import (
    SUPERSTRUCTURE,
    BoxSet,
    box_dims,
    end_effector_point,
    machine_boxes,
)

__all__ = ["ExcavatorEstimate", "estimate_excavator", "ground_frame", "soft_l1_residuals"]


@dataclass(frozen=True)
class ExcavatorEstimate:
    """One machine's pose in the scan frame. Angles in degrees; falsy with ``reason`` when it could not be made."""

    base_m: np.ndarray
    track_yaw_deg: float
    swing_deg: float            # arm heading about the ground normal, in the scan frame
    boom_deg: float             # boom inclination above the ground
    arm_deg: float              # stick relative to the boom (core.kinematics' "stick")
    bucket_deg: float
    end_effector_m: np.ndarray
    gripper_opening_deg: float | None
    tool: str
    end_effector_std_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    rms_m: float = np.nan
    n_points: int = 0
    params: np.ndarray = field(default_factory=lambda: np.zeros(0), compare=False)
    reason: str = ""
    method: str = "kinematic fit"
    geometry: dict | None = field(default=None, compare=False)     # estimated link lengths and body, with std

    def __bool__(self) -> bool:
        return not self.reason

    def to_dict(self) -> dict:
        """Output contract v2 names (docs/contracts.md): ``boom_abs_deg``, ``stick_rel_deg``, ``bucket_rel_deg``,
        their absolute inclinations, ``tip_m`` (bucket tip or gripper centre, scan frame) and ``reason``."""
        from sitepose.core.poses import jsonable

        stick_abs = self.boom_deg + self.arm_deg
        return jsonable({"method": self.method, "base_m": self.base_m, "track_yaw_deg": self.track_yaw_deg,
                         "swing_deg": self.swing_deg, "boom_abs_deg": self.boom_deg,
                         "stick_rel_deg": self.arm_deg, "bucket_rel_deg": self.bucket_deg,
                         "stick_abs_deg": stick_abs, "bucket_abs_deg": stick_abs + self.bucket_deg,
                         "tip_m": self.end_effector_m, "tip_std_m": self.end_effector_std_m, "frame": "scan",
                         "gripper_opening_deg": self.gripper_opening_deg, "tool": self.tool, "rms_m": self.rms_m,
                         "n_points": self.n_points, "geometry": self.geometry, "reason": self.reason or None})


def failed_estimate(reason: str, n_points: int = 0) -> ExcavatorEstimate:
    nan3 = np.full(3, np.nan)
    return ExcavatorEstimate(nan3, np.nan, np.nan, np.nan, np.nan, np.nan, nan3, None, "", nan3, np.nan, n_points,
                             reason=reason)


def ground_frame(normal, offset_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotation ``R`` (rows e1, e2, n) and origin ``o`` with ``p_ground = R (p - o)``; ground at z = 0."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    e1 = np.array([1.0, 0, 0]) - n[0] * n
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(n, e1), n]), n * offset_m


def _wrap(a):
    return np.arctan2(np.sin(a), np.cos(a))


def fit_pose(params):
    """(base (3,), track yaw rad, joint angles q (4,)) of a fit's parameter vector, ground frame."""
    return _q(params)


def _q(params):
    x, y, psi, theta, boom, stick, bucket = params[:7]
    return np.array([x, y, 0.0]), psi, np.array([_wrap(theta - psi), boom, stick, bucket])


def _residuals_batch(xs, pts, geometry, tool):
    """Point-to-model distance (K, N) for K parameter vectors (K, P)."""
    dims, halves, _ = box_dims(geometry, tool)
    return machine_residuals(np.ascontiguousarray(np.atleast_2d(xs), dtype=float),
                             np.ascontiguousarray(pts, dtype=float), dims, halves, tool == "gripper")


def _residuals(x, pts, geometry, tool):
    return _residuals_batch(x, pts, geometry, tool)[0]


def _residuals_and_jacobian(x, pts, geometry, tool):
    """Residuals (N,) at ``x`` and their forward differences (N, P); each point keeps the box it is nearest to at
    ``x`` (the derivative of the minimum away from its switching points)."""
    dims, halves, _ = box_dims(geometry, tool)
    return machine_residuals_and_differences(np.asarray(x, float), np.ascontiguousarray(pts, dtype=float), dims,
                                             halves, tool == "gripper", 1e-4)


def _arm_plane_search(pts, geometry, center, theta):
    """Coarse grid over (boom, stick, bucket): mean distance of arm points to the three link segments, 2D."""
    b = geometry.body
    d = np.array([np.cos(theta), np.sin(theta)])
    rel = pts[:, :2] - center
    s = rel @ d
    lat = rel @ np.array([-d[1], d[0]])
    arm = (np.abs(lat) < 0.7) & ((s > 0.6) | (pts[:, 2] > b.track_height_m + b.house_height_m
                                               + 0.15))
    sz = np.stack([s[arm], pts[arm, 2]], 1)
    if len(sz) < 5:
        return None
    if len(sz) > 80:
        sz = sz[np.linspace(0, len(sz) - 1, 80).astype(int)]
    lo, hi = np.asarray(geometry.limits.lower_rad), np.asarray(geometry.limits.upper_rad)
    lo3, hi3 = np.array([lo[1], lo[2], max(lo[3], -2.0)]), np.array([hi[1], hi[2], min(hi[3], 0.5)])
    p0 = np.array([geometry.boom_foot_x_m, geometry.boom_foot_z_m])

    s_m, z_m = np.ascontiguousarray(sz[:, 0]), np.ascontiguousarray(sz[:, 1])
    lengths = np.array([geometry.boom_m, geometry.stick_m, geometry.bucket_m], float)

    def best(grid):
        return arm_grid_search(s_m, z_m, p0, lengths, *(np.asarray(g_, float) for g_ in grid), 0.6)

    # Coarse to fine: a 10 x 10 x 5 grid over the limits, then a 5 x 5 x 5 grid around its best cell.
    n = np.array([10, 10, 5])
    step = (hi3 - lo3) / (n - 1)
    x = best([np.linspace(lo3[i], hi3[i], n[i]) for i in range(3)])
    x = best([np.clip(np.linspace(x[i] - step[i], x[i] + step[i], 5), lo3[i], hi3[i]) for i in range(3)])
    return x


def estimate_excavator(points_m, geometry: MachineGeometry, ground_normal=(0, 0, 1), ground_offset_m: float = 0.0,
                       *, tool: str | None = None, scanner_xy_m=(0.0, 0.0), max_points: int = 200,
                       max_nfev: int | None = None, previous: ExcavatorEstimate | None = None, solver: str = "compiled",
                       rng=None) -> ExcavatorEstimate:
    """Fit one machine's pose to its points (N, 3), scan frame; ``tool`` None tries bucket and gripper.

    ``previous``: this machine's estimate from the last update of a stream (its ``params``, ground frame). Its pose
    starts the fit; when that fits within 5 cm rms, the starts from the points alone are skipped.
    ``solver``: "compiled" (:func:`sitepose.lidar.kernels.fit_machine_lm`, 20 evaluations a fit by default) or
    "minpack" (SciPy's, 12), which machines of unknown size use.

    Returns angles in degrees, the base (swing axis at ground) and end effector in the scan frame, and the end
    effector's 1-sigma uncertainty from the fit.
    """
    p = np.asarray(points_m, float)
    p = p[np.isfinite(p).all(1)] if len(p) else p.reshape(0, 3)
    if len(p) < 30:
        return failed_estimate(f"excavator: {len(p)} points, need at least 30", len(p))
    rng = np.random.default_rng(rng)
    fit = _fitter(solver, max_nfev)
    r_g, o_g = ground_frame(ground_normal, ground_offset_m)
    pg = (p - o_g) @ r_g.T
    sub = _uniform_subsample(pg, max_points, rng)
    fitted = None
    if previous is not None and len(previous.params) >= 7:
        # The last pose replaces the starts from the points (their arm-plane search and the retries); the tool
        # is chosen afresh, as below, so that a wrong first choice does not stick.
        warm = fit(previous.params[:7], sub, geometry, "bucket")
        if _rms(warm) < 0.05:
            fitted = _choose_tool(warm, sub, geometry, tool, fit)
            fitted = fitted if _rms(fitted[0]) < 0.05 else None
    if fitted is None:
        scanner = ((np.array([*scanner_xy_m, 0.0]) - o_g) @ r_g.T)[:2]
        fitted = _cold_fit(pg, sub, geometry, tool, scanner, fit)
    if fitted is None:
        return failed_estimate("excavator: no arm points beyond the body", len(p))
    return _estimate(*fitted, geometry, r_g, o_g, len(p))


def _cold_fit(pg, sub, geometry, tool, scanner, fit):
    """The fit from the points alone (ground frame): (fit, tool name), or None without arm points."""
    b = geometry.body
    th = b.track_height_m
    body_top = th + b.house_height_m
    body_level = pg[pg[:, 2] < body_top] if (pg[:, 2] < body_top).sum() >= 5 else pg
    # Starts: the body's median and its min-area box (with the arm's corridor cut out), each with the arm
    # heading seen from there; the second start is tried only when the first fit is poor.
    res, tried, starts = None, [], []
    for start in range(2):
        center = np.median(body_level[:, :2], axis=0)      # the body holds most points: robust to the arm's
        theta0 = _arm_heading(pg, center, body_top)
        psi0 = theta0
        if start == 0:
            d = np.array([np.cos(theta0), np.sin(theta0)])
            rel = pg[:, :2] - center
            corridor = (np.abs(rel @ np.array([-d[1], d[0]])) < 0.6) & (rel @ d > 1.2)
            low = (pg[:, 2] < th + 0.1) & ~corridor
            if low.sum() < 5:
                continue
            center, psi0 = _body_rect(pg[low], scanner)
            theta0 = _arm_heading(pg, center, body_top)
        angles = _arm_plane_search(pg, geometry, center, theta0)
        if angles is None:
            continue
        starts.append(np.array([*center, psi0, theta0, *angles]))
        r = fit(starts[-1], sub, geometry, "bucket")
        tried.append(r)
        if _rms(r) < 0.05:
            break
    if not tried:
        return None
    res = min(tried, key=_cost)
    if _rms(res) > 0.05:
        # Still poor: the tracks a quarter turn off (the box's long side was hidden), or the heading off.
        for shift in ((2, np.pi / 2), (3, 0.3), (3, -0.3)):
            x1 = res.x.copy()
            x1[shift[0]] += shift[1]
            tried.append(fit(x1, sub, geometry, "bucket"))
            if _rms(tried[-1]) < 0.05:
                break
        res = min(tried, key=_cost)
    res, tl = _choose_tool(res, sub, geometry, tool, fit)
    if tool != "bucket" and _rms(res) > 0.05:
        # A poor fit may be a gripper machine whose bucket fit went astray: the gripper from the first starts.
        best = min((fit(np.r_[x0, 0.6], sub, geometry, "gripper") for x0 in starts), key=_cost)
        if _cost(best) < _cost(res):
            res, tl = best, "gripper"
    return res, tl


def _choose_tool(res, sub, geometry, tool, fit):
    """(fit, tool name) from a bucket fit ``res``: its tool angle retried, then the gripper where it fits better."""
    res = _retry_tool_angle(res, sub, geometry, fit)
    if tool == "bucket":
        return res, "bucket"
    # Gripper or bucket: the gripper model at a few openings and tool angles (one jaw alone fits several), started
    # from the bucket fit; the two best candidates are fitted (a tight fit can still hold a jaw on the wrong side,
    # so the fit's rms cannot tell when the second is needed).
    lo_k, hi_k = geometry.limits.lower_rad[3] + 1e-3, geometry.limits.upper_rad[3] - 1e-3
    cand = _tool_grid(res.x, np.clip(res.x[6] + np.radians([0, -40, 40, -80]), lo_k, hi_k),
                      np.radians([15, 35, 55, 80]))
    costs = np.minimum(_residuals_batch(cand, sub, geometry, "gripper"), 0.3).mean(1)
    if tool == "gripper" or costs.min() < _cost(res):
        fits = [fit(cand[i], sub, geometry, "gripper") for i in np.argsort(costs, kind="stable")[:2]]
        return _retry_tool_angle(min(fits, key=_cost), sub, geometry, fit, "gripper"), "gripper"
    return res, "bucket"


def _rms(res) -> float:
    return float(np.sqrt(np.mean(res.fun**2)))


def _estimate(res, tl, geometry, r_g, o_g, n_points) -> ExcavatorEstimate:
    """The estimate (scan frame) of a fit in the ground frame ``(r_g, o_g)``."""
    x = res.x
    base_g, psi, q = _q(x)
    opening = float(x[7]) if tl == "gripper" else 0.0
    ee_g = end_effector_point(geometry, base_g, psi, q, tl, opening)
    # Uncertainty: covariance of the parameters from the Jacobian, propagated to the end effector. A joint no point
    # measures (a tool in shadow) lies anywhere within its limits: a uniform prior's information, 12 / range^2, is
    # added to the points' (alone they leave it in the null space, where the pseudo-inverse gives it a std of 0).
    jac = res.jac
    dof = max(len(res.fun) - len(x), 1)
    s2 = float(np.sum(res.fun**2) / dof)
    lo = np.r_[geometry.limits.lower_rad[1:], 0.0][:len(x) - 4]
    hi = np.r_[geometry.limits.upper_rad[1:], np.radians(120)][:len(x) - 4]
    info = np.r_[np.zeros(4), 12.0 / np.maximum(hi - lo, 1e-6) ** 2]
    try:
        cov = np.linalg.pinv(jac.T @ jac + s2 * np.diag(info)) * s2
        eps = 1e-5
        je = (_end_effectors(geometry, x + eps * np.eye(len(x)), tl) - ee_g).T / eps
        ee_std = np.sqrt(np.clip(np.diag(je @ cov @ je.T), 0, None))
    except np.linalg.LinAlgError:
        ee_std = np.full(3, np.nan)
    to_scan = r_g.T
    heading = _wrap(psi + q[0])
    swing_scan = float(np.degrees(np.arctan2(*(to_scan @ [np.cos(heading), np.sin(heading), 0])[[1, 0]])))
    track_scan = float(np.degrees(np.arctan2(*(to_scan @ [np.cos(psi), np.sin(psi), 0])[[1, 0]])))
    return ExcavatorEstimate(
        base_m=to_scan @ base_g + o_g, track_yaw_deg=track_scan, swing_deg=swing_scan,
        boom_deg=float(np.degrees(q[1])), arm_deg=float(np.degrees(q[2])), bucket_deg=float(np.degrees(q[3])),
        end_effector_m=to_scan @ ee_g + o_g, gripper_opening_deg=float(np.degrees(opening)) if tl == "gripper"
        else None, tool=tl, end_effector_std_m=ee_std, rms_m=_rms(res),
        n_points=n_points, params=x)


def _cost(r) -> float:
    """A fit's robust cost: mean point distance, each capped at 0.3 m (what compares fits and starts)."""
    return float(np.minimum(np.abs(r.fun), 0.3).mean())


def _tool_grid(x, angles, openings=None):
    """Copies of the pose ``x`` with the tool angle (index 6) at each of ``angles`` and, when given, the gripper
    opening (index 7) at each of ``openings`` (angle-major order): (len(angles) [* len(openings)], 7 or 8)."""
    a = np.asarray(angles, float)
    if openings is None:
        cand = np.repeat(np.asarray(x, float)[None, :7], len(a), 0)
        cand[:, 6] = a
        return cand
    o = np.asarray(openings, float)
    cand = np.repeat(np.asarray(x, float)[None, :6], len(a) * len(o), 0)
    return np.concatenate([cand, np.repeat(a, len(o))[:, None], np.tile(o, len(a))[:, None]], 1)


def _retry_tool_angle(res, pts, geometry, fit, tool="bucket"):
    """The tool is the loosest part (a small, often shadowed link): if another tool angle over its range (and, for
    the gripper, another opening; with the compiled solver, the stick also 0.15 rad either way), the rest held,
    scores better than the fit, refit from there and keep the better of the two."""
    lo, hi = geometry.limits.lower_rad[3], geometry.limits.upper_rad[3]
    lo2, hi2 = geometry.limits.lower_rad[2], geometry.limits.upper_rad[2]
    cand = np.concatenate([_tool_grid(np.r_[res.x[:5], np.clip(res.x[5] + ds, lo2, hi2), res.x[6:]],
                                      np.linspace(lo, hi, 14)[1:-1],
                                      np.radians([15, 35, 55, 80]) if tool == "gripper" else None)
                           for ds in fit.stick_offsets_rad])
    costs = np.minimum(_residuals_batch(cand, pts, geometry, tool), 0.3).mean(1)
    if costs.min() >= _cost(res):
        return res
    alt = fit(cand[int(np.argmin(costs))], pts, geometry, tool)
    return alt if _cost(alt) < _cost(res) else res


def _uniform_subsample(pts, max_points, rng):
    """About ``max_points`` points spread evenly over the machine: one random point per cell of a coarse grid
    (the cell grows with the point count as for a surface, so one or two passes suffice)."""
    if len(pts) <= max_points:
        return pts
    order = rng.permutation(len(pts))
    q = pts[order]
    cell = 0.1 * np.sqrt(len(pts) / max_points)
    for _ in range(3):
        k = np.floor((q - q.min(0)) / cell).astype(np.int64)
        key = (k[:, 0] * (k[:, 1].max() + 1) + k[:, 1]) * (k[:, 2].max() + 1) + k[:, 2]
        _, first = np.unique(key, return_index=True)
        if len(first) <= 1.2 * max_points:
            break
        cell *= np.sqrt(len(first) / max_points)
    return q[np.sort(first)[:max_points]] if len(first) > max_points else q[first]


def _body_rect(pts, scanner):
    """Centre and long-side yaw of the minimum-area box of the body's points, pushed away from the scanner."""
    (cx, cy), (w, h), ang = cv2.minAreaRect(pts[:, :2].astype(np.float32))
    center = np.array([cx, cy])
    view = center - scanner
    center = center + 0.35 * view / max(np.linalg.norm(view), 1e-6)    # only the near side is seen
    return center, float(np.radians(ang) + (0.0 if w >= h else np.pi / 2))


def _arm_heading(pg, center, body_top):
    """Arm heading: the peak direction of points above the house or beyond the body, seen from the swing axis."""
    rel = pg[:, :2] - center
    rad = np.linalg.norm(rel, axis=1)
    cand = ((pg[:, 2] > body_top + 0.1) & (rad > 1.2)) | (rad > 1.9)
    if cand.sum() < 5:
        cand = rad >= np.quantile(rad, 0.8)
    ang = np.arctan2(rel[cand, 1], rel[cand, 0])
    hist, edges = np.histogram(ang, bins=36, range=(-np.pi, np.pi), weights=rad[cand])
    hist = hist + np.roll(hist, 1) + np.roll(hist, -1)
    peak = (edges[:-1] + np.pi / 36)[int(np.argmax(hist))]
    near = np.abs(_wrap(ang - peak)) < np.radians(25)
    return float(np.arctan2(np.sin(ang[near]).sum(), np.cos(ang[near]).sum()))


_SOFT_L1_SCALE_M = 0.05
_X_SCALE = np.array([0.5, 0.5, 0.3, 0.3, 0.2, 0.2, 0.3, 0.3])      # parameter scales for the solver (m, rad)


def _sine_start(x0, geometry, tool):
    """The solver's start ``u0`` for pose ``x0`` and the joint limits (lo, hi) of its parameters 4..: the limits
    enter as ``x = lo + (hi - lo) (1 + sin u) / 2``, the start pulled 2 % inside them (sin' vanishes there)."""
    grip = tool == "gripper"
    lo = np.array([*geometry.limits.lower_rad[1:], *([0.0] if grip else [])])
    hi = np.array([*geometry.limits.upper_rad[1:], *([np.radians(120)] if grip else [])])
    u0 = np.array(x0, float)
    x = np.clip(u0[4:], lo + 0.02 * (hi - lo), hi - 0.02 * (hi - lo))
    u0[4:] = np.arcsin(2 * (x - lo) / (hi - lo) - 1)
    return u0, lo, hi


def _fit(x0, pts, geometry, tool, max_nfev):
    """Robust fit of the pose parameters ``x0`` (7, or 8 with the gripper opening) to the points.

    Soft-L1 loss (scale 5 cm) and the joint limits, solved by Levenberg-Marquardt in compiled code
    (:func:`sitepose.lidar.kernels.fit_machine_lm`): the loss enters as the residual transform ``sqrt(rho(r))``
    (the same cost) and the limits as ``x = lo + (hi - lo) (1 + sin u) / 2``.
    Returns ``x``, the raw residuals ``fun`` (N,) and Jacobian ``jac`` (N, P) at ``x``, and ``nfev``.
    """
    u0, lo, hi = _sine_start(x0, geometry, tool)
    dims, halves, _ = box_dims(geometry, tool)
    x, r, j, nfev = fit_machine_lm(u0, np.ascontiguousarray(pts, dtype=float), dims, halves, tool == "gripper", lo, hi,
                                   _X_SCALE[: len(u0)], max_nfev, 1e-3, 1e-3, _SOFT_L1_SCALE_M)
    return SimpleNamespace(x=x, fun=r, jac=j, nfev=nfev)


def _fit_minpack(x0, pts, geometry, tool, max_nfev):
    """:func:`_fit` by SciPy's MINPACK (``leastsq``, lmder) on the same transformed problem: the solver
    that machines of unknown size (:mod:`sitepose.lidar.any_machine`) were measured and tested with."""
    u0, lo, hi = _sine_start(x0, geometry, tool)
    half = (hi - lo) / 2
    last: dict = {}                 # the solver asks for the Jacobian where it has just evaluated: one evaluation
    dims, halves, _ = box_dims(geometry, tool)
    pts_c = np.ascontiguousarray(pts, dtype=float)

    def evaluate(u):
        if "u" not in last or not np.array_equal(u, last["u"]):
            x, r, j, rt, jt = sine_model(u, lo, half, pts_c, dims, halves, tool == "gripper", _SOFT_L1_SCALE_M)
            last.update(u=u.copy(), x=x, r=r, j=j, rt=rt, jt=jt)
        return last

    # leastsq: the MINPACK call of least_squares(method="lm") (the same lmder, tolerances, factor 100 and
    # diag 1 / x_scale: the same path) without its wrappers, which took 40 % of the fits' time (profiled).
    u, _, info, *_ = leastsq(lambda u: evaluate(u)["rt"], u0, Dfun=lambda u: evaluate(u)["jt"], full_output=True,
                             ftol=1e-3, xtol=1e-3, gtol=1e-8, maxfev=max_nfev, factor=100.0,
                             diag=1 / _X_SCALE[: len(u0)])
    e = evaluate(u)
    return SimpleNamespace(x=e["x"], fun=e["r"], jac=e["j"], nfev=int(info["nfev"]))


@dataclass(frozen=True)
class _Fitter:
    """A solver, the stick offsets its tool retry tries, and its evaluation budget: ``fitter(x0, pts, g, tool)``."""

    fit: Callable
    stick_offsets_rad: tuple
    max_nfev: int

    def __call__(self, x0, pts, geometry, tool):
        return self.fit(x0, pts, geometry, tool, self.max_nfev)


# The compiled solver makes a fit cheap enough for a wider tool retry (it found a gripper a joint off on the
# project's scenes); MINPACK keeps the retry the unknown-size machines were measured with.
_SOLVERS = {"compiled": (_fit, (0.0, -0.15, 0.15), 20), "minpack": (_fit_minpack, (0.0,), 12)}


def _fitter(solver: str = "compiled", max_nfev: int | None = None) -> _Fitter:
    if solver not in _SOLVERS:
        raise ValueError(f"solver: {solver!r}, expected one of {sorted(_SOLVERS)}")
    fn, offsets, nfev = _SOLVERS[solver]
    return _Fitter(fn, offsets, nfev if max_nfev is None else max_nfev)


def _end_effectors(geometry, xs, tool):
    """End effectors (K, 3), ground frame, of K parameter vectors (K, 7 or 8) at once (as ``end_effector_point``)."""
    from sitepose.core.kinematics import forward_kinematics

    xs = np.atleast_2d(xs)
    psi = xs[:, 2]
    q = np.stack([_wrap(xs[:, 3] - psi), xs[:, 4], xs[:, 5], xs[:, 6]], 1)
    kp = forward_kinematics(geometry, q)                                  # (K, 4, 3), machine frame
    c, s = np.cos(psi), np.sin(psi)
    world = np.stack([kp[..., 0] * c[:, None] - kp[..., 1] * s[:, None],
                      kp[..., 0] * s[:, None] + kp[..., 1] * c[:, None], kp[..., 2]], -1)
    world[..., :2] += xs[:, None, :2]
    if tool == "gripper":
        return world[:, 2] + np.cos(xs[:, 7] / 2)[:, None] * (world[:, 3] - world[:, 2])
    return world[:, 3]


def body_boxes(estimate: ExcavatorEstimate, geometry: MachineGeometry, ground_normal=(0, 0, 1),
               ground_offset_m: float = 0.0):
    """The fitted machine's superstructure boxes (house, cab) in the scan frame: what d3 measures to."""
    r_g, o_g = ground_frame(ground_normal, ground_offset_m)
    base, psi, q = _q(estimate.params)
    boxes = machine_boxes(geometry, base, psi, q, estimate.tool,
                          estimate.params[7] if estimate.tool == "gripper" else 0.0).subset(SUPERSTRUCTURE)
    return BoxSet(boxes.centers_m @ r_g + o_g, np.einsum("ij,bjk->bik", r_g.T, boxes.rotations), boxes.half_m,
                  boxes.names)


def keypoints_scan(estimate: ExcavatorEstimate, geometry: MachineGeometry, ground_normal=(0, 0, 1),
                   ground_offset_m: float = 0.0) -> np.ndarray:
    """The fitted machine's four keypoints (boom foot, boom-stick, stick-bucket, tip), scan frame, (4, 3)."""
    from sitepose.core.kinematics import forward_kinematics

    r_g, o_g = ground_frame(ground_normal, ground_offset_m)
    base, psi, q = _q(estimate.params)
    c, s = np.cos(psi), np.sin(psi)
    kp = base + forward_kinematics(geometry, q) @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1.0]])
    return kp @ r_g + o_g
