"""3D from video on rendered workers, the study's way: a 2D-to-3D lifter trained on construction postures with
MediaPipe's measured 2D error, against MediaPipe's own world landmarks, on all 14 activities seen from camera views
not used in training. Writes benchmarks/results/ergonomics_lifter3d.json. Run with OMP_NUM_THREADS=1.

Steps: (1) MediaPipe's 2D error (per joint, in units of the person's 2D spread) measured on renders of the 14
activities from 6 training views, 3 frames each; (2) the lifter trained on 30,000 synthetic annotations of the 14
activities from training views, 2D inputs perturbed by that error, and on MediaPipe's own 2D of renders from 10
more training views (4 frames each, weighted 10 x): its errors are not Gaussian, and the lifter learns them; the
lifter trained on the synthetic annotations alone is measured in the same run; (3) all evaluated on renders from
held-out views (camera azimuths 45, 135, 225, 315 deg about a worker facing +x; training views keep 25 deg away
from them).
"""

from __future__ import annotations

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
from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend
from sitepose.ergonomics.backends.torch import LifterConfig, save_lifter, train_lifter
from sitepose.ergonomics.joint_angles import measure_angles
from sitepose.ergonomics.metrics import mpjpe_mm, pa_mpjpe_mm
from sitepose.ergonomics.mocap import Coco3D
from sitepose.synthetic.workers import ACTIVITIES, activity_motion, pose_skeleton, render_worker_frames

OUT = Path(__file__).parent / "results" / "ergonomics_lifter3d.json"
W, H, F = 640, 480, 550.0
TEST_AZ = (45.0, 135.0, 225.0, 315.0)
ROOT = JOINTS.index("pelvis")
STEPS = 6000   # with 30,000 poses: 6,000 poses and 1,500 steps gave 146 mm (PA 77 mm, upper arm 12.9 deg)
REAL_VIEWS, REAL_FRAMES, REAL_WEIGHT = 10, 4, 10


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


def render_set(azimuths, frames, rng):
    """(truth world joints, truth camera joints, truth 2D, images, az) of every activity and view."""
    out = []
    for name in sorted(ACTIVITIES):
        for az in azimuths:
            m = activity_motion(name, frames, rng=rng)
            m.params["yaw_deg"][:] = 0.0
            j = pose_skeleton(m.params)
            eye, target = camera(az)
            imgs = render_worker_frames(j, eye_m=eye, target_m=target, width_px=W, height_px=H, focal_px=F)
            kp, cam = project(j, eye, target)
            out.append((name, az, j, cam, kp, imgs, look_at(eye, target)))
    return out


def main() -> None:
    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    # (1) MediaPipe's 2D error on training views
    calib = [c for _ in range(6) for c in render_set([train_azimuth(rng)], 3, rng)]   # 6 views x 3 frames
    res2d = []
    for _name, _az, _j, _cam, kp, imgs, _ in calib:
        for i, p in run_mediapipe_one(imgs):
            if p.keypoints_pred_px is not None:
                res2d.append((p.keypoints_pred_px - kp[i]) / spread(kp[i]))
    res2d = np.array(res2d)
    sigma = np.sqrt(np.nanmean(res2d ** 2, axis=0) - np.nanmean(res2d, axis=0) ** 2)  # (18, 2)
    bias = np.nanmean(res2d, axis=0)
    print("2D error per joint (spread units)", np.round(np.linalg.norm(sigma, axis=1), 3))
    # (2) training data from training views, 2D perturbed by the measured error
    n = 30000
    kps, cams, Ks = [], [], []
    names = sorted(ACTIVITIES)
    for i in range(n):
        m = activity_motion(names[i % len(names)], 1, rng=rng, jitter_deg=8.0)
        m.params["yaw_deg"][:] = 0.0
        j = pose_skeleton(m.params)[0]
        eye, target = camera(train_azimuth(rng), rng.uniform(3.0, 7.0), rng.uniform(0.8, 2.2))
        kp, c = project(j, eye, target)
        kp = kp + (bias + rng.normal(0.0, 1.0, (18, 2)) * sigma) * spread(kp)
        kps.append(kp)
        cams.append(c)
        Ks.append([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1]])
    real_kp, real_cam = real_pairs(np.random.default_rng(1))       # its own generator: the test set stays put
    print(f"{len(real_kp)} frames of MediaPipe's 2D on training views")
    paths, train_s = {}, 0.0
    for key, weight in (("lifter", REAL_WEIGHT), ("lifter_synthetic_only", 0)):
        k_px = np.concatenate([np.array(kps)] + [real_kp] * weight)
        c_m = np.concatenate([np.array(cams)] + [real_cam] * weight)
        data = Coco3D(c_m, k_px, np.tile(np.array(Ks[0], float), (len(k_px), 1, 1)), np.tile([W, H], (len(k_px), 1)),
                      ())
        t = time.perf_counter()
        model, hist = train_lifter(data, LifterConfig(hidden=256), steps=STEPS, rng=0)
        print(f"{key}: loss {hist[0] * 1000:.0f} -> {hist[-1] * 1000:.0f} mm in {time.perf_counter() - t:.0f} s")
        train_s = train_s or time.perf_counter() - t
        paths[key] = Path(tempfile.mkdtemp()) / f"{key}.pt"          # a benchmark artefact, not shipped
        save_lifter(model, paths[key])
    # (3) held-out views
    test = render_set(TEST_AZ, 1, rng)
    lifters = {key: LiftedBackend(path, backend=None, focal_px=F) for key, path in paths.items()}
    per = {"mediapipe": [], **{key: [] for key in paths}}
    arm = {key: [] for key in per}
    found = 0
    total = 0
    for name, _az, _j, cam, _kp, imgs, wfc in test:
        for i, p in run_mediapipe_one(imgs):
            found += 1
            truth_c = cam[i] - cam[i][ROOT]
            # MediaPipe world landmarks back to camera axes: p.joints_m is level-world (x away, y left, z up)
            mp_w = np.asarray(p.joints_m)
            mp_c = np.stack([-mp_w[:, 1], -mp_w[:, 2], mp_w[:, 0]], -1)
            lifted = {key: lf.lift_camera(p.keypoints_pred_px[None], (H, W))[0] for key, lf in lifters.items()}
            R = wfc.rotation
            tw = (R @ truth_c.T).T
            for key, pc in (("mediapipe", mp_c), *lifted.items()):
                ok = np.isfinite(pc).all(1)
                pcz = np.where(ok[:, None], pc, 0.0)
                per[key].append((name, float(mpjpe_mm(pcz[None], truth_c[None])[0]),
                                 float(pa_mpjpe_mm(pcz[None], truth_c[None])[0])))
                pw = (R @ pc.T).T
                a_p, a_t = measure_angles(pw), measure_angles(tw)
                keys = ("l_upper_arm_flexion_deg", "r_upper_arm_flexion_deg")
                arm[key] += [abs(float(a_p[k] - a_t[k])) for k in keys if np.isfinite(a_p[k])]
        total += len(imgs)
    for lf in lifters.values():
        lf.close()
    out = {"views_test_azimuth_deg": TEST_AZ, "frames": total, "found": found, "train_s": train_s,
           "train_poses": n, "steps": STEPS, "real_2d_frames": len(real_kp), "real_2d_weight": REAL_WEIGHT,
           "mp_2d_error_spread_units": np.linalg.norm(sigma, axis=1).round(4).tolist()}
    for key in per:
        mp = np.array([x[1] for x in per[key]])
        pa = np.array([x[2] for x in per[key]])
        out[key] = {"mpjpe_mm": float(mp.mean()), "pa_mpjpe_mm": float(pa.mean()),
                    "upper_arm_mean_abs_err_deg": float(np.mean(arm[key])),
                    "per_activity_mpjpe_mm": {a: float(np.mean([x[1] for x in per[key] if x[0] == a]))
                                              for a in sorted(ACTIVITIES)}}
    lf = out["lifter"]
    out["bars"] = {"mpjpe_le_80mm_step": lf["mpjpe_mm"] <= 80, "mpjpe_le_60mm_goal": lf["mpjpe_mm"] <= 60,
                   "upper_arm_le_10deg": lf["upper_arm_mean_abs_err_deg"] <= 10}
    out["note"] = ("root-relative camera-frame MPJPE; MediaPipe's world landmarks (hip-centred, metres) mapped to "
                   "the 18 joints; lifter from MediaPipe's 2D of all 18 joints, focal length known (550 px); unseen "
                   "joints (MediaPipe visibility < 0.5) count at the root in MediaPipe's MPJPE and are NaN for angles")
    out["seconds"] = time.perf_counter() - t0
    OUT.write_text(json.dumps(out, indent=1) + "\n")
    shown = ("mediapipe", "lifter", "lifter_synthetic_only", "bars", "found")
    print(json.dumps({k: v for k, v in out.items() if k in shown}, indent=1), f"{out['seconds']:.0f} s")


def real_pairs(rng) -> tuple[np.ndarray, np.ndarray]:
    """MediaPipe's 2D (K, 18, 2) px and the truth's camera joints (K, 18, 3) m on renders from REAL_VIEWS training
    views, REAL_FRAMES frames each (frames where MediaPipe gives every joint)."""
    kp_px, cam_m = [], []
    for _ in range(REAL_VIEWS):
        for _name, _az, _j, cam, _kp, imgs, _ in render_set([train_azimuth(rng)], REAL_FRAMES, rng):
            for i, p in run_mediapipe_one(imgs):
                if p.keypoints_pred_px is not None and np.isfinite(p.keypoints_pred_px).all():
                    kp_px.append(p.keypoints_pred_px)
                    cam_m.append(cam[i])
    return np.array(kp_px), np.array(cam_m)


def run_mediapipe_one(imgs):
    backend = MediaPipeBackend(max_people=1)
    try:
        for i, img in enumerate(imgs):
            people = backend(img)
            if people:
                yield i, people[0]
    finally:
        backend.close()


if __name__ == "__main__":
    main()
