"""The lifter's training material, the ergonomics study's way: construction postures with MediaPipe's own 2D error.

Rendered workers of the 14 activities (:mod:`sitepose.synthetic.workers`) are seen from training views, MediaPipe
runs on every frame, and a 2D-to-3D lifter (:mod:`sitepose.ergonomics.backends.torch`) trains on MediaPipe's own
output on the renders: the 18 joints' 2D and BlazePose's 33 landmarks (``inputs="joints18+landmarks33"``, the
shipped recipe). The earlier recipe (``inputs="joints18"``, the 18 joints only) trains on (1)
synthetic poses of the activities whose 2D takes MediaPipe's error on a render of the same activity from a nearby
view (in units of the person's 2D spread; a share of them a Gaussian error of MediaPipe's per-joint bias and
scatter) and (2) MediaPipe's own 2D of the renders, each frame repeated. ``benchmarks/ergonomics_lifter3d.py``
measures both on views left out of training (``TEST_AZ_DEG``); ``sitepose ergo train-lifter --renders`` runs them,
and the lifter shipped with sitepose was made by the first (``docs/ergonomics.md``).

Renders and MediaPipe's outputs are cached per clip (``cache`` folder), keyed by the clip's parameters,
MediaPipe's version and the backend's ``ANSWERS_REVISION``: a clip of 8 frames costs about 2 s, a cached one a
few ms.
"""

from __future__ import annotations

import copy
import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sitepose.core.skeleton import JOINTS
from sitepose.core.transforms import look_at
from sitepose.synthetic.workers import ACTIVITIES, UPRIGHT_ACTIVITIES, activity_motion, pose_skeleton

__all__ = ["TEST_AZ_DEG", "draw_poses", "frames_of", "render_clip", "render_lifters", "spread_px", "synthetic_poses",
           "test_clips", "train_clips", "training_set", "upright_clips"]

WIDTH_PX, HEIGHT_PX, FOCAL_PX = 640, 480, 550.0
K = np.array([[FOCAL_PX, 0.0, WIDTH_PX / 2], [0.0, FOCAL_PX, HEIGHT_PX / 2], [0.0, 0.0, 1.0]])
TEST_AZ_DEG = (45.0, 135.0, 225.0, 315.0)   # held-out camera azimuths about a worker facing +x
TEST_GAP_DEG = 25.0                          # training views keep this far from them
CACHE_VERSION = 1
_ROOT = JOINTS.index("pelvis")


def default_cache() -> Path:
    import os

    return Path(os.environ.get("SITEPOSE_LIFTER_CACHE", Path.home() / ".cache" / "sitepose-lifter"))


def train_azimuth(rng) -> float:
    """A camera azimuth (deg) at least ``TEST_GAP_DEG`` from every held-out one."""
    while True:
        a = rng.uniform(0, 360)
        if min(abs((a - t + 180) % 360 - 180) for t in TEST_AZ_DEG) > TEST_GAP_DEG:
            return a


def camera(az_deg: float, dist_m: float = 4.5, height_m: float = 1.3) -> tuple[np.ndarray, np.ndarray]:
    """Eye and target (m) of a camera ``dist_m`` from a worker at the origin, looking at the hips."""
    a = np.radians(az_deg)
    return np.array([dist_m * np.cos(a), dist_m * np.sin(a), height_m]), np.array([0.0, 0.0, 0.8])


def project(joints_m, eye_m, target_m) -> tuple[np.ndarray, np.ndarray]:
    """(2D px, camera-frame joints m) of world joints seen by the study's 640 x 480, 550 px camera."""
    c = look_at(eye_m, target_m).inverse().apply(joints_m)
    return np.stack([FOCAL_PX * c[..., 0] / c[..., 2] + WIDTH_PX / 2,
                     FOCAL_PX * c[..., 1] / c[..., 2] + HEIGHT_PX / 2], -1), c


def spread_px(kp_px) -> np.ndarray:
    """The rms distance of the 2D joints from the pelvis (px): the unit of the 2D error model."""
    r = kp_px - kp_px[..., _ROOT:_ROOT + 1, :]
    return np.sqrt((r ** 2).sum(-1).mean(-1))


def render_clip(name: str, az_deg: float, dist_m: float, height_m: float, frames: int, fps: float,
                jitter_deg: float, seed: int, cache: Path | None = None) -> dict:
    """One rendered clip and MediaPipe's output on each frame (tracking through the clip as ``ergo video`` does):
    truth world and camera joints, truth 2D, the camera rotation, and MediaPipe's 2D of every joint (NaN where no
    person was found), world joints and 33 landmarks. Cached in ``cache`` (default :func:`default_cache`)."""
    import mediapipe

    from sitepose.ergonomics.backends.mediapipe import ANSWERS_REVISION

    cache = default_cache() if cache is None else Path(cache)
    params = {"name": name, "az_deg": round(float(az_deg), 6), "dist_m": round(float(dist_m), 6),
              "height_m": round(float(height_m), 6), "frames": int(frames), "fps": round(float(fps), 6),
              "jitter_deg": float(jitter_deg), "seed": int(seed), "W": WIDTH_PX, "H": HEIGHT_PX, "F": FOCAL_PX,
              "v": CACHE_VERSION, "mediapipe": mediapipe.__version__, "backend": ANSWERS_REVISION}
    key = hashlib.sha1(json.dumps(params, sort_keys=True).encode()).hexdigest()[:20]
    path = cache / f"{name}-{key}.npz"
    if path.is_file():
        with np.load(path) as z:
            return {**{k: z[k] for k in z.files}, "name": name, "az_deg": float(az_deg)}
    from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend
    from sitepose.synthetic.workers import render_worker_frames

    m = activity_motion(name, frames, fps=fps, rng=seed, jitter_deg=jitter_deg)
    m.params["yaw_deg"][:] = 0.0
    j = pose_skeleton(m.params)
    eye, target = camera(az_deg, dist_m, height_m)
    imgs = render_worker_frames(j, eye_m=eye, target_m=target, width_px=WIDTH_PX, height_px=HEIGHT_PX,
                                focal_px=FOCAL_PX)
    kp, cam = project(j, eye, target)
    rec = {"world_m": j, "cam_m": cam, "kp_px": kp, "R": look_at(eye, target).rotation,
           "found": np.zeros(frames, bool), "mp_kp18_px": np.full((frames, 18, 2), np.nan),
           "mp_joints_m": np.full((frames, 18, 3), np.nan), "mp_lm_px": np.full((frames, 33, 2), np.nan),
           "mp_lm_world_m": np.full((frames, 33, 3), np.nan), "mp_vis": np.full((frames, 33), np.nan)}
    backend = MediaPipeBackend(max_people=1)
    try:
        for i, img in enumerate(imgs):
            people = backend(img)
            if people:
                p = people[0]
                rec["found"][i] = True
                rec["mp_kp18_px"][i] = p.keypoints_pred_px
                rec["mp_joints_m"][i] = p.joints_m
                rec["mp_lm_px"][i] = p.landmarks_px
                rec["mp_lm_world_m"][i] = p.landmarks_world_m
                rec["mp_vis"][i] = p.landmarks_visibility
    finally:
        backend.close()
    cache.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez_compressed(tmp, **rec)
    tmp.replace(path)
    return {**rec, "name": name, "az_deg": float(az_deg)}


def train_clips(views: int, frames: int = 8, seed: int = 1, activities=None, cache: Path | None = None,
                progress: Callable[[], None] | None = None) -> list[dict]:
    """The activities (default all 14) from ``views`` training views each (azimuth, distance 3.5-6 m, height
    1-1.8 m drawn per clip), ``frames`` frames over half a cycle of the motion (one key posture to the other)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(views):
        for name in sorted(ACTIVITIES):
            az, d, h = train_azimuth(rng), rng.uniform(3.5, 6.0), rng.uniform(1.0, 1.8)
            clip_seed = int(rng.integers(2**31))      # drawn for every activity: a subset keeps the same clips
            if activities is None or name in activities:
                fps = 2 * frames / ACTIVITIES[name].period_s
                out.append(render_clip(name, az, d, h, frames, fps, 6.0, clip_seed, cache))
                if progress:
                    progress()
    return out


def upright_clips(views: int, frames: int = 8, seed: int = 99, cache: Path | None = None,
                  progress: Callable[[], None] | None = None) -> list[dict]:
    """The upright activities (:data:`~sitepose.synthetic.workers.UPRIGHT_ACTIVITIES`) from ``views`` training views
    each, drawn as :func:`train_clips` draws its views, from their own generator (the fourteen's clips stay as
    they are)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(views):
        az, d, h = train_azimuth(rng), rng.uniform(3.5, 6.0), rng.uniform(1.0, 1.8)
        clip_seed = int(rng.integers(2**31))
        for name in UPRIGHT_ACTIVITIES:
            fps = 2 * frames / UPRIGHT_ACTIVITIES[name].period_s
            out.append(render_clip(name, az, d, h, frames, fps, 6.0, clip_seed, cache))
            if progress:
                progress()
    return out


def test_clips(frames: int = 8, seed: int = 2, cache: Path | None = None) -> list[dict]:
    """The 14 activities from the held-out views, 4.5 m away, 1.3 m high, ``frames`` frames at 30 frames/s."""
    rng = np.random.default_rng(seed)
    return [render_clip(name, az, 4.5, 1.3, frames, 30.0, 3.0, int(rng.integers(2**31)), cache)
            for name in sorted(ACTIVITIES) for az in TEST_AZ_DEG]


def frames_of(clips: list[dict]) -> dict[str, np.ndarray]:
    """Every frame where MediaPipe gave all 18 joints and 33 landmarks, flattened (with its clip's index, activity
    and azimuth)."""
    keys = ("cam_m", "kp_px", "mp_kp18_px", "mp_joints_m", "mp_lm_px")
    out: dict[str, list] = {k: [] for k in (*keys, "R", "name", "az_deg", "clip", "frame")}
    for ci, c in enumerate(clips):
        for i in range(len(c["cam_m"])):
            if c["found"][i] and np.isfinite(c["mp_kp18_px"][i]).all() and np.isfinite(c["mp_lm_px"][i]).all():
                for k in keys:
                    out[k].append(c[k][i])
                out["R"].append(c["R"])
                out["name"].append(c["name"])
                out["az_deg"].append(c["az_deg"])
                out["clip"].append(ci)
                out["frame"].append(i)
    return {k: np.array(v) for k, v in out.items()}


def synthetic_poses(n: int, rng, activities=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(truth 2D px, camera joints m, azimuth deg, activity) of ``n`` poses of the activities (default all 14)
    from training views (distance 3-7 m, height 0.8-2.2 m)."""
    names = sorted(activities or ACTIVITIES)
    kps, cams, azs = [], [], []
    for i in range(n):
        m = activity_motion(names[i % len(names)], 1, rng=rng, jitter_deg=8.0)
        m.params["yaw_deg"][:] = 0.0
        j = pose_skeleton(m.params)[0]
        az = train_azimuth(rng)
        eye, target = camera(az, rng.uniform(3.0, 7.0), rng.uniform(0.8, 2.2))
        kp, c = project(j, eye, target)
        kps.append(kp)
        cams.append(c)
        azs.append(az)
    return np.array(kps), np.array(cams), np.array(azs), np.array([names[i % len(names)] for i in range(n)])


def error_bank(kp_px, names, az_deg, real: dict, rng, window_deg: float = 40.0,
               gauss_share: float = 0.3) -> np.ndarray:
    """2D errors (spread units) for synthetic poses: each one MediaPipe's error on a rendered frame of the same
    activity from a training view within ``window_deg`` of the pose's (any view of it when none is; a Gaussian
    error when the activity has no frame), or, for a ``gauss_share`` of the poses, a Gaussian error of MediaPipe's
    per-joint bias and scatter."""
    res = (real["mp_kp18_px"] - real["kp_px"]) / spread_px(real["kp_px"])[:, None, None]
    out = res.mean(0) + rng.normal(0.0, 1.0, np.shape(kp_px)) * res.std(0)
    bank = rng.uniform(size=len(kp_px)) >= gauss_share
    for i in np.where(bank)[0]:
        same = np.where(real["name"] == names[i])[0]
        near = same[np.abs((real["az_deg"][same] - az_deg[i] + 180) % 360 - 180) < window_deg]
        if len(same):
            out[i] = res[rng.choice(near if len(near) else same)]
    return out


def draw_poses(n_synth: int, activities=None) -> tuple[tuple, np.random.Generator]:
    """The recipe's synthetic poses (:func:`synthetic_poses`, seed 0) and the generator after drawing them, from
    which :func:`training_set` draws the poses' 2D errors (copy it to build several sets from the same poses)."""
    rng = np.random.default_rng(0)
    return synthetic_poses(n_synth, rng, activities), rng


def training_set(real: dict, poses: tuple, rng, error: str = "bank", real_weight: int = 10):
    """The lifter's training annotations (:class:`~sitepose.ergonomics.mocap.Coco3D`): the synthetic ``poses``
    (:func:`synthetic_poses`) with MediaPipe's errors (``error`` "bank": drawn per activity and view,
    :func:`error_bank`; "gauss": MediaPipe's per-joint bias and scatter) and MediaPipe's own 2D of the renders
    ``real`` (:func:`frames_of`), each frame ``real_weight`` times."""
    if error not in ("bank", "gauss"):
        raise ValueError(f"error: {error!r} is not 'bank' or 'gauss'")
    if not len(real["cam_m"]):
        raise ValueError("training_set: MediaPipe found no worker in any render")
    skp, scam, saz, snames = poses
    sp = spread_px(skp)[:, None, None]
    if error == "bank":
        noisy = skp + error_bank(skp, snames, saz, real, rng) * sp
    else:
        res = (real["mp_kp18_px"] - real["kp_px"]) / spread_px(real["kp_px"])[:, None, None]
        noisy = skp + (res.mean(0) + rng.normal(0.0, 1.0, skp.shape) * res.std(0)) * sp
    k_px = np.concatenate([noisy] + [real["mp_kp18_px"]] * real_weight)
    c_m = np.concatenate([scam] + [real["cam_m"]] * real_weight)
    return _annotations(c_m, k_px)


def _annotations(cam_m, kp_px):
    """Camera-frame joints (m) and their 2D (px) as annotations of the renders' camera."""
    from sitepose.ergonomics.mocap import Coco3D

    n = len(kp_px)
    return Coco3D(cam_m, kp_px, np.tile(K, (n, 1, 1)), np.tile([WIDTH_PX, HEIGHT_PX], (n, 1)), ())


def render_lifters(views: int = 64, seeds=(0, 1, 2), steps: int | None = None, n_synth: int = 30000, frames: int = 8,
                   activities=None, hidden: int = 256, cache: Path | None = None,
                   progress: Callable[[str, int, int], None] | None = None, real: dict | None = None,
                   poses: tuple | None = None, inputs: str | None = None):
    """The study's recipe end to end: renders from ``views`` training views per activity, MediaPipe on them, then
    one lifter per training seed. ``inputs`` "joints18+landmarks33" (the default, the shipped recipe): the lifters
    read the 18 joints and BlazePose's 33 landmarks and train on MediaPipe's output on the renders alone, the
    upright activities' (:func:`upright_clips`) among them; "joints18" (the earlier recipe): the 18 joints, on
    :func:`training_set` ("bank" error, ``n_synth`` synthetic poses). Returns (the
    lifters, a record of the recipe for the model file). ``progress(stage, done, total)`` is called per clip and per
    lifter; ``steps`` defaults to 24,000 for the shipped recipe and 6,000 for the earlier one. ``real``
    (:func:`frames_of` of :func:`train_clips`) and ``poses`` (:func:`draw_poses`) already drawn for the same
    arguments are used as given (they are not copied; ``poses``' generator is copied)."""
    from sitepose.ergonomics.backends.torch import INPUTS_JOINTS, INPUTS_LANDMARKS, LifterConfig, train_lifter

    inputs = INPUTS_LANDMARKS if inputs is None else inputs
    if inputs not in (INPUTS_JOINTS, INPUTS_LANDMARKS):
        raise ValueError(f"inputs: {inputs!r} is not {INPUTS_JOINTS!r} or {INPUTS_LANDMARKS!r}")
    upright = inputs == INPUTS_LANDMARKS
    steps = (24000 if upright else 6000) if steps is None else steps
    n_act = (len(activities) if activities else len(ACTIVITIES)) + (len(UPRIGHT_ACTIVITIES) if upright else 0)
    done = [0]

    def tick() -> None:
        done[0] += 1
        if progress:
            progress("renders", done[0], views * n_act)

    if real is None:
        clips = train_clips(views, frames, activities=activities, cache=cache, progress=tick)
        if upright:
            clips += upright_clips(views, frames, cache=cache, progress=tick)
        real = frames_of(clips)
    if not len(real["cam_m"]):
        raise ValueError("render_lifters: MediaPipe found no worker in any render")
    landmarks = None
    if upright:
        data, landmarks, n_synth = _annotations(real["cam_m"], real["mp_kp18_px"]), real["mp_lm_px"], 0
    else:
        drawn, rng = poses or draw_poses(n_synth, activities)
        data = training_set(real, drawn, copy.deepcopy(rng), "bank")
    models = []
    for i, seed in enumerate(seeds):
        model, _ = train_lifter(data, LifterConfig(hidden=hidden, inputs=inputs), steps=steps, rng=seed,
                                landmarks_px=landmarks)
        models.append(model)
        if progress:
            progress("lifters", i + 1, len(seeds))
    recipe = {"recipe": "renders", "inputs": inputs, "views": views, "frames": frames,
              "real_2d_frames": len(real["cam_m"]), "synthetic_poses": n_synth, "steps": steps, "seeds": list(seeds),
              "hidden": hidden, "activities": sorted(activities or ACTIVITIES),
              "upright_activities": sorted(UPRIGHT_ACTIVITIES) if upright else [],
              "test_azimuths_left_out_deg": list(TEST_AZ_DEG)}
    return models, recipe
