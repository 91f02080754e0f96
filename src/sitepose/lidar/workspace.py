"""One update of the LiDAR workspace model: segmentation, classification, machine and target pose, distances.

``process_update`` is a pure function of one cloud; ``WorkspaceTracker`` carries stable ids and the smooth-motion
gate across a stream, and goes on past a bad update (recorded with its reason).

Distances, per (excavator, target) pair: d1 = end effector to the nearest target point, d2 = end effector to the
local ground plane under it, d3 = end effector to the fitted machine body (the superstructure: house and cab).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from sitepose.core.kinematics import MachineGeometry
from sitepose.core.poses import jsonable
from sitepose.errors import InputError
from sitepose.lidar.any_machine import SCALES, contradiction, estimate_any_excavator
from sitepose.lidar.classify import CLASSES, cluster_descriptors, load_classifier, predict_classes
from sitepose.lidar.clusters import ClusterTracker, euclidean_clusters
from sitepose.lidar.excavator import (
    _SOFT_L1_SCALE_M,
    ExcavatorEstimate,
    _residuals,
    body_boxes,
    estimate_excavator,
    failed_estimate,
    fit_pose,
    ground_frame,
)
from sitepose.lidar.gate import SmoothMotionGate
from sitepose.lidar.ground import GroundModel, finite_rows, plane_fit, validate_points
from sitepose.lidar.kernels import soft_l1_residuals
from sitepose.lidar.machine_model import default_machine, machine_boxes, signed_distance_boxes
from sitepose.lidar.objects import estimate_target, point_to_points, top_face_only
from sitepose.lidar.segment import segment_cloud
from sitepose.lidar.shape import machine_shape_reason
from sitepose.lidar.split import ground_objects, target_pieces

__all__ = ["SEGMENT_CLASSES", "WorkspaceConfig", "WorkspaceTracker", "WorkspaceUpdate", "local_plane",
           "process_update"]

# Per-point segment classes written to the coloured PLY: ground, then the classifier's classes, then unclustered.
SEGMENT_CLASSES = ("ground", *CLASSES, "unclustered")
_SEG = {n: i for i, n in enumerate(SEGMENT_CLASSES)}
PLATE_M = 0.1           # estimate_geometry: a piece this flat (height spread), lower than OBJECT_TOP_M and
OBJECT_TOP_M = 1.3      # farther than PIECE_NEAR_M from a machine is no piece of it (see _merge_fragments)
PIECE_NEAR_M = 2.0


@dataclass(frozen=True)
class WorkspaceConfig:
    voxel_m: float = 0.1
    ground: str = "ransac"                 # "ransac" or "nonflat"
    ground_threshold_m: float = 0.12
    cluster_tolerance_m: float = 0.15
    min_cluster_voxels: int = 5
    min_excavator_voxels: int = 60
    target_radius_m: float = 9.0           # a target is an object on the ground within this of a machine's base
                                           # (with estimate_geometry, scaled by its reach over the default's)
    max_fit_rms_m: float = 0.2             # a cluster the machine model fits worse than this is not a machine
    max_fit_rms_estimated_m: float = 0.3   # ... with estimate_geometry, its soft-L1 rms (``soft_l1_rms``): boxes of
                                           # a shape not made from it (the shape rules decide what is a machine)
    max_fallback_rms_m: float = 0.35       # ... up to this, a fit whose boxes still have a machine's shape gives
                                           # way to the study's model-free line fit for the tool point (0.6 before:
                                           # the real bag's second message, its flat piece kept apart, fits at
                                           # 0.37 m with a machine's shape; no box scene's machine falls back)
    scanner_xy_m: tuple = (0.0, 0.0)
    geometry: MachineGeometry = field(default_factory=default_machine)
    seed: int = 0
    warm_start: bool = True                # in a stream, start each machine's fit from its last pose
    warm_start_gate_m: float = 3.0         # ... when its base lies this near the cluster's median
    estimate_geometry: bool = False        # machines of unknown size: link lengths and body from the points
    geometry_is_the_machine: bool = False  # with estimate_geometry: ``geometry`` is the user's machine file


@dataclass(frozen=True)
class WorkspaceUpdate:
    """The workspace at one update (contract of DESIGN.md section 5); ``reason`` says why parts are missing."""

    update: int
    ground: GroundModel | None
    excavators: list
    targets: list
    distances: list
    timing_s: dict
    n_points: int
    n_dropped: int = 0
    reason: str = ""
    point_segments: np.ndarray | None = field(default=None, compare=False, repr=False)
    rejected: list = field(default_factory=list)
    clusters: dict | None = field(default=None, compare=False, repr=False)

    def to_dict(self) -> dict:
        return jsonable({
            "update": self.update,
            "ground": self.ground.to_dict() if self.ground is not None else None,
            "excavators": [{"id": i, **e.to_dict()} for i, e in self.excavators],
            "targets": [{"id": i, **t.to_dict()} for i, t in self.targets],
            "distances": self.distances, "timing_s": self.timing_s, "n_points": self.n_points,
            "n_dropped_nonfinite": self.n_dropped, "rejected_candidates": self.rejected,
            "reason": self.reason or None})


def local_plane(points_m, center_xy, radius_m: float, fallback: tuple) -> tuple[np.ndarray, float]:
    """Least-squares plane (normal up, offset) of the points within ``radius_m`` (horizontally) of ``center_xy``."""
    p = np.asarray(points_m, float)
    if len(p):
        dx, dy = p[:, 0] - center_xy[0], p[:, 1] - center_xy[1]
        p = p[dx * dx + dy * dy < radius_m * radius_m]
    if len(p) < 10:
        return np.asarray(fallback[0], float), float(fallback[1])
    n, off = plane_fit(p)
    if n[2] < 0.8:
        return np.asarray(fallback[0], float), float(fallback[1])
    return n, off


def _empty(update, n, dropped, reason, timing=None, ground=None, seg=None) -> WorkspaceUpdate:
    return WorkspaceUpdate(update, ground, [], [], [], timing or {}, n, dropped, reason, seg)


def process_update(points, config: WorkspaceConfig | None = None, *, update: int = 0,
                   classifier=None, with_segments: bool = False, previous=(), priors=None) -> WorkspaceUpdate:
    """Model the workspace in one cloud (N, 3+) in the scan frame, metres.

    ``previous``: the machines (ExcavatorEstimate) of the stream's last update; each warm-starts the fit of the
    cluster nearest it (``config.warm_start``, ``warm_start_gate_m``). ``priors``: with ``estimate_geometry``, a
    dict {base xy: :class:`sitepose.lidar.any_machine.GeometryPrior`} learnt over the stream.

    Returns a result with a reason (never raises) for an empty cloud, only non-finite points or no ground;
    raises InputError only for an array of the wrong shape.
    """
    cfg = config or WorkspaceConfig()
    classifier = classifier or load_classifier()      # fitted once per process, outside the update's timing
    timing = {}
    t0 = time.perf_counter()
    p = validate_points(points)
    finite = finite_rows(p)
    dropped = int((~finite).sum())
    if not finite.all():
        p = p[finite]
    n = len(p)
    if n == 0:
        return _empty(update, 0, dropped, "empty cloud: no finite points")
    seg_ = segment_cloud(p, voxel_m=cfg.voxel_m, method=cfg.ground, threshold_m=cfg.ground_threshold_m,
                         seed=cfg.seed)
    if not seg_:
        return _empty(update, n, dropped, seg_.reason, {"total": time.perf_counter() - t0}, seg_)
    timing.update(seg_.timing_s)
    t = time.perf_counter()
    ground, v, heights = seg_.ground, seg_.points_m, seg_.heights_m
    vseg = np.full(len(v), _SEG["unclustered"], np.int8)
    labels0 = cls0 = None
    labels = euclidean_clusters(v, cfg.cluster_tolerance_m, cfg.min_cluster_voxels)
    k = int(labels.max()) + 1 if len(labels) else 0
    timing["cluster"] = time.perf_counter() - t
    t = time.perf_counter()
    cls = np.zeros(k, int)
    if k:
        feats = cluster_descriptors(v, heights, labels, k, cfg.scanner_xy_m)
        cls = predict_classes(classifier, feats)
        bottom = feats[:, 10]
        labels0, cls0 = labels, cls
        g = cfg.geometry
        reach = g.boom_foot_x_m + g.boom_m + g.stick_m + g.bucket_m
        labels, cls = _merge_fragments(v, labels, cls, bottom, reach * (max(SCALES) if cfg.estimate_geometry else 1),
                                       ground_pieces_apart=cfg.estimate_geometry, top=feats[:, 9])
        if cfg.estimate_geometry:
            labels, cls = _cut_ground_objects(v, heights, labels, cls)
        seg_of = np.array([_SEG[CLASSES[c]] if c >= 0 else _SEG["unclustered"] for c in cls] + [_SEG["unclustered"]],
                          np.int8)
        vseg = seg_of[labels]                               # label -1 picks the last entry: unclustered
    timing["classify"] = time.perf_counter() - t
    t = time.perf_counter()
    ground_pts = seg_.ground_points_m
    fallback = (ground.normal, ground.offset_m)
    excavators, bases, excavator_points, rejected = [], [], [], []
    unused = [e for e in previous if e] if cfg.warm_start else []
    geometries, not_machines, excavator_clusters, small = [], [], [], []
    for c in np.flatnonzero(cls == CLASSES.index("excavator")):
        pts = v[labels == c]
        if len(pts) < cfg.min_excavator_voxels:
            if cfg.estimate_geometry and top_face_only(heights[labels == c], pts, ground_pts, cfg.scanner_xy_m,
                                                       flat_m=PLATE_M, max_top_m=OBJECT_TOP_M):
                small.append(c)          # a load's top face alone, too small for a candidate
            continue
        if cfg.estimate_geometry and (top_c := float(heights[labels == c].max())) < OBJECT_TOP_M:
            not_machines.append(c)       # lower than any machine's cab: a load (box scene 9's phantom, 1.14 m)
            rejected.append({"centroid_m": pts.mean(0), "n_points": len(pts),
                             "reason": f"shape: lower than a machine (top {top_c:.2f} m < {OBJECT_TOP_M} m)"})
            continue
        normal, offset = local_plane(ground_pts, pts[:, :2].mean(0), 6.0, fallback)
        warm = _nearest(unused, np.median(pts[:, :2], 0), cfg.warm_start_gate_m)
        geometry, extra = cfg.geometry, {}
        if cfg.estimate_geometry:
            prior = priors.get(_prior_key(priors, pts)) if priors is not None else None
            found = estimate_any_excavator(pts, cfg.geometry, normal, offset, scanner_xy_m=cfg.scanner_xy_m,
                                           rng=cfg.seed, prior=prior, base_is_the_machine=cfg.geometry_is_the_machine,
                                           previous=warm)
            est = found.estimate if found is not None else failed_estimate("excavator: no fit", len(pts))
            if found is not None:
                geometry, extra = found.geometry, {"vector": found.vector, "std": found.std}
                gd = found.geometry_dict()
                if cfg.geometry_is_the_machine:
                    gd["machine_file_check"] = contradiction(found, cfg.geometry) or None
                est = replace(est, geometry=gd)
        else:
            est = estimate_excavator(pts, cfg.geometry, normal, offset, scanner_xy_m=cfg.scanner_xy_m,
                                     rng=cfg.seed, previous=warm)
        est, why = _machine_gate(est, pts, geometry, normal, offset, cfg)
        if why:
            not_machines.append(c)
            rejected.append({"centroid_m": pts.mean(0), "n_points": len(pts), "reason": why})
        else:
            excavators.append((est, normal, offset))
            bases.append(est.base_m)
            excavator_points.append(pts)
            excavator_clusters.append(c)
            geometries.append((geometry, extra))
    timing["excavator"] = time.perf_counter() - t
    t = time.perf_counter()
    targets = []
    target_clusters = np.flatnonzero(cls == CLASSES.index("target"))
    if cfg.estimate_geometry:
        # Machines of unknown size: the shape gate decides what is a machine, so an object on the ground that the
        # classifier took for one and the gate refused is a target like any other.
        target_clusters = np.union1d(target_clusters, np.asarray(not_machines + small, int))
    radii = [cfg.target_radius_m * _reach(g) / _reach(cfg.geometry) for g, _ in geometries]   # scaled by size
    standing = [idx for c in target_clusters if len(idx := np.flatnonzero(labels == c)) >= 3
                and (heights[idx].min() <= 0.3 or (cfg.estimate_geometry
                     and top_face_only(heights[idx], v[idx], ground_pts, cfg.scanner_xy_m, flat_m=PLATE_M,
                                       max_top_m=OBJECT_TOP_M)))]
    for idx in _target_pieces(v, heights, standing, labels0, cls0, labels, excavator_clusters):
        pts = v[idx]
        if bases and all(np.hypot(*(pts[:, :2].mean(0) - b[:2])) > r for b, r in zip(bases, radii)):
            continue
        targets.append((estimate_target(pts, ground.height_of(pts)), pts))
    distances = []
    for i, (e, normal, offset) in enumerate(excavators):
        ee = e.end_effector_m
        gn, go = local_plane(ground_pts, ee[:2], 2.5, (normal, offset))
        d2 = float(ee @ gn - go)
        body = body_boxes(e, geometries[i][0], normal, offset)
        d3 = float(max(signed_distance_boxes(ee[None], body).min(), 0.0))
        for j, (_, pts) in enumerate(targets):
            distances.append({"excavator": i, "target": j, "d1_m": point_to_points(ee, pts), "d2_m": d2, "d3_m": d3})
        if not targets:
            distances.append({"excavator": i, "target": None, "d1_m": None, "d2_m": d2, "d3_m": d3})
    timing["targets_distances"] = time.perf_counter() - t
    timing["total"] = time.perf_counter() - t0
    seg = None
    if with_segments:
        raw = np.full(n, _SEG["unclustered"], np.int8)
        raw[ground.inliers] = _SEG["ground"]
        raw[seg_.above] = vseg[seg_.voxels.inverse]
        seg = np.full(len(finite), _SEG["unclustered"], np.int8)
        seg[np.flatnonzero(finite)] = raw
    reason = "" if excavators else "no excavator found"
    clusters = {"excavator_points": excavator_points, "target_points": [pts for _, pts in targets],
                "ground_points": ground_pts, "planes": [(nr, of) for _, nr, of in excavators],
                "geometries": geometries}
    return WorkspaceUpdate(update, ground, [(i, e) for i, (e, _, _) in enumerate(excavators)],
                           [(j, tg) for j, (tg, _) in enumerate(targets)], distances, timing, n, dropped, reason, seg,
                           rejected, clusters)


def _machine_gate(est: ExcavatorEstimate, pts, geometry, normal, offset, cfg: WorkspaceConfig):
    """A candidate's fit checked: (estimate, "") for a machine (with estimate_geometry, a fit between the rms
    gate and ``max_fallback_rms_m`` whose boxes have a machine's shape becomes the model-free fallback), or
    (estimate, why it is none): a failed fit, an rms above the gate, or no machine's shape."""
    if not est:
        return est, est.reason
    max_rms = cfg.max_fit_rms_estimated_m if cfg.estimate_geometry else cfg.max_fit_rms_m
    rms, what = est.rms_m, "rms"
    if cfg.estimate_geometry:
        rms, what = soft_l1_rms(pts, est, geometry, normal, offset), "soft-L1 rms"
        if max_rms < rms <= cfg.max_fallback_rms_m and not _shape_reason(pts, est, geometry, normal, offset):
            est = _line_fit_fallback(est, pts, geometry, normal, offset, max_rms, rms)
    if rms > max_rms and not est.method.startswith("model-free"):
        return est, f"machine model fits at {rms:.2f} m {what} > {max_rms} m"
    return est, _shape_reason(pts, est, geometry, normal, offset)


def soft_l1_rms(points_m, est: ExcavatorEstimate, geometry, normal, offset) -> float:
    """The fit's soft-L1 rms over all of a cluster's points (N, 3), scan frame: the distance that, were every point
    that far from the fitted boxes, would cost the mean soft-L1 loss of the points' distances (the fit's scale).

    The rms gate of machines of unknown size. The fit minimises this loss
    (:func:`sitepose.lidar.kernels.soft_l1_residuals`, 5 cm), which grows linearly beyond a few scales: a few stray
    points metres off weigh here as they did in the fit, not squared (box scenes 3 and 10: 6 and 91 of 3,400-4,000
    points 1-4.9 m off took the fit's plain rms, on its 200-point subsample, to 0.37 and 0.53 m, for 0.15 and
    0.20 m here), while a wrong fit's many points 0.3 m or more off still exceed the gate; with every point equally
    far off it equals the plain rms, so the gates keep their metres. Over all points, not the fit's subsample.
    """
    r_g, o_g = ground_frame(normal, offset)
    r = _residuals(est.params, (np.asarray(points_m, float) - o_g) @ r_g.T, geometry, est.tool)
    rt, _ = soft_l1_residuals(r, _SOFT_L1_SCALE_M)
    z = 1.0 + float(np.mean(rt * rt)) / (2 * _SOFT_L1_SCALE_M**2)     # rho = 2 s^2 (z - 1), z = sqrt(1 + r^2 / s^2)
    return _SOFT_L1_SCALE_M * float(np.sqrt(z * z - 1.0))


def _shape_reason(points_m, est: ExcavatorEstimate, geometry, normal, offset) -> str:
    """Why the fitted candidate is not a machine by its shape (:mod:`sitepose.lidar.shape`), "" if it is one."""
    r_g, o_g = ground_frame(normal, offset)
    base, psi, q = fit_pose(est.params)
    boxes = machine_boxes(geometry, base, psi, q, est.tool, est.params[7] if est.tool == "gripper" else 0.0)
    return machine_shape_reason((np.asarray(points_m, float) - o_g) @ r_g.T, boxes)


def _line_fit_fallback(est: ExcavatorEstimate, pts, geometry, normal, offset, max_rms: float,
                       rms_m: float | None = None) -> ExcavatorEstimate:
    """The study's model-free estimate (least-squares arm line, outermost arm point) for a machine whose kinematic
    fit did not converge (rms above ``max_rms``; ``rms_m``: the gate's measure, default the fit's rms) but whose fitted
    boxes have a machine's shape: the tool point from the line, the joint angles unknown (NaN); the base and body
    stay the fit's."""
    from sitepose.lidar.baselines import line_fit_end_effector

    bl = line_fit_end_effector(pts, geometry, normal, offset)
    if not bl:
        return est
    nan3 = np.full(3, np.nan)
    rms, what = (est.rms_m, "rms") if rms_m is None else (rms_m, "soft-L1 rms")
    return replace(est, end_effector_m=bl.end_effector_m, boom_deg=np.nan, arm_deg=np.nan, bucket_deg=np.nan,
                   end_effector_std_m=nan3, method=f"model-free line fit (kinematic fit did not converge: "
                                                   f"{rms:.2f} m {what} > {max_rms} m)")


def _prior_key(priors: dict, pts, gate_m: float = 3.0):
    """The key (base xy) of the stream's geometry prior nearest the cluster's median, within ``gate_m``."""
    xy = np.median(pts[:, :2], 0)
    best = min(priors, key=lambda k: np.hypot(k[0] - xy[0], k[1] - xy[1]), default=None)
    return best if best is not None and np.hypot(best[0] - xy[0], best[1] - xy[1]) <= gate_m else None


def _cut_ground_objects(points, heights, labels, cls):
    """Objects on the ground beside a machine (:func:`sitepose.lidar.split.ground_objects`) cut out of each
    excavator cluster as clusters of their own, classed as targets. Returns new (labels, classes)."""
    exc, tgt = CLASSES.index("excavator"), CLASSES.index("target")
    labels, cls = labels.copy(), list(cls)
    for c in [c for c, k in enumerate(cls) if k == exc]:
        idx = np.flatnonzero(labels == c)
        for obj in ground_objects(points[idx], heights[idx]):
            labels[idx[obj]] = len(cls)
            cls.append(tgt)
    return labels, np.asarray(cls, int)


def _reach(g: MachineGeometry) -> float:
    """The arm's reach from the swing axis: boom foot, boom, stick and bucket."""
    return g.boom_foot_x_m + g.boom_m + g.stick_m + g.bucket_m


def _target_pieces(points, heights, targets, labels0, cls0, labels, machines, max_piece: int = 60):
    """The targets (index arrays) with their pieces seen apart (:func:`sitepose.lidar.split.target_pieces`): the
    first clusters (before fragments were merged) under ``max_piece`` points that are no machine's (other, target,
    or a candidate refused or too small), and those classed other or target inside a machine's cluster (a load's
    top ring that joined the machine as a fragment; an excavator-classed piece there may be its tool)."""
    if not targets or labels0 is None:
        return targets
    ok = labels0 >= 0
    size = np.bincount(labels0[ok], minlength=len(cls0))
    in_machine = np.zeros(len(cls0), bool)
    in_machine[labels0[ok & np.isin(labels, machines)]] = True
    cand = (size < max_piece) & (size > 0) & (in_machine & np.isin(cls0, [CLASSES.index("other"),
                                                                          CLASSES.index("target")])
                                              | ~in_machine & (cls0 != CLASSES.index("scanner")))
    by = np.argsort(labels0, kind="stable")
    bounds = np.searchsorted(labels0[by], np.arange(len(cls0) + 1))
    pieces = [by[bounds[c]:bounds[c + 1]] for c in np.flatnonzero(cand)]
    return target_pieces(points, heights, targets, pieces)


def _nearest(estimates: list, xy, gate_m: float):
    """Remove and return the estimate whose base lies nearest ``xy`` within ``gate_m``, else None."""
    if not estimates:
        return None
    d = [np.hypot(*(e.base_m[:2] - xy)) for e in estimates]
    i = int(np.argmin(d))
    return estimates.pop(i) if d[i] <= gate_m else None


def _merge_fragments(points, labels, cls, bottom, reach_m: float = 5.5, ground_pieces_apart: bool = False,
                     top=None):
    """Clusters above the ground within 1 m of an excavator cluster are parts of it (a tool cut off by occlusion).

    Returns new (labels, classes): each fragment takes the label of the nearest excavator cluster; excavator pieces
    within 0.8 m of each other form one machine (the largest piece's label); a smaller piece within arm's reach of
    a larger one's centre is its arm or tool. Merged clusters get class -1. Works on a cluster-to-cluster map, so
    each step costs the points involved, not the whole cloud.

    ``ground_pieces_apart``: a piece standing on the ground (bottom under 0.25 m) is not taken for an arm or tool
    by the reach rule (for machines of unknown size, whose reach is only bounded by the largest class: a target
    box beside the bucket would otherwise join the machine and pull its stick onto it), nor is a flat piece (height
    spread under ``PLATE_M``, top under ``OBJECT_TOP_M``: ``top``, the clusters' top heights) farther than
    ``PIECE_NEAR_M`` from the larger piece: the top face of an object on the ground, its sides in the tool's shadow
    (box scene 10: a load's top 3.2 m beyond the bucket joined the machine and drew its tool 1 m out, 0.70 m off).
    With ``ground_pieces_apart``, a piece joins the nearest larger piece reaching ``OBJECT_TOP_M`` or higher (a
    machine's body), and a lower one only where there is none: an arm cut off by its shadow lay nearer a load
    classed as a machine than its own body (box scenes 12 and 15: their bodies fitted without an arm, 3.0 and 2.9 m
    off).
    """
    exc_cls, scanner_cls = CLASSES.index("excavator"), CLASSES.index("scanner")
    exc = np.flatnonzero(cls == exc_cls)
    if not len(exc):
        return labels, cls
    cls = cls.copy()
    k = len(cls)
    owner = np.arange(k)                                   # cluster -> the cluster it was merged into
    clustered = np.flatnonzero(labels >= 0)
    by_label = clustered[np.argsort(labels[clustered], kind="stable")]
    bounds = np.searchsorted(labels[by_label], np.arange(k + 1))

    def members(c):
        return by_label[bounds[c]:bounds[c + 1]]

    exc_members = np.concatenate([members(c) for c in exc])
    tree = cKDTree(points[exc_members])
    frag = np.flatnonzero((cls != exc_cls) & (cls != scanner_cls) & (bottom > 0.25))
    if len(frag):
        # All fragments' points in one query; each fragment takes the label of the excavator point nearest to
        # any of its points (its first such point on ties).
        sel = np.concatenate([members(c) for c in frag])
        d, j = tree.query(points[sel], distance_upper_bound=1.0)
        ok = np.isfinite(d)
        sel, d, j = sel[ok], d[ok], j[ok]
        lab = labels[sel]
        first = np.lexsort((d, lab))                       # stable: by fragment, then distance, then index
        starts = first[np.r_[True, lab[first][1:] != lab[first][:-1]]] if len(first) else first
        owner[lab[starts]] = labels[exc_members[j[starts]]]
        cls[lab[starts]] = -1
    # Pieces of one machine split by occlusion shadows: excavator clusters within 0.8 m of each other (a chain)
    # form one machine, labelled by its largest piece.
    size = np.bincount(owner[labels[clustered]], minlength=k)
    pts = {c: points[members(c)] for c in exc}
    lo = {c: pts[c].min(0) for c in exc}
    hi = {c: pts[c].max(0) for c in exc}
    group = {c: c for c in exc}
    for i, a in enumerate(exc):
        for b in exc[i + 1:]:
            ga, gb = group[a], group[b]
            if ga == gb or np.linalg.norm(np.maximum(np.maximum(lo[a] - hi[b], lo[b] - hi[a]), 0.0)) > 0.8:
                continue                                   # already one machine, or bounding boxes too far apart
            small, large = (a, b) if len(pts[a]) <= len(pts[b]) else (b, a)
            if np.isfinite(cKDTree(pts[large]).query(pts[small], distance_upper_bound=0.8)[0]).any():
                keep, drop = (ga, gb) if size[ga] >= size[gb] else (gb, ga)
                for c in exc:
                    if group[c] == drop:
                        group[c] = keep
                size[keep] += size[drop]
                size[drop] = 0
    for c in exc:
        if group[c] != c:
            owner[c] = group[c]
            cls[c] = -1
    owner = owner[owner]                                   # fragments of merged pieces follow their machine
    # A smaller excavator piece within arm's reach of a larger one's centre is its arm or tool.
    exc = np.flatnonzero(cls == exc_cls)
    mapped = owner[labels[clustered]]
    cent = {c: points[clustered[mapped == c], :2].mean(0) for c in exc}
    for c in sorted(exc, key=lambda c: size[c]):
        if ground_pieces_apart and bottom[c] < 0.25:
            continue
        bigger = [b for b in exc if size[b] > size[c] and cls[b] >= 0 and np.hypot(*(cent[b] - cent[c])) <= reach_m]
        if bigger and ground_pieces_apart and top is not None:
            bigger = [b for b in bigger if top[b] >= OBJECT_TOP_M] or bigger     # a body, before a low object
        if bigger:
            b = min(bigger, key=lambda b: np.hypot(*(cent[b] - cent[c])))
            if ground_pieces_apart and top is not None and top[c] - bottom[c] < PLATE_M and top[c] < OBJECT_TOP_M:
                own = points[clustered[owner[labels[clustered]] == b]]
                d, _ = cKDTree(own).query(points[members(c)], distance_upper_bound=PIECE_NEAR_M)
                if not np.isfinite(d).any():
                    continue                               # an object's top face, metres from the machine
            owner[owner == c] = b
            cls[c] = -1
    out = labels.copy()
    out[clustered] = owner[labels[clustered]]
    return out, cls


@dataclass
class WorkspaceTracker:
    """Stable ids and the smooth-motion gate across a stream of updates."""

    config: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    gate: SmoothMotionGate = field(default_factory=SmoothMotionGate)
    machines: ClusterTracker = field(default_factory=lambda: ClusterTracker(gate_m=1.5))
    objects: ClusterTracker = field(default_factory=lambda: ClusterTracker(gate_m=1.0))
    previous: list = field(default_factory=list)     # the last update's machines: warm starts for the next
    priors: dict = field(default_factory=dict)       # estimate_geometry: base xy -> GeometryPrior over the stream

    def step(self, points, update: int, t_s: float, with_segments: bool = False) -> WorkspaceUpdate | dict:
        """One update; a bad one (wrong shape, unreadable) returns ``{"update": i, "reason": ...}``."""
        try:
            res = process_update(points, self.config, update=update, with_segments=with_segments,
                                 previous=self.previous, priors=self.priors if self.config.estimate_geometry else None)
        except InputError as exc:
            return {"update": update, "reason": str(exc)}
        if res.ground is not None:
            self.previous = [e for _, e in res.excavators]
        if self.config.estimate_geometry and res.clusters is not None:
            from sitepose.lidar.any_machine import GeometryPrior

            new = {}
            for (_, e), (_, extra) in zip(res.excavators, res.clusters["geometries"]):
                if "vector" not in extra:
                    continue
                key = _prior_key(self.priors, e.base_m[None, :2])
                prior = self.priors.get(key) if key is not None else None
                prior = prior or GeometryPrior()
                prior.update(extra["vector"], extra["std"])
                new[(float(e.base_m[0]), float(e.base_m[1]))] = prior
            self.priors = new or self.priors
        mid = self.machines.assign([e.base_m for _, e in res.excavators]) if res.excavators else []
        tid = self.objects.assign([tg.centroid_m for _, tg in res.targets]) if res.targets else []
        exc = []
        for new_id, (_, e) in zip(mid, res.excavators):
            d = self.gate(new_id, e.end_effector_m, t_s)
            if not d.accepted:
                e = _with_reason(e, d.reason)
            exc.append((new_id, e))
        dist = [{**d, "excavator": mid[d["excavator"]],
                 "target": tid[d["target"]] if d["target"] is not None else None} for d in res.distances]
        return WorkspaceUpdate(res.update, res.ground, exc, list(zip(tid, [t for _, t in res.targets])), dist,
                               res.timing_s, res.n_points, res.n_dropped, res.reason, res.point_segments,
                               res.rejected, res.clusters)


def _with_reason(e: ExcavatorEstimate, reason: str) -> ExcavatorEstimate:
    from dataclasses import replace

    return replace(e, reason=reason)

