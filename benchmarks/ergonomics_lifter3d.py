"""3D from video on rendered workers, the study's way: a 2D-to-3D lifter trained on construction postures with
MediaPipe's own 2D errors, against MediaPipe's world landmarks, on all 14 activities seen from camera views not used
in training. Writes benchmarks/results/ergonomics_lifter3d.json. Run with OMP_NUM_THREADS=1.

Steps: (1) renders of the 14 activities from ``VIEWS`` training views each (camera azimuth, distance and height
drawn per clip; 8 frames over half a cycle of the motion), MediaPipe run on every frame; (2) lifters trained on
30,000 synthetic poses of the 14 activities seen from training views, their 2D perturbed by MediaPipe's errors on
the renders, plus MediaPipe's own 2D of the renders (each frame 10 x): ``lifter`` draws each synthetic pose's 2D
error from MediaPipe's errors on renders of the same activity from a view within 40 deg (in units of the person's
2D spread; 30 % of poses a Gaussian error of MediaPipe's per-joint bias and scatter instead); the same run also
trains ``lifter_gaussian_error`` (the Gaussian error only) and ``lifter_synthetic_only`` (Gaussian error, no
MediaPipe 2D); (3) all evaluated on 8-frame clips (30 frames/s) from held-out views (camera azimuths 45, 135, 225,
315 deg about a worker facing +x; training views keep 25 deg away from them), MediaPipe tracking as in
``sitepose ergo video``.

Renders and MediaPipe's outputs are cached per clip under ``~/.cache/sitepose-lifter`` (``SITEPOSE_LIFTER_CACHE``),
keyed by the clip's parameters and MediaPipe's version: a rerun skips them (from scratch the benchmark took about
18 minutes on one core: renders 620 s, the rest 430 s; a rerun about 7 minutes).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from sitepose.core.skeleton import JOINTS
from sitepose.core.transforms import look_at
from sitepose.ergonomics.backends.lifted import LiftedBackend
from sitepose.ergonomics.backends.torch import LifterConfig, save_lifter, train_lifter
from sitepose.ergonomics.joint_angles import measure_angles
from sitepose.ergonomics.metrics import mpjpe_mm, pa_mpjpe_mm
from sitepose.ergonomics.mocap import Coco3D
from sitepose.synthetic.workers import ACTIVITIES, activity_motion, pose_skeleton, render_worker_frames

OUT = Path(__file__).parent / "results" / "ergonomics_lifter3d.json"
CACHE = Path(os.environ.get("SITEPOSE_LIFTER_CACHE", Path.home() / ".cache" / "sitepose-lifter"))
CACHE_VERSION = 1
W, H, F = 640, 480, 550.0
K = np.array([[F, 0.0, W / 2], [0.0, F, H / 2], [0.0, 0.0, 1.0]])
TEST_AZ = (45.0, 135.0, 225.0, 315.0)
ROOT = JOINTS.index("pelvis")
STEPS = 6000        # with 30,000 poses: 6,000 poses and 1,500 steps gave 146 mm (PA 77 mm, upper arm 12.9 deg)
N_SYNTH = 30000
VIEWS, FRAMES = 16, 8   # views per activity, frames a clip (scratch runs, 3,000 steps: 4 views 131 mm, 8: 119, 16: 111)
REAL_WEIGHT = 10        # each MediaPipe frame repeated: about a third of the training draws
BANK_DEG, GAUSS_SHARE = 40.0, 0.3
TEST_FRAMES = 8
SEEDS = (0, 1, 2)       # training seeds of the lifters with MediaPipe's 2D: seed 0's figures, all three's MPJPE
SMOOTH_FRAMES = 5
HARD = ("drilling_bent_over", "tying_rebar")


def train_azimuth(rng) -> float:
    while True:
        a = rng.uniform(0, 360)
        if min(abs((a - t + 180) % 360 - 180) for t in TEST_AZ) > 25:
            return a


def camera(az_deg, dist=4.5, height=1.3):
    a = np.radians(az_deg)
    eye = np.array([dist * np.cos(a), dist * np.sin(a), height])
    return eye, np.array([0.0, 0.0, 0.8])


def project(j, eye, target):
    T = look_at(eye, target).inverse()
    c = T.apply(j)
    return np.stack([F * c[..., 0] / c[..., 2] + W / 2, F * c[..., 1] / c[..., 2] + H / 2], -1), c


def spread(kp):
    r = kp - kp[..., ROOT:ROOT + 1, :]
    return np.sqrt((r ** 2).sum(-1).mean(-1))


def clip(name: str, az_deg: float, dist_m: float, height_m: float, frames: int, fps: float, jitter_deg: float,
         seed: int) -> dict:
    """One rendered clip and MediaPipe's output on each frame (cached on disk): truth world/camera joints, truth
    2D, the camera rotation, and MediaPipe's 2D of every joint (NaN where no person was found) and world joints."""
    import mediapipe

    params = {"name": name, "az_deg": round(float(az_deg), 6), "dist_m": round(float(dist_m), 6),
              "height_m": round(float(height_m), 6), "frames": int(frames), "fps": round(float(fps), 6),
              "jitter_deg": float(jitter_deg), "seed": int(seed), "W": W, "H": H, "F": F, "v": CACHE_VERSION,
              "mediapipe": mediapipe.__version__}
    key = hashlib.sha1(json.dumps(params, sort_keys=True).encode()).hexdigest()[:20]
    path = CACHE / f"{name}-{key}.npz"
    if path.is_file():
        with np.load(path) as z:
            return {**{k: z[k] for k in z.files}, "name": name, "az_deg": float(az_deg)}
    from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend

    m = activity_motion(name, frames, fps=fps, rng=seed, jitter_deg=jitter_deg)
    m.params["yaw_deg"][:] = 0.0
    j = pose_skeleton(m.params)
    eye, target = camera(az_deg, dist_m, height_m)
    imgs = render_worker_frames(j, eye_m=eye, target_m=target, width_px=W, height_px=H, focal_px=F)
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
    CACHE.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez_compressed(tmp, **rec)
    tmp.replace(path)
    return {**rec, "name": name, "az_deg": float(az_deg)}


def train_clips(views: int, frames: int = FRAMES, seed: int = 1) -> list[dict]:
    """The 14 activities from ``views`` training views each (azimuth, distance 3.5-6 m, height 1-1.8 m drawn per
    clip), ``frames`` frames over half a cycle (from one key posture to the other)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(views):
        for name in sorted(ACTIVITIES):
            az, d, h = train_azimuth(rng), rng.uniform(3.5, 6.0), rng.uniform(1.0, 1.8)
            fps = 2 * frames / ACTIVITIES[name].period_s
            out.append(clip(name, az, d, h, frames, fps, 6.0, int(rng.integers(2**31))))
    return out


def test_clips(frames: int = TEST_FRAMES, seed: int = 2) -> list[dict]:
    """The 14 activities from the 4 held-out views, 4.5 m away, 1.3 m high, ``frames`` frames at 30 frames/s."""
    rng = np.random.default_rng(seed)
    return [clip(name, az, 4.5, 1.3, frames, 30.0, 3.0, int(rng.integers(2**31)))
            for name in sorted(ACTIVITIES) for az in TEST_AZ]


def frames_of(clips: list[dict]) -> dict[str, np.ndarray]:
    """Every frame where MediaPipe gave all 18 joints, flattened (with its clip's index, activity and azimuth)."""
    keys = ("cam_m", "kp_px", "mp_kp18_px", "mp_joints_m")
    out: dict[str, list] = {k: [] for k in (*keys, "R", "name", "az_deg", "clip", "frame")}
    for ci, c in enumerate(clips):
        for i in range(len(c["cam_m"])):
            if c["found"][i] and np.isfinite(c["mp_kp18_px"][i]).all():
                for k in keys:
                    out[k].append(c[k][i])
                out["R"].append(c["R"])
                out["name"].append(c["name"])
                out["az_deg"].append(c["az_deg"])
                out["clip"].append(ci)
                out["frame"].append(i)
    return {k: np.array(v) for k, v in out.items()}


def synthetic_poses(n: int, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(truth 2D px, camera joints m, azimuth deg, activity) of ``n`` poses of the 14 activities from training
    views (distance 3-7 m, height 0.8-2.2 m)."""
    names = sorted(ACTIVITIES)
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


def error_bank(kp_px, names, az_deg, real: dict, rng, window_deg: float = BANK_DEG,
               gauss_share: float = GAUSS_SHARE) -> np.ndarray:
    """2D errors (spread units) for synthetic poses: each one MediaPipe's error on a rendered frame of the same
    activity from a training view within ``window_deg`` of the pose's (any view of it when none is), or, for a
    ``gauss_share`` of the poses, a Gaussian error of MediaPipe's per-joint bias and scatter."""
    res = (real["mp_kp18_px"] - real["kp_px"]) / spread(real["kp_px"])[:, None, None]
    out = res.mean(0) + rng.normal(0.0, 1.0, kp_px.shape) * res.std(0)
    bank = rng.uniform(size=len(kp_px)) >= gauss_share
    for i in np.where(bank)[0]:
        same = np.where(real["name"] == names[i])[0]
        near = same[np.abs((real["az_deg"][same] - az_deg[i] + 180) % 360 - 180) < window_deg]
        out[i] = res[rng.choice(near if len(near) else same)]
    return out


def main() -> None:
    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    # (1) renders from training views and MediaPipe on them; the held-out clips (cached after the first run)
    real = frames_of(train_clips(VIEWS))
    test_c = test_clips()
    test = frames_of(test_c)
    t_render = time.perf_counter() - t0
    print(f"{len(real['cam_m'])} frames of MediaPipe's 2D on training views, {len(test['cam_m'])} held-out frames, "
          f"{t_render:.0f} s")
    res2d = (real["mp_kp18_px"] - real["kp_px"]) / spread(real["kp_px"])[:, None, None]
    sigma, bias = res2d.std(0), res2d.mean(0)
    print("2D error per joint (spread units)", np.round(np.linalg.norm(sigma, axis=1), 3))
    # (2) synthetic poses with MediaPipe's errors, and MediaPipe's own 2D
    skp, scam, saz, snames = synthetic_poses(N_SYNTH, rng)
    sp = spread(skp)[:, None, None]
    noisy = {"bank": skp + error_bank(skp, snames, saz, real, rng) * sp,
             "gauss": skp + (bias + rng.normal(0.0, 1.0, skp.shape) * sigma) * sp}
    recipes = {"lifter": ("bank", REAL_WEIGHT), "lifter_gaussian_error": ("gauss", REAL_WEIGHT),
               "lifter_synthetic_only": ("gauss", 0)}
    paths, train_s, seed_paths = {}, 0.0, {}
    for key, (noise, weight) in recipes.items():
        k_px = np.concatenate([noisy[noise]] + [real["mp_kp18_px"]] * weight)
        c_m = np.concatenate([scam] + [real["cam_m"]] * weight)
        data = Coco3D(c_m, k_px, np.tile(K, (len(k_px), 1, 1)), np.tile([W, H], (len(k_px), 1)), ())
        for seed in SEEDS if weight else SEEDS[:1]:
            t = time.perf_counter()
            model, hist = train_lifter(data, LifterConfig(hidden=256), steps=STEPS, rng=seed)
            print(f"{key} seed {seed}: loss {hist[0] * 1000:.0f} -> {hist[-1] * 1000:.0f} mm in "
                  f"{time.perf_counter() - t:.0f} s")
            train_s = train_s or time.perf_counter() - t
            path = save_lifter(model, Path(tempfile.mkdtemp()) / f"{key}-{seed}.pt")   # an artefact, not shipped
            seed_paths[key, seed] = path
            paths.setdefault(key, path)                     # the figures: seed 0; the others for the spread
    # (3) held-out views, through the backend `sitepose ergo video --lifter` uses
    lifters = {key: LiftedBackend(path, backend=None, focal_px=F) for key, path in paths.items()}
    truth_c = test["cam_m"] - test["cam_m"][:, ROOT:ROOT + 1]
    mp_w = test["mp_joints_m"]                      # level world (x away, y left, z up) back to camera axes
    preds = {"mediapipe": np.stack([-mp_w[..., 1], -mp_w[..., 2], mp_w[..., 0]], -1)}
    preds.update({key: lf.lift_camera(test["mp_kp18_px"], (H, W)) for key, lf in lifters.items()})
    preds.update({f"{key}_exact_2d": lifters[key].lift_camera(test["kp_px"], (H, W)) for key in ("lifter",)})
    out = {"views_test_azimuth_deg": TEST_AZ, "test_clips": len(test_c), "frames": len(test_c) * TEST_FRAMES,
           "found": len(truth_c), "train_s": train_s, "render_and_mediapipe_s": t_render, "train_poses": N_SYNTH,
           "steps": STEPS, "real_2d_views": VIEWS, "real_2d_frames": len(real["cam_m"]),
           "real_2d_weight": REAL_WEIGHT, "error_bank_window_deg": BANK_DEG, "error_gauss_share": GAUSS_SHARE,
           "mp_2d_error_spread_units": np.linalg.norm(sigma, axis=1).round(4).tolist()}
    first = test["frame"] == 0
    hard = np.isin(test["name"], HARD)
    for key, pc in preds.items():
        pcz = np.where(np.isfinite(pc), pc, 0.0)    # MediaPipe's unseen joints count at the root
        mp, pa = mpjpe_mm(pcz, truth_c), pa_mpjpe_mm(pcz, truth_c)
        arm = []
        for p, tc, R, f in zip(pc, truth_c, test["R"], first, strict=True):
            a_p, a_t = measure_angles((R @ p.T).T), measure_angles((R @ tc.T).T)
            arm += [(abs(float(a_p[k] - a_t[k])), f) for k in ("l_upper_arm_flexion_deg", "r_upper_arm_flexion_deg")
                    if np.isfinite(a_p[k])]
        out[key] = {"mpjpe_mm": float(mp.mean()), "pa_mpjpe_mm": float(np.nanmean(pa)),
                    "upper_arm_mean_abs_err_deg": float(np.mean([a for a, _ in arm])),
                    "first_frames": {"frames": int(first.sum()), "mpjpe_mm": float(mp[first].mean()),
                                     "pa_mpjpe_mm": float(np.nanmean(pa[first])),
                                     "upper_arm_mean_abs_err_deg": float(np.mean([a for a, f in arm if f]))},
                    "mpjpe_mm_bent_over_two": float(mp[hard].mean()), "mpjpe_mm_other_twelve": float(mp[~hard].mean()),
                    "per_activity_mpjpe_mm": {a: float(mp[test["name"] == a].mean()) for a in sorted(ACTIVITIES)}}
    for lf in lifters.values():
        lf.close()
    for key in recipes:                                 # the spread over training seeds
        per_seed = []
        for seed in SEEDS:
            if (key, seed) in seed_paths:
                lf_s = LiftedBackend(seed_paths[key, seed], backend=None, focal_px=F)
                per_seed.append(float(mpjpe_mm(lf_s.lift_camera(test["mp_kp18_px"], (H, W)), truth_c).mean()))
                lf_s.close()
        out[key]["mpjpe_mm_per_seed"] = dict(zip(map(str, SEEDS), per_seed, strict=False))
    # the lifter's output averaged over each frame and the 4 before it (causal, as a video could): not used by
    # `ergo video`, a measure of how much of MediaPipe's error changes from frame to frame
    p, sm = preds["lifter"], np.empty_like(preds["lifter"])
    for i in range(len(p)):
        win = (test["clip"] == test["clip"][i]) & (test["frame"] <= test["frame"][i]) & (
            test["frame"] > test["frame"][i] - SMOOTH_FRAMES)
        sm[i] = p[win].mean(0)
    out["lifter_mean_of_last_5_frames_mpjpe_mm"] = float(mpjpe_mm(sm, truth_c).mean())
    lf = out["lifter"]
    out["bars"] = {"mpjpe_le_80mm_step": lf["mpjpe_mm"] <= 80, "mpjpe_le_60mm_goal": lf["mpjpe_mm"] <= 60,
                   "upper_arm_le_10deg": lf["upper_arm_mean_abs_err_deg"] <= 10}
    out["note"] = ("root-relative camera-frame MPJPE over every held-out frame where MediaPipe found the worker "
                   "(first_frames: frame 0 of each clip only, as the benchmark measured before 2026-12-24); "
                   "MediaPipe's world landmarks (hip-centred, metres) mapped to the 18 joints; lifters from "
                   "MediaPipe's 2D of all 18 joints, focal length known (550 px); unseen joints (MediaPipe "
                   "visibility < 0.5) count at the root in MediaPipe's MPJPE and are NaN for angles; "
                   "lifter_exact_2d: the lifter fed the renders' exact 2D; bent_over_two: "
                   + ", ".join(HARD))
    out["seconds"] = time.perf_counter() - t0
    OUT.write_text(json.dumps(out, indent=1) + "\n")
    shown = ("mediapipe", "lifter", "lifter_gaussian_error", "lifter_synthetic_only", "lifter_exact_2d", "bars",
             "found")
    print(json.dumps({k: v for k, v in out.items() if k in shown}, indent=1), f"{out['seconds']:.0f} s")


if __name__ == "__main__":
    main()
