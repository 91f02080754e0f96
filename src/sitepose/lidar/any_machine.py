"""An excavator of unknown size: its link lengths and body estimated from its points together with its pose.

Without a machine file the machine's class is unknown (compact 1.5 t to 40 t: boom 2-7 m, stick 1-3.5 m). The
estimate runs in two steps on the candidate's points:

1. Size: the shipped small excavator's box model scaled by ``s`` (every length: body, boom foot, links) is
   fitted at a few scales spanning the classes (:func:`sitepose.lidar.excavator.estimate_excavator`, pose only);
   the scale whose fit is tightest and whose shape is a machine's (:mod:`sitepose.lidar.shape`) is kept.
2. Geometry and pose: from there, robust least squares frees the body scale, the boom, stick and tool lengths
   and the boom foot's height next to the pose (SciPy's trust-region least squares, compiled step for step in
   :mod:`sitepose.lidar.trust_region`; soft-L1 loss; forward-difference Jacobian, the model and all its steps
   evaluated in one compiled call, :mod:`sitepose.lidar.geometry_kernels`),
   with a weak prior on the proportions (stick and tool against the boom); their 1-sigma uncertainty
   comes from the fit's covariance ``s^2 (J^T J)^-1``.

A stream narrows the geometry: :class:`GeometryPrior` keeps an inverse-variance weighted mean of each update's
estimate, and the next update's fit has it as a prior (a residual per parameter). The machine's last estimate
(pose and geometry: the joints move a few degrees an update) is then the start, in place of the sizes, and the arm
refit keeps the learnt link lengths (within one std) where that costs at most :data:`HELD_TOLERANCE` more.
When the fit fails, the model-free line fit of the study stays as the fallback (``method`` says which).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from types import SimpleNamespace

import numpy as np

from sitepose.core.body import MachineBody
from sitepose.core.kinematics import MachineGeometry
from sitepose.lidar.arm_fit import fit_arm, refit_arm
from sitepose.lidar.arm_geometry import apex_start, arm_plane_points, fit_arm_chain
from sitepose.lidar.excavator import (
    _SOFT_L1_SCALE_M,
    _X_SCALE,
    ExcavatorEstimate,
    _choose_tool,
    _end_effectors,
    _estimate,
    _fitter,
    _residuals_batch,
    estimate_excavator,
    fit_pose,
    ground_frame,
)
from sitepose.lidar.geometry_kernels import (
    STICK_OF_BOOM,
    TOOL_OF_BOOM,
    forward_difference,
    refine_distances,
    refine_rows,
)
from sitepose.lidar.machine_model import BODY_PARTS, machine_boxes, signed_distance_boxes
from sitepose.lidar.shape import machine_shape_reason
from sitepose.lidar.trust_region import least_squares_trf

__all__ = ["GEOMETRY_KEYS", "GeometryPrior", "contradiction", "estimate_any_excavator", "scaled_geometry"]

GEOMETRY_KEYS = ("body_scale", "boom_m", "stick_m", "tool_m", "boom_foot_z_m", "boom_foot_x_m")
# The least std of one update's estimate of each of GEOMETRY_KEYS (body scale; boom, stick, tool, foot z, foot x in m).
STD_FLOOR = np.array([0.1, 0.3, 0.2, 0.15, 0.2, 0.2])
SCALES = (0.8, 1.15, 1.6, 2.2)            # x the small excavator's 2.6 m boom: 2.1 to 5.7 m, refined after
PREVIOUS_BASE_M = 1.0     # in a stream, a fit's base this far from the machine's last costs double


def scaled_geometry(base: MachineGeometry, body_scale: float, boom_m: float | None = None,
                    stick_m: float | None = None, tool_m: float | None = None,
                    boom_foot_z_m: float | None = None, boom_foot_x_m: float | None = None) -> MachineGeometry:
    """``base`` with its body and boom foot scaled by ``body_scale`` and the given link lengths (default: scaled)."""
    s = float(body_scale)
    b = base.body
    body = MachineBody(**{f: getattr(b, f) * s for f in b.__dataclass_fields__})
    return replace(base, name=f"{base.name} x{s:.2f}", boom_m=boom_m or base.boom_m * s,
                   stick_m=stick_m or base.stick_m * s, bucket_m=tool_m or base.bucket_m * s,
                   boom_foot_x_m=base.boom_foot_x_m * s if boom_foot_x_m is None else boom_foot_x_m,
                   boom_foot_z_m=boom_foot_z_m or base.boom_foot_z_m * s,
                   body=body)


def _geometry_of(base, g):
    return scaled_geometry(base, g[0], g[1], g[2], g[3], g[4], g[5])


def _vector(geometry: MachineGeometry, base: MachineGeometry) -> np.ndarray:
    return np.array([geometry.body.track_length_m / base.body.track_length_m, geometry.boom_m, geometry.stick_m,
                     geometry.bucket_m, geometry.boom_foot_z_m, geometry.boom_foot_x_m])


@dataclass
class GeometryPrior:
    """The geometry learnt over a stream: inverse-variance weighted mean and std of each key."""

    mean: np.ndarray | None = None
    var: np.ndarray | None = None
    samples: list = field(default_factory=list)

    @property
    def n(self) -> int:
        """The updates it has learnt from."""
        return len(self.samples)

    def update(self, g, std) -> None:
        """Add one update's estimate ``g`` with its std. Each std is floored at :data:`STD_FLOOR` (the fit's
        covariance knows the noise, not the model's misfit) and the mean's variance is at least the estimates'
        scatter over n: an early wrong estimate must not hold the later ones."""
        v = np.maximum(np.asarray(std, float), STD_FLOOR) ** 2
        g = np.asarray(g, float)
        self.samples.append(g)
        if self.mean is None:
            self.mean, self.var = g.copy(), v
        else:
            w = 1 / self.var + 1 / v
            self.mean = (self.mean / self.var + g / v) / w
            self.var = np.maximum(1 / w, np.var(self.samples, axis=0) / self.n)


_LO = np.array([0.5, 1.6, 0.8, 0.3, 0.4, -0.5])
_HI = np.array([3.0, 7.5, 3.8, 2.0, 4.5, 2.5])


def _pose_bounds(base: MachineGeometry, npose: int) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of a pose vector (7 or 8 with the gripper's opening): base, yaw and heading free, the joints within
    ``base``'s limits, the opening within 0-120 deg."""
    lo = np.r_[np.full(4, -np.inf), base.limits.lower_rad[1:], 0.0][:npose]
    hi = np.r_[np.full(4, np.inf), base.limits.upper_rad[1:], np.radians(120)][:npose]
    return lo, hi


def _body_vector(base: MachineGeometry) -> np.ndarray:
    """The base machine's body dimensions in the order of :func:`geometry_kernels.refine_distances`."""
    b = base.body
    return np.array([b.track_length_m, b.track_width_m, b.track_height_m, b.house_length_m, b.house_width_m,
                     b.house_height_m, b.cab_height_m, b.link_width_m, b.bucket_width_m])


def _refine(x0, g0, pts, base, tool, prior: GeometryPrior | None, max_nfev: int = 15):
    """Pose and geometry together: (pose x, geometry g, residuals, jacobian, g's std)."""
    npose = len(x0)
    eps = np.r_[np.full(npose, 1e-4), 1e-3 * np.maximum(np.abs(g0), 0.1)]
    body = _body_vector(base)
    pts = np.ascontiguousarray(pts, dtype=float)

    def distances(us):
        return refine_distances(np.ascontiguousarray(us, dtype=float), pts, body, npose, tool == "gripper", _LO, _HI)

    # The rows: the soft-L1 residuals, the proportions' prior (a weak one: the tool is the least seen link; stick
    # 0.40-0.55 and bucket 0.16-0.22 of the boom, as on the 1.5-40 t machines' data sheets) and the stream's prior.
    learnt = prior is not None and prior.mean is not None
    mean = np.asarray(prior.mean, float) if learnt else np.empty(0)
    sd = np.sqrt(prior.var) if learnt else np.empty(0)

    def rows(us):
        return refine_rows(np.ascontiguousarray(us, dtype=float), pts, body, npose, tool == "gripper", _LO, _HI,
                           _SOFT_L1_SCALE_M, mean, sd)

    # The joints within the machine's limits and the gripper's opening within 0-120 deg, as in the pose fit
    # (unbounded, the tool's angle and opening wandered over whole turns: an opening past 180 deg puts the tool
    # point behind the wrist).
    lo_x, hi_x = _pose_bounds(base, npose)
    u0 = np.r_[np.clip(x0, lo_x + 1e-6, hi_x - 1e-6), np.clip(g0, _LO, _HI)]
    lo, hi = np.r_[lo_x, _LO], np.r_[hi_x, _HI]
    step = eps / np.maximum(np.abs(u0), 1e-3)
    xg, _ = least_squares_trf(lambda u: rows(u[None])[0], lambda u: forward_difference(rows, u, lo, hi, step)[1],
                              u0, lo, hi, np.r_[_X_SCALE[:npose], 0.1, 0.3, 0.2, 0.1, 0.2, 0.2], max_nfev)
    x, g = xg[:npose], xg[npose:]
    # Jacobian of the raw distances, forward differences of eps (the covariance's J).
    us = np.repeat(xg[None], len(xg) + 1, axis=0)
    us[np.arange(1, len(xg) + 1), np.arange(len(xg))] += eps
    d = distances(us)
    r = d[0]
    jac = ((d[1:] - r) / eps[:, None]).T
    dof = max(len(r) - len(xg), 1)
    s2 = float(np.sum(np.minimum(r, 0.3) ** 2) / dof)
    # The priors' information beside the points': a length no point measures keeps its prior's width (the points
    # alone leave it in the null space, where the pseudo-inverse gives it a std of 0).
    jp = _prior_jacobian(g, npose, sd)
    cov = np.linalg.pinv(jac.T @ jac + s2 * (jp.T @ jp)) * s2
    std = np.sqrt(np.clip(np.diag(cov)[npose:], 0, None))
    return x, g, r, jac[:, :npose], std


def _prior_jacobian(g, npose: int, sd_stream) -> np.ndarray:
    """The refinement's prior rows differentiated by (pose, geometry) and divided by each prior's sigma
    (rows, npose + 6): the stick and the tool against the boom, and the stream's prior on each geometry entry."""
    rows = []
    for k, (_, sigma) in ((2, STICK_OF_BOOM), (3, TOOL_OF_BOOM)):
        row = np.zeros(npose + 6)
        row[npose + k] = 1.0 / (g[1] * sigma)
        row[npose + 1] = -g[k] / (g[1] ** 2 * sigma)
        rows.append(row)
    for j, sigma in enumerate(sd_stream):
        row = np.zeros(npose + 6)
        row[npose + j] = 1.0 / sigma
        rows.append(row)
    return np.array(rows)


def tool_point_std(pose_std, x, g, g_std, base: MachineGeometry, tool: str) -> np.ndarray:
    """The tool point's std (3,) with the estimated geometry's uncertainty (``g_std``: body scale, boom, stick and
    tool lengths, boom foot) added to the pose's (``pose_std``); their correlation is left out."""
    tip = _end_effectors(_geometry_of(base, g), x[None], tool)[0]
    jg = np.empty((3, len(g)))
    for k in range(len(g)):
        h = 1e-4 * max(abs(float(g[k])), 0.1)
        gk = np.array(g, float)
        gk[k] += h
        jg[:, k] = (_end_effectors(_geometry_of(base, gk), x[None], tool)[0] - tip) / h
    return np.sqrt(np.asarray(pose_std, float) ** 2 + jg**2 @ np.asarray(g_std, float) ** 2)


@dataclass(frozen=True)
class AnyMachineResult:
    """The pose (``estimate``), the geometry it was fitted with, its vector (:data:`GEOMETRY_KEYS`) and std."""

    estimate: ExcavatorEstimate
    geometry: MachineGeometry
    vector: np.ndarray
    std: np.ndarray = field(default_factory=lambda: np.full(len(GEOMETRY_KEYS), np.nan))

    def geometry_dict(self) -> dict:
        g = {"body_scale": float(self.vector[0]), "boom_m": self.geometry.boom_m, "stick_m": self.geometry.stick_m,
             "tool_m": self.geometry.bucket_m,
             "boom_foot_x_m": self.geometry.boom_foot_x_m, "boom_foot_z_m": self.geometry.boom_foot_z_m,
             "track_length_m": self.geometry.body.track_length_m, "track_width_m": self.geometry.body.track_width_m,
             "house_length_m": self.geometry.body.house_length_m, "house_height_m": self.geometry.body.house_height_m}
        return {**g, "std": dict(zip(GEOMETRY_KEYS, map(float, self.std)))}


def estimate_any_excavator(points_m, base: MachineGeometry, ground_normal=(0, 0, 1), ground_offset_m: float = 0.0,
                           *, scanner_xy_m=(0.0, 0.0), rng=None, prior: GeometryPrior | None = None,
                           max_points: int = 200, base_is_the_machine: bool = False,
                           previous: ExcavatorEstimate | None = None) -> AnyMachineResult | None:
    """Pose and geometry of a machine of unknown size from its points (N, 3), scan frame; None: no fit.

    ``base_is_the_machine``: ``base`` is the user's machine file (``--machine``), not a shape to scale: the fit
    starts from it at scale 1 and :func:`contradiction` then says where the points disagree with it.
    ``previous``: this machine's estimate at the stream's last update (with its ``geometry``): the only start once
    ``prior`` (the geometry learnt over the stream) has learnt from an update, else one more start beside the
    sizes, a size start whose base lies over :data:`PREVIOUS_BASE_M` from its base costing double.
    """
    p = np.asarray(points_m, float)
    r_g, o_g = ground_frame(ground_normal, ground_offset_m)
    pg = (p - o_g) @ r_g.T
    rng_ = np.random.default_rng(rng)
    sub = pg if len(pg) <= max_points else pg[rng_.choice(len(pg), max_points, replace=False)]
    # Starts: the machine file, or the shipped machine at each of SCALES (the learnt geometry as the only start
    # held later estimates near an early wrong one; it enters as a prior in the refinement).
    starts = [scaled_geometry(base, 1.0)] if base_is_the_machine else [scaled_geometry(base, s) for s in SCALES]
    if previous is not None and not (previous.geometry and len(previous.params) >= 7):
        previous = None                  # no fitted pose and geometry to start from
    later = previous is not None and prior is not None and prior.n >= 1
    if later:
        # Later in a stream the machine's last estimate (pose and geometry, refined below on this update's points
        # with the geometry freed) is the only start, and the arm chain seeds no fit: on 30 streams the same
        # accuracy as with the size starts and the chain, at a third of the time (lab note
        # 2026-12-25-compiled-objectives.md). A fit the shape gate refuses leaves no estimate to start from, so the
        # next update searches the sizes again.
        starts = []
    best = None
    for g in starts:
        # SciPy's solver: the figures and tests of machines of unknown size were measured with it; on the
        # compiled one the same 20 scenes measured 26-27 of 30 found and a tool point 0.36-0.40 m (a choice among
        # candidates that swings with each solver's local minima; docs/lab-notes/2026-12-24-compiled-fit.md).
        e = estimate_excavator(p, g, ground_normal, ground_offset_m, scanner_xy_m=scanner_xy_m, rng=rng,
                               max_points=max_points, solver="minpack")
        if not e:
            continue
        # Each size's pose fit is refined with the geometry freed; the refined fits compete on their robust
        # cost, doubled for a fit whose boxes do not have a machine's shape (:mod:`sitepose.lidar.shape`): not
        # ranked after every fit that has one (that lost the project's own small machine, whose boom is half hidden:
        # its tight fits cover 33-38 % of the boom, the best with a shape had 3.5 x their cost, tool point 1.6 m off).
        x, gv, r, jac, std = _refine(e.params, _vector(g, base), sub, base, e.tool, prior)
        geom = _geometry_of(base, gv)
        score = float(np.minimum(np.abs(r), 0.3).mean()) * (2 if _shape_reason(pg, x, geom, e.tool) else 1)
        if previous is not None and np.hypot(*(x[:2] - previous.params[:2])) > PREVIOUS_BASE_M:
            score *= 2                 # the base moved metres in an update: another local minimum (or machine)
        if best is None or score < best[0]:
            best = (score, e.tool, x, gv, r, jac, std, geom)
    if previous is not None:
        # The stream's last pose and geometry, refined on this update's points: the joints moved a few degrees,
        # where the size starts may fold an arm seen less well than before into another local minimum.
        tl = previous.tool
        x0 = np.asarray(previous.params, float)[: 8 if tl == "gripper" else 7]
        g0 = np.clip([previous.geometry[k] for k in GEOMETRY_KEYS], _LO, _HI)
        x, gv, r, jac, std = _refine(x0, g0, sub, base, tl, prior)
        geom = _geometry_of(base, gv)
        score = float(np.minimum(np.abs(r), 0.3).mean()) * (2 if _shape_reason(pg, x, geom, tl) else 1)
        if best is None or score < best[0]:
            best = (score, tl, x, gv, r, jac, std, geom)
    if best is None:
        return None
    _, tool, x, gv, r, jac, std, geom = best
    # The tool is the least seen link and its choice (bucket or gripper, its angle) was made at the scaled size:
    # made again with the refined geometry, and the geometry refined once more where that changed the tool.
    res, tool2 = _choose_tool(SimpleNamespace(x=x, fun=r, jac=jac), sub, geom, None, _fitter("minpack"))
    if tool2 != tool or not np.array_equal(res.x[:7], x[:7]):
        x2, gv2, r2, jac2, std2 = _refine(res.x, gv, sub, base, tool2, prior)
        if _better(pg, base, (x2, gv2, r2, tool2), (x, gv, r, tool)):
            tool, x, gv, r, jac, std = tool2, x2, gv2, r2, jac2, std2
            geom = _geometry_of(base, gv)
    # The arm's own geometry (model-free chain in the arm plane: boom foot, joints, tool reach) seeds one more
    # joint fit (not later in a stream); the better of the two is kept.
    seed = None if later else _chain_seed(pg, x, gv, base, tool)
    if seed is not None:
        x2, gv2, r2, jac2, std2 = _refine(seed[0], seed[1], sub, base, tool, prior)
        if _better(pg, base, (x2, gv2, r2, tool), (x, gv, r, tool)):
            x, gv, r, jac, std = x2, gv2, r2, jac2, std2
            geom = _geometry_of(base, gv)
    # The arm refitted apart from the body (:mod:`sitepose.lidar.arm_fit`): the scaled body's proportions no
    # longer pull it, and its link lengths come from the arm's own points.
    # Kept where it leaves the candidate a machine's shape: a refit that lays the stick away from its few
    # points (a stick seen by a handful) would have the shape gate refuse a machine the joint fit found.
    arm = _arm_refit(pg, x, gv, base, tool, rng_, prior)
    if arm is not None and (not _shape_reason(pg, arm[0], _geometry_of(base, arm[1]), arm[2])
                            or _shape_reason(pg, x, geom, tool)):
        x, gv, tool = arm
        geom = _geometry_of(base, gv)
        r, jac = _pose_residuals_and_jacobian(x, sub, geom, tool)
    est = _estimate(SimpleNamespace(x=x, fun=r, jac=jac), tool, geom, r_g, o_g, len(p))
    est = replace(est, method="kinematic fit, geometry estimated",
                  end_effector_std_m=tool_point_std(est.end_effector_std_m, x, gv, std, base, tool))
    return AnyMachineResult(est, geom, gv, std)


ARM_OFFSET_M = 0.4         # the arm plane's sideways offset the refit may take, from the joint fit's
ARM_POINTS = 250            # arm points the refit uses at most (a random subset)
HELD_TOLERANCE = 0.1        # in a stream, the refit with the learnt link lengths is kept up to this much more cost


def _arm_refit(pg, x, gv, base, tool, rng, prior: GeometryPrior | None = None):
    """(pose x, geometry g, tool) with the arm refitted on the points off the fitted body
    (:func:`sitepose.lidar.arm_fit.refit_arm`); the body, its base and the boom foot stay the joint fit's. None where
    the arm has too few points. With a stream's ``prior``, the arm is fitted once more from there with its boom,
    stick and tool within one std of the learnt lengths, kept where its cost (``arm_fit.arm_cost``) is at most
    :data:`HELD_TOLERANCE` above the free one's: a link seen less well at this update (a stick or tool in shadow,
    a load's points beyond the tool) keeps the length the stream measured."""
    geom = _geometry_of(base, gv)
    base_g, psi, q = fit_pose(x)
    body = machine_boxes(geom, base_g, psi, q, tool, x[7] if tool == "gripper" else 0.0).subset(BODY_PARTS)
    arm = pg[signed_distance_boxes(pg, body).min(0) > 0.1]
    if len(arm) > ARM_POINTS:
        arm = arm[rng.choice(len(arm), ARM_POINTS, replace=False)]
    lim = geom.limits
    v0 = np.r_[0.0, x[3], gv[4], x[4], gv[1], x[5], gv[2], x[6], gv[3], [x[7]] if tool == "gripper" else []]
    # The boom foot's height held at the joint fit's (within +-1 mm; the refit's bounds need lower < upper): free,
    # the foot hidden in the house let the boom tilt about its visible part (issue #17's machine seen from the
    # front: boom 40.7 deg for 31, the foot 0.6 m for 1.6). The refit starts in the joint fit's arm plane: from a
    # side view's start 0.15 m off sideways it slides the boxes a link's width towards the scanner (distances are
    # unsigned: the points then on the boxes' back faces).
    held = 1e-3
    lower = [-ARM_OFFSET_M, x[3] - 0.5, gv[4] - held, lim.lower_rad[1], _LO[1], lim.lower_rad[2], _LO[2],
             lim.lower_rad[3], _LO[3]]
    upper = [ARM_OFFSET_M, x[3] + 0.5, gv[4] + held, lim.upper_rad[1], _HI[1], lim.upper_rad[2], _HI[2],
             lim.upper_rad[3], _HI[3]]
    fit = refit_arm(arm, v0, x[:2], geom.boom_foot_x_m, geom.body.link_width_m, geom.body.bucket_width_m, tool,
                    lower, upper)
    if fit is None:
        return None
    if prior is not None and prior.mean is not None:
        fit = _held_refit(fit, arm, x[:2], geom, lower, upper, prior)
    v = fit.v
    d = np.array([np.cos(v[1]), np.sin(v[1])])
    x_new = np.r_[x[:2] + v[0] * np.array([-d[1], d[0]]), x[2], v[1], v[3], v[5], v[7],
                  [v[9]] if fit.tool == "gripper" else []]
    g_new = np.array(gv, float)
    g_new[1:5] = v[4], v[6], v[8], v[2]
    return x_new, np.clip(g_new, _LO, _HI), fit.tool


def _held_refit(fit, arm_points, base_xy, geom: MachineGeometry, lower, upper, prior: GeometryPrior):
    """The arm refit ``fit`` or, where it costs at most :data:`HELD_TOLERANCE` more, the arm fitted from it with the
    boom, stick and tool lengths (arm entries 4, 6, 8) within one std of the prior's means."""
    lo, hi = np.array(lower, float), np.array(upper, float)
    sd = np.sqrt(prior.var)
    for i, j in ((4, 1), (6, 2), (8, 3)):
        lo[i], hi[i] = max(lo[i], prior.mean[j] - sd[j]), min(hi[i], prior.mean[j] + sd[j])
    if not np.all(lo < hi):
        return fit
    if fit.tool == "gripper":
        lo, hi = np.r_[lo, 0.0], np.r_[hi, np.radians(120)]
    held = fit_arm(arm_points, np.clip(fit.v, lo + 1e-6, hi - 1e-6), base_xy, geom.boom_foot_x_m,
                   geom.body.link_width_m, geom.body.bucket_width_m, fit.tool, lo, hi, coverage=0.3)
    return held if held.cost_m <= fit.cost_m * (1 + HELD_TOLERANCE) else fit


def _better(pg, base, new, old) -> bool:
    """Whether fit ``new`` (x, g, residuals, tool) replaces ``old``: a lower robust cost, and a machine's shape
    unless ``old`` has none either."""
    if np.minimum(np.abs(new[2]), 0.3).mean() >= np.minimum(np.abs(old[2]), 0.3).mean():
        return False
    return (not _shape_reason(pg, new[0], _geometry_of(base, new[1]), new[3])
            or bool(_shape_reason(pg, old[0], _geometry_of(base, old[1]), old[3])))


def _shape_reason(pg, x, geometry, tool) -> str:
    """Why fit ``x`` with ``geometry`` has no machine's shape (:mod:`sitepose.lidar.shape`); "" where it has one."""
    bx = machine_boxes(geometry, *fit_pose(x), tool, x[7] if tool == "gripper" else 0.0)
    return machine_shape_reason(pg, bx)


def _pose_residuals_and_jacobian(x, pts, geometry, tool, eps: float = 1e-4):
    """Point-to-model distances (N,) at pose ``x`` and their forward differences (N, P) (the covariance's J)."""
    xs = np.vstack([x, x + eps * np.eye(len(x))])
    rr = _residuals_batch(xs, pts, geometry, tool)
    return rr[0], (rr[1:] - rr[0]).T / eps


def _chain_seed(pg, x, gv, base, tool):
    """(pose x, geometry g) of the arm chain (:func:`sitepose.lidar.arm_geometry.fit_arm_chain`) fitted to the arm
    points off the fitted body, started from the fit (``x``, ``gv``); None where the arm has too few points."""
    geom = _geometry_of(base, gv)
    opening = x[7] if tool == "gripper" else 0.0
    body = machine_boxes(geom, *fit_pose(x), tool, opening).subset(BODY_PARTS)
    off_body = signed_distance_boxes(pg, body).min(0) > 0.12
    sz = arm_plane_points(pg, x[:2], x[3], off_body, max(0.8, 1.5 * geom.body.link_width_m))
    lo_q, hi_q = geom.limits.lower_rad, geom.limits.upper_rad
    start = [geom.boom_foot_x_m, geom.boom_foot_z_m, x[4], geom.boom_m, x[5], geom.stick_m, x[6], geom.bucket_m]
    lower = [_LO[5], _LO[4], lo_q[1], _LO[1], lo_q[2], _LO[2], lo_q[3], _LO[3]]
    upper = [_HI[5], _HI[4], hi_q[1], _HI[1], hi_q[2], _HI[2], hi_q[3], _HI[3]]
    apex = apex_start(sz, start[:2])
    chain = fit_arm_chain(sz, [start] if apex is None else [start, apex], lower, upper)
    if chain is None:
        return None
    x_new = np.array(x, float)
    x_new[4:7] = chain.boom_rad, chain.stick_rel_rad, chain.tool_rel_rad
    g_new = np.array(gv, float)
    g_new[1:6] = chain.boom_m, chain.stick_m, chain.tool_m, chain.foot_z_m, chain.foot_s_m
    return x_new, np.clip(g_new, _LO, _HI)


def contradiction(result: AnyMachineResult, machine: MachineGeometry, min_m: float = 0.3, sigmas: float = 3.0) -> str:
    """Where the measured geometry contradicts the machine file ("" where it does not): a link length or the boom
    foot's height off by more than ``min_m`` and ``sigmas`` standard deviations, or a body scale off by 20 %."""
    file = _vector(machine, machine)
    out = []
    for i, key in enumerate(GEOMETRY_KEYS):
        meas, sd = float(result.vector[i]), float(result.std[i])
        lim = 0.2 if key == "body_scale" else min_m
        if abs(meas - file[i]) > max(lim, sigmas * sd):
            out.append(f"{key} {meas:.2f} +- {sd:.2f} measured, {file[i]:.2f} in the file")
    return f"machine file {machine.name!r} contradicted by the points: " + "; ".join(out) if out else ""
