"""Link inclinations from detected tags: the study's planar method and a PnP method that needs no normal view.

``planar`` (the study's): connect corresponding corners of a link's two tags, take each line's angle to the
image's horizontal, average the four. It is exact only for a camera whose optical axis is normal to the arm plane;
the image horizontal comes from a level camera, a known gravity direction, or a reference tag on the house.

``pnp``: each tag's 6-DoF pose by OpenCV's IPPE-square (both solutions kept; the ambiguity is resolved by the
consensus of all tags on the arm, which lie in parallel planes, and by the arm plane being vertical when gravity is
known); the arm plane's normal from that consensus; the tags' centre rays intersected with the plane give the link
direction in 3D (a common depth error only scales it), and its inclination to the horizontal follows.

With one tag of a pair visible, the tag's own bottom edge (corners 0 to 1, mounted along the link) gives the link
direction, flagged ``single``.

References
----------
Study: AprilTag pairs on an excavator's boom and dipper, link angle from the corner lines (the marker study of
issue 3). Collins T., Bartoli A. (2014), Infinitesimal plane-based pose estimation, IJCV 109:252-286 (IPPE).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from sitepose.errors import InputError
from sitepose.markers.detect import TagDetection
from sitepose.markers.rig import Rig

__all__ = ["FrameAngles", "LinkAngle", "TagPose", "choose_poses", "measure_links", "planar_pair_angle",
           "planar_single_angle", "pnp_link_angle", "refine_pose", "resolve_pair", "tag_pose_candidates"]

METHODS = ("planar", "pnp")


@dataclass(frozen=True)
class LinkAngle:
    """One link's marker-line inclination (rad, offset not applied) and how it was measured.

    ``quality``: ``pair`` (both tags), ``single`` (one tag's own edges) or ``none`` (``angle_rad`` None, ``reason``
    says why). ``spread_rad``: standard deviation of the four corner-line angles (planar pair), else 0.
    """

    link: str
    angle_rad: float | None
    quality: str
    tags: tuple[int, ...] = ()
    spread_rad: float = 0.0
    reason: str = ""
    margin_min: float = 0.0
    reproj_px: float | None = None
    agreement_rad: float | None = None

    def to_dict(self) -> dict:
        return {"link": self.link, "angle_deg": None if self.angle_rad is None else float(np.degrees(self.angle_rad)),
                "quality": self.quality, "tags": list(self.tags), "spread_deg": float(np.degrees(self.spread_rad)),
                "reason": self.reason or None, "decision_margin_min": round(self.margin_min, 1),
                "reproj_px": None if self.reproj_px is None else round(self.reproj_px, 4),
                "agreement_deg": None if self.agreement_rad is None else float(np.degrees(self.agreement_rad))}


@dataclass(frozen=True)
class TagPose:
    """A tag's pose in the camera frame: rotation (3, 3) tag-to-camera, translation (3,) m, reprojection error px."""

    tag_id: int
    rotation: np.ndarray
    translation_m: np.ndarray
    reproj_px: float

    @property
    def normal(self) -> np.ndarray:
        """The tag's z axis (into the tag, away from the camera) in the camera frame."""
        return self.rotation[:, 2]


@dataclass(frozen=True)
class FrameAngles:
    """Every link's measurement in one frame and where the horizontal came from (level, gravity, reference)."""

    links: dict
    horizon: str
    poses: dict = field(default_factory=dict, repr=False)


def _circular_mean(angles: np.ndarray) -> tuple[float, float]:
    s, c = np.sin(angles).mean(), np.cos(angles).mean()
    mean = float(np.arctan2(s, c))
    dev = np.angle(np.exp(1j * (angles - mean)))
    return mean, float(np.sqrt(np.mean(dev**2)))


def planar_pair_angle(corners_a_px, corners_b_px, up_px=(0.0, -1.0), forward_px=(1.0, 0.0)) -> tuple[float, float]:
    """The study's method: mean angle (rad) of the four lines joining corresponding corners, and their spread.

    ``corners_*_px`` (4, 2) in the detector's order; ``up_px``/``forward_px`` are the image directions of up and
    of the machine's forward (a level camera: (0, -1) and (1, 0)).
    """
    a = np.asarray(corners_a_px, float).reshape(4, 2)
    b = np.asarray(corners_b_px, float).reshape(4, 2)
    d = b - a
    ang = np.arctan2(d @ np.asarray(up_px, float), d @ np.asarray(forward_px, float))
    return _circular_mean(ang)


def planar_single_angle(corners_px, up_px=(0.0, -1.0), forward_px=(1.0, 0.0)) -> float:
    """Angle (rad) of one tag's bottom and top edges (corner 0 to 1 and 3 to 2), averaged."""
    c = np.asarray(corners_px, float).reshape(4, 2)
    d = np.array([c[1] - c[0], c[2] - c[3]])
    return _circular_mean(np.arctan2(d @ np.asarray(up_px, float), d @ np.asarray(forward_px, float)))[0]


def _tag_object_points(tag_size_m: float) -> np.ndarray:
    h = tag_size_m / 2
    return np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], np.float64)


def tag_pose_candidates(corners_px, camera, tag_size_m: float, tag_id: int = -1, refine: bool = False
                        ) -> list[TagPose]:
    """Both IPPE-square poses of a tag (best reprojection first); an empty list when OpenCV finds none.

    ``reproj_px`` is the RMS distance (px) of the four corners to the pose's projection. ``refine``: polish each
    by Levenberg-Marquardt (:func:`refine_pose`; the tracker refines only the solution it chose).
    """
    obj = _tag_object_points(tag_size_m)
    img = np.asarray(corners_px, np.float64).reshape(4, 1, 2)
    # A tag seen face-on makes IPPE's two solutions coincide, and OpenCV may then return them as NaN: SQPnP's
    # single solution stands in.
    ok: list[int] = []
    for flag in (cv2.SOLVEPNP_IPPE_SQUARE, cv2.SOLVEPNP_SQPNP):
        try:
            n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, img, camera.K, camera.dist_array, flags=flag)
        except cv2.error:
            return []
        ok = [i for i in range(n) if np.all(np.isfinite(rvecs[i])) and np.all(np.isfinite(tvecs[i]))]
        if ok:
            break
    out = [TagPose(tag_id, cv2.Rodrigues(rvecs[i])[0], tvecs[i].reshape(3), float(np.ravel(errs)[i])) for i in ok]
    if refine:
        out = [refine_pose(p, corners_px, camera, tag_size_m) for p in out]
    return sorted(out, key=lambda p: p.reproj_px)


def refine_pose(pose: TagPose, corners_px, camera, tag_size_m: float) -> TagPose:
    """The pose polished by OpenCV's Levenberg-Marquardt (``cv2.solvePnPRefineLM``; it stays in the solution's
    own basin), with its RMS corner reprojection error (px)."""
    obj = _tag_object_points(tag_size_m)
    img = np.asarray(corners_px, np.float64).reshape(4, 1, 2)
    K, dist = camera.K, camera.dist_array
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, cv2.Rodrigues(pose.rotation)[0],
                                      pose.translation_m.reshape(3, 1).copy())
    proj = cv2.projectPoints(obj, rvec, tvec, K, dist)[0].reshape(4, 2)
    err = float(np.sqrt(np.mean(np.sum((proj - img.reshape(4, 2)) ** 2, axis=1))))
    return TagPose(pose.tag_id, cv2.Rodrigues(rvec)[0], tvec.reshape(3), err)


def _ang(u, v) -> float:
    """Angle (rad) between two 3-vectors (scalar arithmetic: this runs a few hundred times a frame)."""
    a0, a1, a2 = (float(x) for x in u)
    b0, b1, b2 = (float(x) for x in v)
    den = math.sqrt((a0 * a0 + a1 * a1 + a2 * a2) * (b0 * b0 + b1 * b1 + b2 * b2))
    if den == 0.0:
        return 0.0
    return math.acos(max(-1.0, min(1.0, (a0 * b0 + a1 * b1 + a2 * b2) / den)))


def _pair_cost(a: TagPose, b: TagPose) -> float:
    """How badly two poses of a rigid pair disagree (rad): their planes, and the pair's axis out of the plane."""
    n = a.normal + b.normal
    axis = b.translation_m - a.translation_m
    out_of_plane = abs(np.pi / 2 - _ang(n, axis))
    return _ang(a.normal, b.normal) + 0.5 * out_of_plane


def resolve_pair(cands_a: list[TagPose], cands_b: list[TagPose]) -> tuple[tuple[TagPose, TagPose], float, list]:
    """The IPPE solutions of a link's two tags that agree best (parallel planes, the axis in the plane).

    Returns ((pose a, pose b), the margin (rad) of the best combination over the next, every combination sorted
    by cost as ``(cost, pose a, pose b)``).
    """
    combos = sorted(((_pair_cost(a, b) + 0.002 * (a.reproj_px + b.reproj_px), k, a, b)
                     for k, (a, b) in enumerate((a, b) for a in cands_a for b in cands_b)), key=lambda c: c[:2])
    margin = combos[1][0] - combos[0][0] if len(combos) > 1 else np.inf
    return (combos[0][2], combos[0][3]), float(margin), [(c[0], c[2], c[3]) for c in combos]


TIE_RAD = np.radians(2.0)


def choose_poses(candidates: dict, up_cam=None, prior_normal=None, links=None) -> tuple[dict, np.ndarray | None]:
    """Resolve each tag's two-fold IPPE ambiguity.

    First by the other tag of the same link (``links``: name to tag ids; a rigid pair shares its plane and its
    axis, :func:`resolve_pair`); the arm-plane normal from the pairs so resolved then settles single tags and pairs
    whose combinations tie (margin under ``TIE_RAD``): all tags of the arm lie in parallel planes. Only when no
    pair settled it do the vertical arm plane (``up_cam``, gravity known) and the previous frame's normal
    (``prior_normal``) break the tie; else the lower reprojection error. Returns (id to chosen TagPose, the unit
    consensus normal, pointing away from the camera, or None).
    """
    cands = {k: v for k, v in candidates.items() if v}
    if not cands:
        return {}, None
    links = links if links is not None else {}
    chosen: dict = {}
    ties: list = []
    for ids in links.values():
        if len(ids) == 2 and all(t in cands for t in ids):
            (pa, pb), margin, combos = resolve_pair(cands[ids[0]], cands[ids[1]])
            if margin >= TIE_RAD:
                chosen[ids[0]], chosen[ids[1]] = pa, pb
            else:
                ties.append((ids, combos))
    ref = None
    if chosen:
        ref = np.mean([p.normal for p in chosen.values()], axis=0)
    elif prior_normal is not None:
        ref = np.asarray(prior_normal, float)

    def score(poses) -> float:
        s = 0.002 * sum(p.reproj_px for p in poses)
        for p in poses:
            if ref is not None:
                s += _ang(p.normal, ref)
            if up_cam is not None:
                s += abs(float(p.normal @ np.asarray(up_cam, float)))
        return s

    for ids, combos in ties:
        close = [c for c in combos if c[0] - combos[0][0] < TIE_RAD]
        best = min(close, key=lambda c: score((c[1], c[2])))
        chosen[ids[0]], chosen[ids[1]] = best[1], best[2]
    if ref is None and chosen:
        ref = np.mean([p.normal for p in chosen.values()], axis=0)
    for t, v in cands.items():
        if t not in chosen:
            chosen[t] = min(v, key=lambda p: score((p,)))
    normal = np.mean([p.normal for p in chosen.values()], axis=0)
    normal /= np.linalg.norm(normal)
    if normal @ np.mean([p.translation_m for p in chosen.values()], axis=0) < 0:
        normal = -normal
    return chosen, normal


def _inclination(d, up, forward) -> float:
    """Inclination (rad) above the horizontal of direction ``d``, signed towards ``forward`` (all camera frame)."""
    vert = float(d @ up)
    horiz = float(np.sqrt(max(d @ d - vert * vert, 0.0)))
    return float(np.arctan2(vert, horiz if d @ forward >= 0 else -horiz))


def pnp_link_angle(poses: list[TagPose], centers_px: list, camera, normal, up, forward) -> float | None:
    """Inclination (rad) of a link from its tags' poses, in the camera frame; None when the geometry fails.

    Two tags: their centre rays meet the plane through the tags' mean position with the arm normal; the line
    from the first tag's point to the second's is the marker line (the rig's tag order fixes its direction, so
    the angle cannot turn by 180 deg). None when a ray meets the plane behind the camera (a normal seen edge-on).
    One tag: its own x axis (the bottom edge, mounted along the link), projected into the arm plane.
    """
    n = np.asarray(normal, float)
    if len(poses) == 2:
        p0 = np.mean([p.translation_m for p in poses], axis=0)
        rays = camera.unproject(np.asarray(centers_px, float).reshape(2, 2), 1.0)
        denom = rays @ n
        if np.any(np.abs(denom) < 1e-9):
            return None
        depth = (n @ p0) / denom
        if np.any(depth <= 0):
            return None
        pts = rays * depth[:, None]  # ray-plane intersection
        d = pts[1] - pts[0]
    elif len(poses) == 1:
        x = poses[0].rotation[:, 0]
        d = x - (x @ n) * n
    else:
        raise InputError(f"pnp_link_angle: needs 1 or 2 tag poses, got {len(poses)}")
    return _inclination(d, up, forward)


def _quad_center(c: np.ndarray) -> np.ndarray:
    """Intersection (2,) of the diagonals 0-2 and 1-3 of a quad (4, 2)."""
    p = np.cross(np.append(c[0], 1.0), np.append(c[2], 1.0))
    q = np.cross(np.append(c[1], 1.0), np.append(c[3], 1.0))
    x = np.cross(p, q)
    return x[:2] / x[2]


def _image_frame(rig: Rig, by_id: dict):
    """Image up/forward (planar) and the horizon source."""
    ref = rig.reference_tag
    if ref is not None and ref in by_id:
        # An upright reference tag: its bottom edge, turned down by its tilt, is the image's horizontal.
        c = by_id[ref].corners_px
        edge = (c[1] - c[0]) + (c[2] - c[3])
        edge = edge / np.linalg.norm(edge)
        t = rig.reference_tilt_rad
        hx = np.array([np.cos(t) * edge[0] - np.sin(t) * edge[1], np.sin(t) * edge[0] + np.cos(t) * edge[1]])
        return np.array([hx[1], -hx[0]]), rig.forward_sign * hx, "reference"
    if rig.gravity_camera is not None:
        g = rig.gravity_camera
        up = -g[:2] / max(np.linalg.norm(g[:2]), 1e-9)
        fwd = rig.forward_sign * np.array([-up[1], up[0]])
        return up, fwd, "gravity"
    return np.array([0.0, -1.0]), np.array([rig.forward_sign, 0.0]), "level"


def measure_links(detections: list[TagDetection], rig: Rig, method: str = "planar",
                  prior_normal=None) -> FrameAngles:
    """Measure every rig link's marker-line inclination in one frame's detections.

    Detections of ids outside the rig are ignored; a link with no tag in view is ``quality='none'``.
    """
    if method not in METHODS:
        raise InputError(f"method: must be one of {', '.join(METHODS)}, got {method!r}")
    if method == "pnp" and rig.camera is None:
        raise InputError(f"{rig.source}: --method pnp needs camera intrinsics (key 'camera') in the rig")
    wanted = rig.tag_ids
    by_id: dict[int, TagDetection] = {}
    for d in detections:
        if d.tag_id in wanted and (d.tag_id not in by_id or d.decision_margin > by_id[d.tag_id].decision_margin):
            by_id[d.tag_id] = d
    links: dict[str, LinkAngle] = {}
    cam = rig.camera
    if cam is not None and cam.distorted:
        # Undistort once, back to pixels of the ideal pinhole (both methods then work on straight lines).
        if by_id:
            flat = np.concatenate([d.corners_px for d in by_id.values()])
            und = cv2.undistortPoints(flat.reshape(-1, 1, 2), cam.K, cam.dist_array, P=cam.K).reshape(-1, 2)
            # The centre of the undistorted quad is where its diagonals meet (the projective centre).
            by_id = {t: TagDetection(t, und[4 * k:4 * k + 4], _quad_center(und[4 * k:4 * k + 4]),
                                     d.decision_margin, d.hamming) for k, (t, d) in enumerate(by_id.items())}
        cam = type(cam)(cam.fx, cam.fy, cam.cx, cam.cy, cam.width_px, cam.height_px)
    if method == "planar":
        up, fwd, horizon = _image_frame(rig, by_id)
        for name, ids in rig.links.items():
            seen = tuple(t for t in ids if t in by_id)
            if not seen:
                links[name] = LinkAngle(name, None, "none", (), 0.0, "no tag of the link in view")
                continue
            margin = min(by_id[t].decision_margin for t in seen)
            if len(ids) == 2 and len(seen) == 2:
                a, s = planar_pair_angle(by_id[ids[0]].corners_px, by_id[ids[1]].corners_px, up, fwd)
                links[name] = LinkAngle(name, a, "pair", seen, s, "", margin)
            else:
                links[name] = LinkAngle(name, planar_single_angle(by_id[seen[0]].corners_px, up, fwd), "single",
                                        seen[:1], 0.0, "", margin)
        poses = {}
        if cam is not None:  # each tag's IPPE pose only for its reprojection error (the planar angle needs none)
            poses = {t: c[0] for t, d in by_id.items() if (c := tag_pose_candidates(d.corners_px, cam,
                                                                                    rig.tag_size_m, t))}
        return FrameAngles(links, horizon, poses)

    cands = {t: tag_pose_candidates(d.corners_px, cam, rig.tag_size_m, t) for t, d in by_id.items()}
    up, horizon = np.array([0.0, -1.0, 0.0]), "level"
    ref_pose = None
    if rig.reference_tag is not None and cands.get(rig.reference_tag):
        ref_pose = cands[rig.reference_tag][0]
    elif rig.gravity_camera is not None:
        up, horizon = -rig.gravity_camera, "gravity"
    arm = {t: v for t, v in cands.items() if t != rig.reference_tag}
    chosen, normal = choose_poses(arm, None if ref_pose is not None else up, prior_normal, rig.links)
    chosen = {t: refine_pose(p, by_id[t].corners_px, cam, rig.tag_size_m) for t, p in chosen.items()}
    if ref_pose is not None:
        # Resolve the reference tag's ambiguity with the arm's plane when there is one (parallel faces).
        if normal is not None:
            ref_pose = min(cands[rig.reference_tag], key=lambda p: -abs(float(p.normal @ normal)))
        ref_pose = refine_pose(ref_pose, by_id[rig.reference_tag].corners_px, cam, rig.tag_size_m)
        chosen[rig.reference_tag] = ref_pose
        t = rig.reference_tilt_rad
        up = ref_pose.rotation @ np.array([np.sin(t), -np.cos(t), 0.0])
        horizon = "reference"
    if normal is not None:
        normal = normal - (normal @ up) * up  # the arm plane is vertical: its normal is horizontal
        normal /= np.linalg.norm(normal)
        forward = rig.forward_sign * np.cross(normal, up)
        forward /= np.linalg.norm(forward)
    for name, ids in rig.links.items():
        seen = tuple(t for t in ids if t in chosen)
        if normal is None or not seen:
            links[name] = LinkAngle(name, None, "none", (), 0.0, "no tag of the link in view")
            continue
        margin = min(by_id[t].decision_margin for t in seen)
        reproj = max(chosen[t].reproj_px for t in seen)
        if len(ids) == 2 and len(seen) == 2:
            a = pnp_link_angle([chosen[t] for t in ids], [by_id[t].center_px for t in ids], cam, normal, up, forward)
            if a is None:
                links[name] = LinkAngle(name, None, "none", seen, 0.0, "the tags' rays meet the arm plane behind "
                                        "the camera", margin, reproj)
                continue
            links[name] = LinkAngle(name, a, "pair", seen, 0.0, "", margin, reproj,
                                    _ang(chosen[ids[0]].normal, chosen[ids[1]].normal))
        else:
            a = pnp_link_angle([chosen[seen[0]]], [by_id[seen[0]].center_px], cam, normal, up, forward)
            links[name] = LinkAngle(name, a, "single", seen[:1], 0.0, "", margin, reproj)
    return FrameAngles(links, horizon, {"normal": normal, **chosen})
