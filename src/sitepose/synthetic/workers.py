"""Synthetic workers: 18-joint skeletons posed with exact joint angles, and the study's construction activities.

:func:`pose_skeleton` is the exact inverse of :func:`sitepose.ergonomics.joint_angles.measure_angles`: the same
body planes and definitions, so a skeleton posed with given angles measures back to those angles (tested to 1e-6
deg). :data:`ACTIVITIES` holds fourteen construction activities (the CP3D study's list, named after its
descriptions) as two key postures and the task context (load, coupling, activity) that video cannot show; a motion
oscillates between the key postures. Truth scores come from the exact angles.

References
----------
Kim W. et al. (2023), CP3D construction-pose dataset and ergonomic analysis (activities, 18-joint layout).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sitepose.core.skeleton import JOINTS
from sitepose.errors import InputError

__all__ = ["ACTIVITIES", "PARAMS", "UPRIGHT_ACTIVITIES", "Activity", "BodySize", "WorkerMotion", "activity_motion",
           "pose_skeleton"]

_J = {n: i for i, n in enumerate(JOINTS)}
SIDE_PARAMS = ("upper_arm_flexion_deg", "upper_arm_abduction_deg", "lower_arm_flexion_deg", "wrist_flexion_deg",
               "hip_flexion_deg", "knee_flexion_deg")
PARAMS = ("trunk_flexion_deg", "trunk_side_bend_deg", "trunk_twist_deg", "neck_flexion_deg", "neck_side_bend_deg",
          "shoulder_tilt_deg", "yaw_deg") + tuple(f"{p}{k}" for p in ("l_", "r_") for k in SIDE_PARAMS)
"""Posture parameters (deg). ``shoulder_tilt_deg`` > 0 raises the right shoulder (and lowers the left)."""

_DEFAULT = {k: 0.0 for k in PARAMS} | {"l_lower_arm_flexion_deg": 15.0, "r_lower_arm_flexion_deg": 15.0}


@dataclass(frozen=True)
class BodySize:
    """Segment lengths (m) of an adult worker."""

    hip_half_width_m: float = 0.10
    trunk_m: float = 0.50
    shoulder_half_width_m: float = 0.19
    neck_m: float = 0.25
    upper_arm_m: float = 0.30
    forearm_m: float = 0.27
    hand_m: float = 0.08
    thigh_m: float = 0.44
    shank_m: float = 0.43
    ankle_height_m: float = 0.08


def _unit(v):
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rotate(v, k, ang):
    """Rodrigues rotation of v about unit axis k by ang (rad), broadcast."""
    c, s = np.cos(ang)[..., None], np.sin(ang)[..., None]
    return v * c + np.cross(k, v) * s + k * np.einsum("...i,...i->...", k, v)[..., None] * (1 - c)


def _comb(a, x, b, y, c, z):
    """a x + b y + c z for per-pose scalars a, b, c and vectors x, y, z."""
    return a[..., None] * x + b[..., None] * y + c[..., None] * z


def _perp(target, v, fallback):
    """Unit component of ``target`` perpendicular to unit ``v`` (``fallback`` where they are parallel)."""
    t = target - np.einsum("...i,...i->...", target, v)[..., None] * v
    n = np.linalg.norm(t, axis=-1, keepdims=True)
    fb = fallback - np.einsum("...i,...i->...", fallback, v)[..., None] * v
    return np.where(n > 1e-6, t / np.maximum(n, 1e-12), _unit(fb))


def pose_skeleton(params: dict, size: BodySize = BodySize(), root_xy_m=(0.0, 0.0)) -> np.ndarray:
    """An 18-joint skeleton (..., 18, 3) in metres, z up, feet (or knees) on the ground, from posture angles.

    Parameters
    ----------
    params : mapping of :data:`PARAMS` names to degrees (arrays broadcast; missing ones neutral).
    size : segment lengths.
    root_xy_m : pelvis position on the ground plane.
    """
    bad = set(params) - set(PARAMS)
    if bad:
        raise InputError(f"pose_skeleton: unknown parameters {sorted(bad)}")
    shape = np.broadcast_shapes(*(np.shape(v) for v in params.values())) if params else ()
    r = {k: np.broadcast_to(np.radians(np.asarray(params.get(k, _DEFAULT[k]), float)), shape) for k in PARAMS}
    z = np.zeros(shape)
    u0 = np.stack([z, z, z + 1], -1)
    yaw = r["yaw_deg"]
    f0 = np.stack([np.cos(yaw), np.sin(yaw), z], -1)
    l0 = np.cross(u0, f0)
    pelvis = np.zeros(shape + (3,))
    # Trunk direction: flexion in the pelvis sagittal plane, side bend out of it.
    th, sb = r["trunk_flexion_deg"], r["trunk_side_bend_deg"]
    d = _comb(np.cos(sb) * np.sin(th), f0, np.cos(sb) * np.cos(th), u0, np.sin(sb), l0)
    lt = _rotate(_perp(l0, d, f0), d, r["trunk_twist_deg"])
    ft = np.cross(lt, d)
    thorax = pelvis + size.trunk_m * d
    e = r["shoulder_tilt_deg"]
    a_r = size.shoulder_half_width_m * (-np.cos(e)[..., None] * lt + np.sin(e)[..., None] * d)
    j = {"pelvis": pelvis, "thorax": thorax, "r_shoulder": thorax + a_r, "l_shoulder": thorax - a_r}
    nf, ns = r["neck_flexion_deg"], r["neck_side_bend_deg"]
    neck = _comb(np.cos(ns) * np.sin(nf), ft, np.cos(ns) * np.cos(nf), d, np.sin(ns), lt)
    j["head"] = thorax + size.neck_m * neck
    j["nose"] = 0.5 * (j["head"] + thorax)
    for p, sign in (("l_", 1.0), ("r_", -1.0)):
        out = sign * lt
        fl, ab = r[p + "upper_arm_flexion_deg"], r[p + "upper_arm_abduction_deg"]
        v = _comb(np.cos(ab) * np.sin(fl), ft, -np.cos(ab) * np.cos(fl), d, np.sin(ab), out)
        w = _perp(ft, v, d)
        phi = r[p + "lower_arm_flexion_deg"]
        fa = np.cos(phi)[..., None] * v + np.sin(phi)[..., None] * w
        w2 = _perp(ft + d, fa, out)
        om = r[p + "wrist_flexion_deg"]
        hd = np.cos(om)[..., None] * fa + np.sin(om)[..., None] * w2
        j[p + "elbow"] = j[p + "shoulder"] + size.upper_arm_m * v
        j[p + "wrist"] = j[p + "elbow"] + size.forearm_m * fa
        j[p + "hand"] = j[p + "wrist"] + size.hand_m * hd
        hip = pelvis + sign * size.hip_half_width_m * l0
        hf, kf = r[p + "hip_flexion_deg"], r[p + "knee_flexion_deg"]
        thigh = np.sin(hf)[..., None] * f0 - np.cos(hf)[..., None] * u0
        shank = np.sin(hf - kf)[..., None] * f0 - np.cos(hf - kf)[..., None] * u0
        j[p + "hip"] = hip
        j[p + "knee"] = hip + size.thigh_m * thigh
        j[p + "ankle"] = j[p + "knee"] + size.shank_m * shank
    out_j = np.stack([j[n] for n in JOINTS], axis=-2)
    low = np.minimum(out_j[..., [_J["l_ankle"], _J["r_ankle"], _J["l_knee"], _J["r_knee"]], 2].min(-1), np.inf)
    out_j[..., 2] += (size.ankle_height_m - low)[..., None]
    out_j[..., 0] += root_xy_m[0]
    out_j[..., 1] += root_xy_m[1]
    return out_j


@dataclass(frozen=True)
class Activity:
    """A construction activity: two key postures (deg), a period (s) and the context video cannot show."""

    name: str
    description: str
    key0: dict
    key1: dict
    context: dict = field(default_factory=dict)
    period_s: float = 2.0


def _both(**kw):
    out = {}
    for k, v in kw.items():
        if k.startswith(("l_", "r_")) or k in PARAMS:
            out[k] = v
        else:
            out["l_" + k] = v
            out["r_" + k] = v
    return out


ACTIVITIES = {a.name: a for a in (
    Activity("kneeling", "kneeling on both knees, working low in front",
             _both(trunk_flexion_deg=25, neck_flexion_deg=25, knee_flexion_deg=90, upper_arm_flexion_deg=40,
                   lower_arm_flexion_deg=60),
             _both(trunk_flexion_deg=35, neck_flexion_deg=30, knee_flexion_deg=90, upper_arm_flexion_deg=55,
                   lower_arm_flexion_deg=70), {"static_over_1min": True}),
    Activity("carrying_overhead", "carrying a load overhead with both hands, walking",
             _both(neck_flexion_deg=-12, upper_arm_flexion_deg=165, lower_arm_flexion_deg=25, l_hip_flexion_deg=15,
                   r_hip_flexion_deg=-10, l_knee_flexion_deg=10, r_knee_flexion_deg=5),
             _both(neck_flexion_deg=-15, upper_arm_flexion_deg=170, lower_arm_flexion_deg=30, l_hip_flexion_deg=-10,
                   r_hip_flexion_deg=15, l_knee_flexion_deg=5, r_knee_flexion_deg=10),
             {"load_kg": 12.0, "coupling": 1}, 1.2),
    Activity("dragging", "dragging a load backwards, arms behind the body",
             _both(trunk_flexion_deg=20, neck_flexion_deg=10, upper_arm_flexion_deg=-25, lower_arm_flexion_deg=15,
                   hip_flexion_deg=20, knee_flexion_deg=35),
             _both(trunk_flexion_deg=30, neck_flexion_deg=15, upper_arm_flexion_deg=-35, lower_arm_flexion_deg=20,
                   hip_flexion_deg=30, knee_flexion_deg=45), {"load_kg": 20.0, "coupling": 2}),
    Activity("drilling_bent_over", "drilling into the floor, bent over",
             _both(trunk_flexion_deg=65, neck_flexion_deg=25, upper_arm_flexion_deg=70, lower_arm_flexion_deg=80,
                   wrist_flexion_deg=20, hip_flexion_deg=5, knee_flexion_deg=10),
             _both(trunk_flexion_deg=75, neck_flexion_deg=30, upper_arm_flexion_deg=80, lower_arm_flexion_deg=90,
                   wrist_flexion_deg=25, hip_flexion_deg=10, knee_flexion_deg=15),
             {"load_kg": 6.0, "coupling": 1, "static_over_1min": True}),
    Activity("lifting_both_hands", "lifting a load from the floor with both hands",
             _both(trunk_flexion_deg=60, neck_flexion_deg=25, upper_arm_flexion_deg=60, lower_arm_flexion_deg=10,
                   hip_flexion_deg=30, knee_flexion_deg=55),
             _both(trunk_flexion_deg=10, neck_flexion_deg=5, upper_arm_flexion_deg=15, lower_arm_flexion_deg=20,
                   knee_flexion_deg=5), {"load_kg": 15.0, "coupling": 1, "rapid_large_change": True}),
    Activity("installing_windows", "holding a window frame up in front, arms raised",
             _both(trunk_flexion_deg=5, neck_flexion_deg=-20, upper_arm_flexion_deg=100, upper_arm_abduction_deg=25,
                   lower_arm_flexion_deg=55),
             _both(trunk_flexion_deg=0, neck_flexion_deg=-25, upper_arm_flexion_deg=110, upper_arm_abduction_deg=30,
                   lower_arm_flexion_deg=65), {"load_kg": 10.0, "coupling": 2, "static_over_1min": True}),
    Activity("nailing_one_knee", "nailing on one knee, right hand hammering",
             {"trunk_flexion_deg": 40, "neck_flexion_deg": 30, "l_knee_flexion_deg": 90, "r_hip_flexion_deg": 90,
              "r_knee_flexion_deg": 90, "r_upper_arm_flexion_deg": 50, "r_lower_arm_flexion_deg": 70,
              "r_wrist_flexion_deg": 10, "l_upper_arm_flexion_deg": 45, "l_lower_arm_flexion_deg": 60},
             {"trunk_flexion_deg": 45, "neck_flexion_deg": 35, "l_knee_flexion_deg": 90, "r_hip_flexion_deg": 90,
              "r_knee_flexion_deg": 90, "r_upper_arm_flexion_deg": 85, "r_lower_arm_flexion_deg": 110,
              "r_wrist_flexion_deg": 30, "l_upper_arm_flexion_deg": 45, "l_lower_arm_flexion_deg": 60},
             {"repeated_small_range": True}, 0.8),
    Activity("pushing", "pushing a cart, leaning forward",
             _both(trunk_flexion_deg=30, neck_flexion_deg=-5, upper_arm_flexion_deg=55, lower_arm_flexion_deg=30,
                   l_hip_flexion_deg=30, r_hip_flexion_deg=-10, l_knee_flexion_deg=30, r_knee_flexion_deg=5),
             _both(trunk_flexion_deg=35, neck_flexion_deg=-10, upper_arm_flexion_deg=60, lower_arm_flexion_deg=35,
                   l_hip_flexion_deg=-10, r_hip_flexion_deg=30, l_knee_flexion_deg=5, r_knee_flexion_deg=30),
             {"load_kg": 25.0, "coupling": 1}, 1.2),
    Activity("reaching_overhead", "reaching overhead with the right arm, head back",
             {"trunk_flexion_deg": -10, "neck_flexion_deg": -30, "r_upper_arm_flexion_deg": 160,
              "r_upper_arm_abduction_deg": 15, "r_lower_arm_flexion_deg": 20, "shoulder_tilt_deg": 12,
              "l_upper_arm_flexion_deg": 10},
             {"trunk_flexion_deg": -15, "neck_flexion_deg": -35, "r_upper_arm_flexion_deg": 175,
              "r_upper_arm_abduction_deg": 20, "r_lower_arm_flexion_deg": 30, "shoulder_tilt_deg": 15,
              "l_upper_arm_flexion_deg": 15}, {"static_over_1min": True}),
    Activity("ladder_work", "on a ladder, one foot a rung higher, arms up",
             {"neck_flexion_deg": -20, "r_hip_flexion_deg": 45, "r_knee_flexion_deg": 55,
              "l_upper_arm_flexion_deg": 120, "l_lower_arm_flexion_deg": 60, "r_upper_arm_flexion_deg": 100,
              "r_lower_arm_flexion_deg": 70},
             {"neck_flexion_deg": -25, "r_hip_flexion_deg": 45, "r_knee_flexion_deg": 55,
              "l_upper_arm_flexion_deg": 130, "l_lower_arm_flexion_deg": 70, "r_upper_arm_flexion_deg": 110,
              "r_lower_arm_flexion_deg": 80}, {"static_over_1min": True}),
    Activity("sitting_bent", "sitting on a low stool, bent forward to work",
             _both(trunk_flexion_deg=40, neck_flexion_deg=25, hip_flexion_deg=90, knee_flexion_deg=90,
                   upper_arm_flexion_deg=40, lower_arm_flexion_deg=85),
             _both(trunk_flexion_deg=50, neck_flexion_deg=30, hip_flexion_deg=90, knee_flexion_deg=90,
                   upper_arm_flexion_deg=50, lower_arm_flexion_deg=95), {"sitting": True, "static_over_1min": True}),
    Activity("squatting", "squatting to work at floor level",
             _both(trunk_flexion_deg=35, neck_flexion_deg=20, hip_flexion_deg=110, knee_flexion_deg=120,
                   upper_arm_flexion_deg=45, lower_arm_flexion_deg=75),
             _both(trunk_flexion_deg=45, neck_flexion_deg=25, hip_flexion_deg=110, knee_flexion_deg=120,
                   upper_arm_flexion_deg=55, lower_arm_flexion_deg=85), {"static_over_1min": True}),
    Activity("tying_rebar", "tying rebar at foot level, bent over and twisted",
             _both(trunk_flexion_deg=75, trunk_twist_deg=15, neck_flexion_deg=20, upper_arm_flexion_deg=80,
                   lower_arm_flexion_deg=100, wrist_flexion_deg=20, knee_flexion_deg=10),
             _both(trunk_flexion_deg=80, trunk_twist_deg=20, neck_flexion_deg=25, upper_arm_flexion_deg=85,
                   lower_arm_flexion_deg=110, wrist_flexion_deg=30, knee_flexion_deg=15),
             {"repeated_small_range": True}, 1.0),
    Activity("shoveling", "shoveling, bent, twisted and side-bent",
             {"trunk_flexion_deg": 45, "trunk_side_bend_deg": 15, "trunk_twist_deg": 20, "neck_flexion_deg": 15,
              "l_upper_arm_flexion_deg": 60, "r_upper_arm_flexion_deg": 30, "l_lower_arm_flexion_deg": 30,
              "r_lower_arm_flexion_deg": 70, "l_knee_flexion_deg": 30, "r_knee_flexion_deg": 20},
             {"trunk_flexion_deg": 20, "trunk_side_bend_deg": 5, "trunk_twist_deg": 5, "neck_flexion_deg": 5,
              "l_upper_arm_flexion_deg": 40, "r_upper_arm_flexion_deg": 20, "l_lower_arm_flexion_deg": 40,
              "r_lower_arm_flexion_deg": 80, "l_knee_flexion_deg": 15, "r_knee_flexion_deg": 10},
             {"load_kg": 8.0, "coupling": 1, "rapid_large_change": True}, 1.5),
)}
"""The fourteen construction activities."""

UPRIGHT_ACTIVITIES = {a.name: a for a in (
    Activity("walking_upright", "standing and walking upright, arms swinging",
             {"trunk_flexion_deg": 3, "neck_flexion_deg": 5, "l_hip_flexion_deg": 20, "r_hip_flexion_deg": -15,
              "l_knee_flexion_deg": 8, "r_knee_flexion_deg": 25, "l_upper_arm_flexion_deg": -15,
              "r_upper_arm_flexion_deg": 20, "l_lower_arm_flexion_deg": 15, "r_lower_arm_flexion_deg": 25},
             {"trunk_flexion_deg": 0, "neck_flexion_deg": 0, "l_hip_flexion_deg": -15, "r_hip_flexion_deg": 20,
              "l_knee_flexion_deg": 25, "r_knee_flexion_deg": 8, "l_upper_arm_flexion_deg": 20,
              "r_upper_arm_flexion_deg": -15, "l_lower_arm_flexion_deg": 25, "r_lower_arm_flexion_deg": 15},
             {}, 1.2),
    Activity("standing_working", "standing upright, hands working at chest height",
             {"trunk_flexion_deg": 5, "neck_flexion_deg": 15, "l_upper_arm_flexion_deg": 30,
              "r_upper_arm_flexion_deg": 55, "l_lower_arm_flexion_deg": 80, "r_lower_arm_flexion_deg": 60,
              "l_knee_flexion_deg": 5, "r_knee_flexion_deg": 5},
             {"trunk_flexion_deg": 0, "neck_flexion_deg": 5, "l_upper_arm_flexion_deg": 60,
              "r_upper_arm_flexion_deg": 25, "l_lower_arm_flexion_deg": 50, "r_lower_arm_flexion_deg": 90,
              "l_knee_flexion_deg": 5, "r_knee_flexion_deg": 5}, {}, 2.0),
    Activity("standing_relaxed", "standing upright, arms hanging, weight shifting, looking about",
             {"trunk_flexion_deg": 0, "neck_flexion_deg": 15, "l_upper_arm_flexion_deg": 5,
              "r_upper_arm_flexion_deg": -5, "l_lower_arm_flexion_deg": 10, "r_lower_arm_flexion_deg": 20,
              "l_knee_flexion_deg": 0, "r_knee_flexion_deg": 12, "l_hip_flexion_deg": 0, "r_hip_flexion_deg": 5},
             {"trunk_flexion_deg": 3, "neck_flexion_deg": -10, "l_upper_arm_flexion_deg": -5,
              "r_upper_arm_flexion_deg": 10, "l_lower_arm_flexion_deg": 25, "r_lower_arm_flexion_deg": 5,
              "l_knee_flexion_deg": 12, "r_knee_flexion_deg": 0, "l_hip_flexion_deg": 5, "r_hip_flexion_deg": 0},
             {}, 3.0),
)}
"""Upright postures outside the study's fourteen, for training: a lifter trained on the fourteen alone (nearly all
bent) leaned standing people in real photos 24-29 deg forward (``docs/lab-notes/2026-12-25-landmarks-lifter.md``)."""


@dataclass(frozen=True)
class WorkerMotion:
    """A synthetic motion: joints (N, 18, 3) m, the posture parameters (deg, (N,) each), times (s), the activity."""

    activity: str
    t_s: np.ndarray
    joints_m: np.ndarray
    params: dict
    context: dict


def activity_motion(name: str, n_frames: int = 60, fps: float = 30.0, rng=None, size: BodySize | None = None,
                    jitter_deg: float = 3.0) -> WorkerMotion:
    """A motion of one activity oscillating between its key postures, seen from a random yaw.

    ``jitter_deg`` adds a smooth random offset per parameter (same seed, same motion).
    """
    known = ACTIVITIES | UPRIGHT_ACTIVITIES
    if name not in known:
        raise InputError(f"activity: unknown {name!r}; expected one of {sorted(known)}")
    if n_frames < 1:
        raise InputError(f"n_frames: must be >= 1, got {n_frames}")
    rng = np.random.default_rng(rng)
    act = known[name]
    t = np.arange(n_frames) / fps
    s = 0.5 * (1 - np.cos(2 * np.pi * t / act.period_s))
    params = {}
    for k in sorted(set(act.key0) | set(act.key1)):      # sorted: a set of str iterates by the hash seed
        a, b = act.key0.get(k, _DEFAULT[k]), act.key1.get(k, _DEFAULT[k])
        params[k] = a + (b - a) * s + jitter_deg * np.sin(2 * np.pi * t / (3.0 + rng.uniform()) + rng.uniform(0, 6.3))
    params["yaw_deg"] = np.full(n_frames, rng.uniform(-180, 180))
    for side in ("l_", "r_"):  # elbow flexion stays positive
        k = side + "lower_arm_flexion_deg"
        if k in params:
            params[k] = np.abs(params[k])
        w = side + "wrist_flexion_deg"
        if w in params:
            params[w] = np.abs(params[w])
    joints = pose_skeleton(params, size or BodySize())
    return WorkerMotion(name, t, joints, params, dict(act.context))


# --- rendering (pyrender, headless EGL): a humanoid of capsules in work clothes, for video tests ---

_SKIN, _SHIRT, _VEST, _PANTS, _BOOT = (224, 172, 140), (40, 90, 190), (255, 140, 0), (60, 60, 72), (45, 35, 25)
_HAIR = (50, 35, 25)


def _capsule(a, b, radius, color):
    import trimesh

    d = np.asarray(b, float) - np.asarray(a, float)
    length = float(np.linalg.norm(d))
    m = trimesh.creation.capsule(height=max(length, 1e-3), radius=radius, count=[10, 10])
    z = d / max(length, 1e-9)
    x = np.cross(z, [0.0, 0.0, 1.0]) if abs(z[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, np.cross(z, x), z, (np.asarray(a) + np.asarray(b)) / 2
    m.apply_transform(t)
    m.visual.vertex_colors = np.tile(np.array([*color, 255], np.uint8), (len(m.vertices), 1))
    return m


def worker_meshes(joints_m) -> list:
    """Trimesh capsules and a head sphere dressing one 18-joint skeleton (m, z up)."""
    import trimesh

    j = {n: np.asarray(joints_m)[i] for n, i in _J.items()}
    head = trimesh.creation.icosphere(radius=0.11, subdivisions=2)
    head.apply_translation(j["head"])
    head.visual.vertex_colors = np.tile(np.array([*_SKIN, 255], np.uint8), (len(head.vertices), 1))
    # A face, and hair on the back of the head: without them a pose model cannot tell the worker's front from
    # the back (and swaps left and right).
    side = (j["l_shoulder"] - j["r_shoulder"]) / (np.linalg.norm(j["l_shoulder"] - j["r_shoulder"]) + 1e-12)
    up = j["head"] - j["thorax"]
    up = up / (np.linalg.norm(up) + 1e-12)
    face = np.cross(side, up)
    face = face / (np.linalg.norm(face) + 1e-12)
    hair = trimesh.creation.icosphere(radius=0.108, subdivisions=2)
    hair.apply_translation(j["head"] - 0.03 * face + 0.015 * up)
    hair.visual.vertex_colors = np.tile(np.array([*_HAIR, 255], np.uint8), (len(hair.vertices), 1))
    ms = [head, hair]
    for k in (-1.0, 1.0):
        eye = trimesh.creation.icosphere(radius=0.016, subdivisions=1)
        eye.apply_translation(j["head"] + 0.095 * face + 0.035 * k * side + 0.02 * up)
        eye.visual.vertex_colors = np.tile(np.array([20, 20, 20, 255], np.uint8), (len(eye.vertices), 1))
        ms.append(eye)
    ms.append(_capsule(j["head"] + 0.09 * face, j["head"] + 0.125 * face - 0.02 * up, 0.014, _SKIN))   # nose
    ms += [_capsule(j["thorax"], 0.6 * j["head"] + 0.4 * j["thorax"], 0.05, _SKIN),
           _capsule(j["pelvis"], j["thorax"], 0.15, _VEST), _capsule(j["l_shoulder"], j["r_shoulder"], 0.07, _VEST),
           _capsule(j["l_hip"], j["r_hip"], 0.09, _PANTS)]
    left = (j["l_hip"] - j["r_hip"]) / (np.linalg.norm(j["l_hip"] - j["r_hip"]) + 1e-12)
    fwd = np.cross(left, [0.0, 0.0, 1.0])
    for s in ("l_", "r_"):
        ms += [_capsule(j[s + "shoulder"], j[s + "elbow"], 0.05, _SHIRT),
               _capsule(j[s + "elbow"], j[s + "wrist"], 0.04, _SHIRT),
               _capsule(j[s + "wrist"], j[s + "hand"], 0.035, _SKIN),
               _capsule(j[s + "hip"], j[s + "knee"], 0.075, _PANTS),
               _capsule(j[s + "knee"], j[s + "ankle"], 0.06, _PANTS)]
        foot = j[s + "ankle"] - np.array([0.0, 0.0, 0.04])
        ms.append(_capsule(foot - 0.04 * fwd, foot + 0.13 * fwd, 0.045, _BOOT))
    return ms


def render_worker_frames(joints_seq, eye_m=(3.5, 1.2, 1.3), target_m=(0.0, 0.0, 0.9), width_px: int = 640,
                         height_px: int = 480, focal_px: float = 550.0) -> list[np.ndarray]:
    """BGR frames (H, W, 3) of skeletons (N, 18, 3) dressed as workers on a ground plane, seen from ``eye_m``.

    ``joints_seq`` may hold several people per frame as (N, P, 18, 3).
    """
    import os

    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import pyrender
    import trimesh

    from sitepose.core.transforms import look_at

    seq = np.asarray(joints_seq, float)
    if seq.ndim == 3:
        seq = seq[:, None]
    ground = trimesh.creation.box(extents=[40.0, 40.0, 0.02])
    ground.apply_translation([0.0, 0.0, -0.01])
    ground.visual.vertex_colors = np.tile(np.array([150, 140, 120, 255], np.uint8), (len(ground.vertices), 1))
    ground_mesh = pyrender.Mesh.from_trimesh(ground)
    pose_gl = look_at(eye_m, target_m).as_matrix() @ np.diag([1.0, -1.0, -1.0, 1.0])
    renderer = pyrender.OffscreenRenderer(width_px, height_px)
    frames = []
    try:
        for people in seq:
            scene = pyrender.Scene(bg_color=[0.55, 0.7, 0.9, 1.0], ambient_light=[0.35, 0.35, 0.35])
            scene.add(ground_mesh)
            for person in people:
                for m in worker_meshes(person):
                    scene.add(pyrender.Mesh.from_trimesh(m, smooth=False))
            scene.add(pyrender.IntrinsicsCamera(focal_px, focal_px, width_px / 2, height_px / 2), pose=pose_gl)
            scene.add(pyrender.DirectionalLight(color=np.ones(3), intensity=3.0), pose=pose_gl)
            rgb, _ = renderer.render(scene)
            frames.append(np.ascontiguousarray(rgb[..., ::-1]))
    finally:
        renderer.delete()
    return frames
