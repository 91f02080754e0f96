"""The arm's own geometry from its points, without a machine model: boom foot, joints and link lengths.

The study's model-free reading of the arm (a line on the boom points, the stick's principal axis, the bucket
cluster) generalised to one robust fit: the arm points (those off the body, in the arm's vertical plane) are
projected into that plane and a chain of three segments (boom, stick, tool) from a free boom foot is fitted to
them (SciPy's trust-region least squares compiled in :mod:`sitepose.lidar.trust_region`, soft-L1 loss; the
distances compiled in :mod:`sitepose.lidar.geometry_kernels`), its joints placed where the links meet. The chain
gives the boom and stick lengths and the boom foot directly; the tool length is the reach of the points beyond the
wrist pin (the bucket cluster's extent). It seeds the joint fit of pose and geometry
(:mod:`sitepose.lidar.any_machine`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitepose.lidar.geometry_kernels import chain_distances, forward_difference
from sitepose.lidar.trust_region import least_squares_trf

__all__ = ["ArmChain", "apex_start", "arm_plane_points", "fit_arm_chain"]


@dataclass(frozen=True)
class ArmChain:
    """The fitted chain in the arm plane (s along the heading from the swing axis, z above the ground), metres and
    radians: boom foot (s, z), absolute boom inclination, stick and tool angles relative to the previous link."""

    foot_s_m: float
    foot_z_m: float
    boom_rad: float
    boom_m: float
    stick_rel_rad: float
    stick_m: float
    tool_rel_rad: float
    tool_m: float
    cost_m: float           # mean point distance to the chain (each capped at 0.3 m)
    n_points: int

    def joints(self) -> np.ndarray:
        """Boom foot, boom-stick pin, stick-tool pin and tool tip (4, 2) in the arm plane."""
        return _joints(np.array([self.foot_s_m, self.foot_z_m, self.boom_rad, self.boom_m, self.stick_rel_rad,
                                 self.stick_m, self.tool_rel_rad, self.tool_m]))


def arm_plane_points(points_g, center_xy, heading_rad: float, off_body, half_width_m: float) -> np.ndarray:
    """The arm points in the arm plane, (M, 2) of (s, z): ``off_body`` (N,) bool marks the points away from the body,
    of which those within ``half_width_m`` of the arm's vertical plane and ahead of the swing axis are kept."""
    p = np.asarray(points_g, float)
    d = np.array([np.cos(heading_rad), np.sin(heading_rad)])
    rel = p[:, :2] - np.asarray(center_xy, float)
    s, lat = rel @ d, rel @ np.array([-d[1], d[0]])
    keep = np.asarray(off_body, bool) & (np.abs(lat) < half_width_m) & (s > -0.5)
    return np.stack([s[keep], p[keep, 2]], 1)


def _joints(u):
    fs, fz, a1, l1, a2, l2, a3, l3 = u
    b1, b2, b3 = a1, a1 + a2, a1 + a2 + a3
    p0 = np.array([fs, fz])
    p1 = p0 + l1 * np.array([np.cos(b1), np.sin(b1)])
    p2 = p1 + l2 * np.array([np.cos(b2), np.sin(b2)])
    p3 = p2 + l3 * np.array([np.cos(b3), np.sin(b3)])
    return np.stack([p0, p1, p2, p3])


def _distances(u, sz):
    return chain_distances(np.atleast_2d(u), sz)[0]


def apex_start(sz, foot_m) -> np.ndarray | None:
    """A chain start (8,) from the points alone: the elbow at the arm's highest point (the stick hangs from it in
    most working poses), the stick at the usual 0.48 of the boom towards the outermost point, the tool beyond;
    None where the points give no arm."""
    sz = np.asarray(sz, float)
    if len(sz) < 15:
        return None
    foot = np.asarray(foot_m, float)
    elbow, outer = sz[np.argmax(sz[:, 1])], sz[np.argmax(sz[:, 0])]
    l1, reach = float(np.linalg.norm(elbow - foot)), float(np.linalg.norm(outer - elbow))
    if reach < 0.3 or l1 < 1.0:
        return None
    a1 = float(np.arctan2(elbow[1] - foot[1], elbow[0] - foot[0]))
    b2 = float(np.arctan2(outer[1] - elbow[1], outer[0] - elbow[0]))
    l2 = min(0.48 * l1, 0.8 * reach)
    return np.array([*foot, a1, l1, b2 - a1, l2, -0.5, max(reach - l2, 0.3)])


def fit_arm_chain(sz, starts, lower, upper, scale_m: float = 0.15) -> ArmChain | None:
    """Fit the chain (:class:`ArmChain`) to arm-plane points ``sz`` (M, 2) from each of ``starts`` ((K, 8) or (8,):
    foot s, foot z, boom angle, boom length, stick angle, stick length, tool angle, tool length) within
    ``lower``/``upper`` (8,); the fit of least cost is returned (None entries are skipped).

    The soft-L1 scale ``scale_m`` is about the links' half depth: the points lie on the links' surfaces, not on
    their axes. The tool length is then read from the points (the tool cluster's reach from the wrist pin).
    Returns None with fewer than 15 points.
    """
    sz = np.ascontiguousarray(sz, dtype=float)
    if len(sz) < 15:
        return None
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    best = None
    if isinstance(starts, np.ndarray) and starts.ndim == 1:
        starts = [starts]
    for start in (np.asarray(s0, float) for s0 in starts if s0 is not None):
        u0 = np.clip(start, lo + 1e-6, hi - 1e-6)
        u, _ = least_squares_trf(lambda u: _distances(u, sz),
                                 lambda u: forward_difference(lambda us: chain_distances(us, sz), u, lo, hi)[1], u0,
                                 lo, hi, np.array([0.3, 0.3, 0.2, 0.5, 0.2, 0.3, 0.3, 0.2]), 60, loss="soft_l1",
                                 f_scale=scale_m)
        u = u.copy()
        j = _joints(u)
        # The tool's points: nearer the tool than the other links, and beyond the wrist pin along the stick (or on
        # the tool's axis); the farthest of them from the pin gives the tool's length.
        d_tool = _seg(sz, j[2], j[3])
        stick_dir = (j[2] - j[1]) / max(np.linalg.norm(j[2] - j[1]), 1e-9)
        rel = sz - j[2]
        tool_pts = ((d_tool < np.minimum(_seg(sz, j[0], j[1]), _seg(sz, j[1], j[2]))) & (d_tool < 0.5)
                    & ((rel @ stick_dir > 0) | (d_tool < 0.2)))
        if tool_pts.sum() >= 3:
            u[7] = float(np.clip(np.linalg.norm(rel[tool_pts], axis=1).max(), lo[7], hi[7]))
        cost = float(np.minimum(_distances(u, sz), 0.3).mean())
        if best is None or cost < best.cost_m:
            best = ArmChain(*map(float, u), cost_m=cost, n_points=len(sz))
    return best


def _seg(p, a, b):
    ab = b - a
    t = np.clip((p - a) @ ab / max(ab @ ab, 1e-9), 0, 1)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)
