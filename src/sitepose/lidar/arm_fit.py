"""The arm refitted on its own points: boom, stick and tool boxes with free lengths, apart from the body.

The joint fit of :mod:`sitepose.lidar.any_machine` scales one box model (body, boom foot, links) to the points; its
body's proportions rarely match a machine of unknown make, and the body's many points then pull the arm. Here the
points off the fitted body are fitted with the arm's boxes alone (the same sections as the box model: boom, stick,
bucket or two gripper fingers), the arm plane's heading and lateral offset, the boom foot's height, the three link
angles and lengths (and the gripper's opening) within the caller's bounds; the boom foot's distance ahead of the
swing axis stays the joint fit's (along the boom line it trades against the boom's length).
:mod:`sitepose.lidar.any_machine` holds the foot's height at the joint fit's too (hidden in the house, it let the
boom tilt about its visible part) and starts in the joint fit's arm plane: distances to the boxes are unsigned, so
from a side view's start a few tenths off sideways the arm slides a link's width towards the scanner (its points
then on the boxes' back faces) at little cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitepose.lidar.geometry_kernels import arm_parts, arm_rows, forward_difference
from sitepose.lidar.trust_region import least_squares_trf

__all__ = ["ArmFit", "arm_boxes", "arm_cost", "arm_costs", "arm_tool_point", "fit_arm", "refit_arm"]

_SCALE_M = 0.05                  # soft-L1 scale, as the pose fit's


def _chain(v, foot_x_m: float):
    """Absolute link angles (b1, b2, b3) and the arm-plane points (s, z) of the boom foot, boom-stick and
    stick-tool pins of arm vector ``v``."""
    fz, a1, l1, a2, l2, a3 = v[2], v[3], v[4], v[5], v[6], v[7]
    b1, b2, b3 = a1, a1 + a2, a1 + a2 + a3
    p0 = np.array([foot_x_m, fz])
    p1 = p0 + l1 * np.array([np.cos(b1), np.sin(b1)])
    p2 = p1 + l2 * np.array([np.cos(b2), np.sin(b2)])
    return (b1, b2, b3), (p0, p1, p2)


@dataclass(frozen=True)
class ArmFit:
    """The refitted arm: ``v`` = (lateral offset m, heading rad, foot z m, boom angle, boom m, stick angle (rel.),
    stick m, tool angle (rel.), tool m[, opening rad]); its robust cost (mean distance capped at 0.3 m)."""

    v: np.ndarray
    tool: str
    cost_m: float
    n_points: int


def arm_boxes(v, base_xy, foot_x_m: float, link_width_m: float, bucket_width_m: float, tool: str):
    """Centres (B, 3), rotations (B, 3, 3) and half sizes (B, 3) of the arm's boxes (boom, stick, tool or two
    fingers) for the arm vector ``v`` (:class:`ArmFit`), with the sections of
    :func:`sitepose.lidar.machine_model.machine_boxes_batch` (the fit's compiled residuals pose the same boxes:
    :func:`sitepose.lidar.geometry_kernels.arm_parts`)."""
    lat, theta, l1, l2, l3 = v[0], v[1], v[4], v[6], v[8]
    d = np.array([np.cos(theta), np.sin(theta), 0.0])
    n = np.array([-d[1], d[0], 0.0])
    ez = np.array([0.0, 0.0, 1.0])
    origin = np.array([base_xy[0], base_xy[1], 0.0]) + lat * n
    (b1, b2, b3), (p0, p1, p2) = _chain(v, foot_x_m)
    lw = link_width_m
    links = [(p0, b1, l1, [l1 / 2, lw / 2, 0.65 * lw]), (p1, b2, l2, [l2 / 2, lw / 2, lw / 2])]
    if tool == "gripper":
        half = [l3 / 2, 0.3 * bucket_width_m, 0.06]
        links += [(p2, b3 + v[9] / 2, l3, half), (p2, b3 - v[9] / 2, l3, half)]
    else:
        links.append((p2, b3, l3, [l3 / 2, bucket_width_m / 2, 0.225 * l3]))
    centers, rots, halves = [], [], []
    for start, ang, length, h in links:
        ca, sa = np.cos(ang), np.sin(ang)
        mid = start + 0.5 * length * np.array([ca, sa])
        centers.append(origin + mid[0] * d + mid[1] * ez)
        a0, a1 = ca * d[0], ca * d[1]         # along the link: ca d + sa ez; the columns along, n, along x n
        rots.append(np.array([[a0, n[0], -(sa * n[1])], [a1, n[1], sa * n[0]], [sa, 0.0, a0 * n[1] - a1 * n[0]]]))
        halves.append(h)
    return np.array(centers), np.array(rots), np.array(halves, float)


def _kernel_args(base_xy, foot_x_m, lw, bw, tool, n_per_link) -> tuple:
    """The arm's geometry as :func:`geometry_kernels.arm_parts` and ``arm_rows`` take it."""
    return (np.asarray(base_xy, float)[:2].copy(), float(foot_x_m), float(lw), float(bw), tool == "gripper",
            np.asarray(n_per_link, np.int64))


def arm_cost(points_g, v, base_xy, foot_x_m: float, link_width_m: float, bucket_width_m: float, tool: str,
             coverage: float = 0.5, n_per_link=(0, 4, 4)) -> float:
    """The fit's robust cost of arm vector ``v``: mean point distance to the arm's boxes (each capped at 0.3 m) plus
    ``coverage`` x the mean distance of the links' axis samples (``n_per_link`` on the boom, stick and tool) beyond
    their reach from every point (capped 0.5 m); the reach is the link's smaller half section plus 7 cm (the nearest
    surface point of a link seen from any side lies within it)."""
    return float(arm_costs(points_g, np.atleast_2d(v), base_xy, foot_x_m, link_width_m, bucket_width_m, tool,
                           coverage, n_per_link)[0])


def arm_costs(points_g, vs, base_xy, foot_x_m: float, link_width_m: float, bucket_width_m: float, tool: str,
              coverage: float = 0.5, n_per_link=(0, 4, 4)) -> np.ndarray:
    """:func:`arm_cost` of each of arm vectors ``vs`` (K, P), (K,)."""
    pts = np.ascontiguousarray(points_g, dtype=float)
    r, cover = arm_parts(np.ascontiguousarray(np.atleast_2d(vs), dtype=float), pts,
                         *_kernel_args(base_xy, foot_x_m, link_width_m, bucket_width_m, tool, n_per_link))
    cost = np.minimum(r, 0.3).mean(1)
    return cost + coverage * cover.mean(1) if coverage else cost


def fit_arm(points_g, v0, base_xy, foot_x_m: float, link_width_m: float, bucket_width_m: float, tool: str,
            lower, upper, ratio_prior: bool = True, max_nfev: int = 30, coverage: float = 0.5,
            n_per_link=(0, 4, 4)) -> ArmFit:
    """Fit the arm vector (:class:`ArmFit`) to arm points (N, 3), ground frame, from ``v0`` within
    ``lower``/``upper``. ``ratio_prior``: a weak prior on the stick and tool against the boom. ``coverage``: the
    weight of the model-to-points term (samples along the links' axes farther from every point than the link's
    half section: a link laid where no points are). SciPy's trust-region solver (its compiled twin,
    :mod:`sitepose.lidar.trust_region`); the residuals of the vector and of its forward-difference steps come from
    one compiled call (:func:`geometry_kernels.forward_difference`)."""
    pts = np.ascontiguousarray(points_g, dtype=float)
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    u0 = np.clip(np.asarray(v0, float), lo + 1e-6, hi - 1e-6)
    lat0, theta0 = u0[0], u0[1]
    k_cov = np.sqrt(coverage * len(pts) / max(sum(n_per_link), 1))      # 0 without coverage: no coverage rows
    geo = _kernel_args(base_xy, foot_x_m, link_width_m, bucket_width_m, tool, n_per_link)

    def rows(us):
        return arm_rows(np.ascontiguousarray(us, dtype=float), pts, *geo, _SCALE_M, k_cov, lat0, theta0, ratio_prior)

    x, _ = least_squares_trf(lambda u: rows(u[None])[0], lambda u: forward_difference(rows, u, lo, hi)[1], u0, lo,
                             hi, np.r_[0.1, 0.05, 0.2, 0.05, 0.3, 0.1, 0.2, 0.2, 0.1, 0.2][: len(u0)], max_nfev)
    return ArmFit(x, tool, float(arm_costs(pts, x[None], base_xy, foot_x_m, link_width_m, bucket_width_m, tool,
                                           coverage, n_per_link)[0]), len(pts))


def arm_tool_point(v, base_xy, foot_x_m: float, tool: str) -> np.ndarray:
    """The tool point (3,), ground frame, of arm vector ``v``: the bucket's tip, or the midpoint of the finger tips."""
    lat, theta, l3 = v[0], v[1], v[8]
    (_, _, b3), (_, _, p2) = _chain(v, foot_x_m)
    reach = l3 * (np.cos(v[9] / 2) if tool == "gripper" else 1.0)
    t = p2 + reach * np.array([np.cos(b3), np.sin(b3)])
    d = np.array([np.cos(theta), np.sin(theta)])
    return np.r_[np.asarray(base_xy, float) + lat * np.array([-d[1], d[0]]) + t[0] * d, t[1]]


def refit_arm(arm_points_g, v0, base_xy, foot_x_m: float, link_width_m: float, bucket_width_m: float, tool: str,
              lower, upper, *, stick_factors=(0.7, 0.85, 1.0), tool_deg=tuple(range(-150, 31, 30)),
              tool_of_stick=(0.4,), opening_rad: float = 0.7, top_k: int = 3, coverage: float = 0.3,
              max_nfev: int = 30) -> ArmFit | None:
    """The arm refitted from ``v0`` (the joint fit's arm, tool ``tool``) and from a grid of starts: bucket and
    gripper, the stick at ``stick_factors`` of its length, the tool at each of ``tool_deg`` (the joint fit often
    lays the stick over the tool's points and folds the tool where no points are) and at the joint fit's length and
    ``tool_of_stick`` of the start's stick (the joint fit's tool often reaches for points beyond it, a load's, at
    its 2 m bound: the stick, both its pins seen, is the better measure; 0.4 = the data sheets' 0.19 / 0.48 of the
    boom, as the ratio prior). The ``top_k`` starts of least cost (:func:`arm_cost`) and ``v0`` are fitted
    (:func:`fit_arm`); the fit of least cost is returned.
    ``lower``/``upper``: bounds of the 9 arm entries (the opening's are 0-120 deg). None with fewer than 15 points.
    """
    pts = np.ascontiguousarray(arm_points_g, dtype=float)
    if len(pts) < 15:
        return None
    geo = (base_xy, foot_x_m, link_width_m, bucket_width_m)
    v0 = np.asarray(v0, float)
    starts = []
    for tl in ("bucket", "gripper"):
        tail = [v0[9] if (tl == tool and len(v0) > 9) else opening_rad] if tl == "gripper" else []
        grid = [(v0[6] * f, a, length) for f in stick_factors
                for length in (v0[8], *(r * v0[6] * f for r in tool_of_stick)) for a in np.radians(tool_deg)]
        vs = np.empty((len(grid), 9 + len(tail)))
        vs[:, :6] = v0[:6]
        vs[:, 6:9] = grid
        vs[:, 9:] = tail
        starts += [(c, tl, v) for c, v in zip(arm_costs(pts, vs, *geo, tl, coverage), vs)]
    starts.sort(key=lambda s: s[0])
    own = [(0.0, tool, v0)]
    best = None
    for _, tl, v in own + starts[:top_k]:
        lo = np.r_[lower, [0.0] if tl == "gripper" else []]
        hi = np.r_[upper, [np.radians(120)] if tl == "gripper" else []]
        f = fit_arm(pts, v, base_xy, foot_x_m, link_width_m, bucket_width_m, tl, lo, hi, coverage=coverage,
                    max_nfev=max_nfev)
        if best is None or f.cost_m < best.cost_m:
            best = f
    return best
