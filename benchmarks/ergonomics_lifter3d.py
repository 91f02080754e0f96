"""3D from video on rendered workers, the study's way: a 2D-to-3D lifter trained on construction postures with
MediaPipe's own 2D errors, against MediaPipe's world landmarks, on all 14 activities seen from camera views not used
in training. Writes benchmarks/results/ergonomics_lifter3d.json. Run with OMP_NUM_THREADS=1.

The recipe is :mod:`sitepose.studies.lifter_training` (the one ``sitepose ergo train-lifter --renders`` runs and the
shipped lifter was made by): (1) renders of the 14 activities from ``VIEWS`` training views each, MediaPipe run on
every frame; (2) lifters reading the 18 joints and BlazePose's 33 landmarks, trained on MediaPipe's output on the
renders (the 14 activities and the 3 upright ones of ``UPRIGHT_ACTIVITIES``), one per training seed; ``lifter`` is
their mean (the shipped ensemble). ``lifter_joints18`` is the earlier recipe's ensemble on the renders of the 14:
the 18 joints only, trained on 30,000 synthetic poses of the 14 activities whose 2D takes MediaPipe's error on a
render of the same activity from a view within 40 deg (30 % a Gaussian error of MediaPipe's per-joint bias and
scatter), plus MediaPipe's own 2D of the renders (each frame 10 x); ``lifter_joints18_exact_2d`` that ensemble fed
the renders' exact 2D (the 33 landmarks have no exact 2D); (3) all evaluated on 8-frame clips (30 frames/s) from
held-out views (camera azimuths 45, 135, 225, 315 deg about a worker facing +x; training views keep 25 deg away),
MediaPipe tracking as in ``sitepose ergo video``; the shipped file is evaluated too. (4) ``bent_passes``: the held-
out clips rendered again and MediaPipe run afresh by today's backend, without and with its bent passes
(``MediaPipeBackend(bent_passes=True)``: mirrored and turned crops of a deeply bent worker, the answer that best
explains the segmentation mask kept), each lifted by the shipped lifter, with MediaPipe's world landmarks and the 2D
error of knees and ankles (``--bent-passes-only`` runs this part alone).

Renders and MediaPipe's outputs are cached per clip under ``~/.cache/sitepose-lifter`` (``SITEPOSE_LIFTER_CACHE``):
from scratch the renders take about 620 s on one core, a rerun a few seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from sitepose.core.skeleton import JOINTS
from sitepose.ergonomics.backends.lifted import LiftedBackend
from sitepose.ergonomics.backends.torch import BUILTIN_LIFTER, INPUTS_JOINTS, LifterEnsemble, lift
from sitepose.ergonomics.joint_angles import measure_angles
from sitepose.ergonomics.metrics import mpjpe_mm, pa_mpjpe_mm
from sitepose.studies.lifter_training import (
    FOCAL_PX,
    HEIGHT_PX,
    TEST_AZ_DEG,
    WIDTH_PX,
    K,
    draw_poses,
    frames_of,
    render_lifters,
    spread_px,
    test_clips,
    train_clips,
    upright_clips,
)
from sitepose.synthetic.workers import ACTIVITIES

OUT = Path(__file__).parent / "results" / "ergonomics_lifter3d.json"
ROOT = JOINTS.index("pelvis")
STEPS = 24000       # one network, 64 views: 12,000 steps 90.7 mm, 24,000 88.2 (lab note 2026-12-25-landmarks-lifter)
STEPS_JOINTS18 = 6000   # the earlier recipe's, with 30,000 poses (12,000 steps: 105 mm against 101)
N_SYNTH = 30000
VIEWS = 64          # views per activity (the earlier recipe, one network: 16 views 104 mm, 64: 101)
SEEDS = (0, 1, 2)   # training seeds of the ensemble
SMOOTH_FRAMES = 5
HARD = ("drilling_bent_over", "tying_rebar")


def bent_passes(test_c: list[dict], seed: int = 2) -> dict:
    """The held-out clips (as :func:`test_clips` draws them: same seeds) rendered again, MediaPipe run afresh without
    and with ``bent_passes``, each lifted by the shipped lifter: MPJPE of the lifter and of MediaPipe's world
    landmarks, the knees' and ankles' 2D error, frames found, and the tracking loop's ms a frame after the first."""
    from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend
    from sitepose.studies.lifter_training import camera, project
    from sitepose.synthetic.workers import activity_motion, pose_skeleton, render_worker_frames

    rng = np.random.default_rng(seed)
    legs = [JOINTS.index(n) for n in ("r_knee", "r_ankle", "l_knee", "l_ankle")]
    rows: dict[bool, dict[str, list]] = {on: {k: [] for k in ("kp", "lm", "world", "truth", "name", "leg")}
                                         for on in (False, True)}
    secs = {False: 0.0, True: 0.0}
    for c in test_c:
        clip_seed = int(rng.integers(2**31))
        m = activity_motion(c["name"], 8, fps=30.0, rng=clip_seed, jitter_deg=3.0)
        m.params["yaw_deg"][:] = 0.0
        j = pose_skeleton(m.params)
        eye, target = camera(c["az_deg"], 4.5, 1.3)
        kp, cam = project(j, eye, target)
        assert np.allclose(kp, c["kp_px"]), "the clip's draw differs from test_clips'"
        imgs = render_worker_frames(j, eye_m=eye, target_m=target, width_px=WIDTH_PX, height_px=HEIGHT_PX,
                                    focal_px=FOCAL_PX)
        for on in (False, True):
            backend, r = MediaPipeBackend(max_people=1, bent_passes=on), rows[on]
            try:
                for i, img in enumerate(imgs):
                    t = time.perf_counter()
                    people = backend(img)
                    secs[on] += (time.perf_counter() - t) if i else 0.0
                    if people and np.isfinite(people[0].keypoints_pred_px).all():
                        p = people[0]
                        w = np.asarray(p.joints_m, float)      # level world back to camera axes
                        r["kp"].append(p.keypoints_pred_px)
                        r["lm"].append(p.landmarks_px)
                        r["world"].append(np.stack([-w[:, 1], -w[:, 2], w[:, 0]], -1))
                        r["truth"].append(cam[i] - cam[i, ROOT])
                        r["name"].append(c["name"])
                        r["leg"].append(float(np.linalg.norm(p.keypoints_pred_px[legs] - kp[i, legs], -1).mean()))
            finally:
                backend.close()
    shipped = LiftedBackend(backend=None, focal_px=FOCAL_PX)
    out = {}
    for on, r in rows.items():
        a = {k: np.array(v) for k, v in r.items()}
        lifted = mpjpe_mm(shipped.lift_camera(a["kp"], (HEIGHT_PX, WIDTH_PX), a["lm"]), a["truth"])
        world = mpjpe_mm(np.where(np.isfinite(a["world"]), a["world"], 0.0), a["truth"])
        hard = np.isin(a["name"], HARD)
        out["with_bent_passes" if on else "plain"] = {
            "found": len(lifted), "lifter_shipped_mpjpe_mm": float(lifted.mean()),
            "lifter_shipped_bent_over_two_mm": float(lifted[hard].mean()),
            "lifter_shipped_other_twelve_mm": float(lifted[~hard].mean()),
            "mediapipe_world_mpjpe_mm": float(world.mean()),
            "mediapipe_world_bent_over_two_mm": float(world[hard].mean()),
            "mediapipe_world_other_twelve_mm": float(world[~hard].mean()),
            "knee_ankle_2d_err_px_bent_over_two": float(a["leg"][hard].mean()),
            "knee_ankle_2d_err_px_other_twelve": float(a["leg"][~hard].mean()),
            "ms_per_frame_after_first": 1000.0 * secs[on] / (7 * len(test_c)),
            "per_activity_lifter_shipped_mpjpe_mm": {n: float(lifted[a["name"] == n].mean())
                                                     for n in sorted(ACTIVITIES)}}
    shipped.close()
    out["note"] = ("today's backend on the held-out clips rendered again (the cached MediaPipe outputs above may be "
                   "from an earlier backend); found: frames with all 18 joints; world landmarks' unseen joints "
                   "count at the root")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=OUT, help="the JSON written (default %(default)s)")
    ap.add_argument("--bent-passes-only", action="store_true", help="only (4), the bent passes, into --out")
    args = ap.parse_args()
    if args.bent_passes_only:
        res = bent_passes(test_clips())
        args.out.write_text(json.dumps({"bent_passes": res}, indent=1) + "\n")
        print(json.dumps({k: {m: v for m, v in d.items() if not isinstance(v, dict)} if isinstance(d, dict) else d
                          for k, d in res.items()}, indent=1))
        return
    t0 = time.perf_counter()
    # (1) renders from training views and MediaPipe on them; the held-out clips (cached after the first run)
    fourteen = train_clips(VIEWS)
    real14, real = frames_of(fourteen), frames_of(fourteen + upright_clips(VIEWS))
    test_c = test_clips()
    test = frames_of(test_c)
    t_render = time.perf_counter() - t0
    print(f"{len(real['cam_m'])} frames of MediaPipe's 2D on training views, {len(test['cam_m'])} held-out frames, "
          f"{t_render:.0f} s")
    res2d = (real14["mp_kp18_px"] - real14["kp_px"]) / spread_px(real14["kp_px"])[:, None, None]
    print("2D error per joint (spread units)", np.round(np.linalg.norm(res2d.std(0), axis=1), 3))
    # (2) the recipe's lifters (one per seed, their mean the shipped ensemble), and the earlier recipe's
    t = time.perf_counter()
    members, recipe = render_lifters(VIEWS, SEEDS, STEPS, real=real)
    train_s = (time.perf_counter() - t) / len(SEEDS)
    models = {"lifter": LifterEnsemble(members), **{f"lifter_seed_{s}": m for s, m in zip(SEEDS, members, strict=True)}}
    old, _ = render_lifters(VIEWS, SEEDS, STEPS_JOINTS18, N_SYNTH, real=real14, poses=draw_poses(N_SYNTH),
                            inputs=INPUTS_JOINTS)
    models["lifter_joints18"] = LifterEnsemble(old)
    # (3) held-out views; the shipped file through the backend `sitepose ergo video` uses
    truth_c = test["cam_m"] - test["cam_m"][:, ROOT:ROOT + 1]
    mp_w = test["mp_joints_m"]                      # level world (x away, y left, z up) back to camera axes
    preds = {"mediapipe": np.stack([-mp_w[..., 1], -mp_w[..., 2], mp_w[..., 0]], -1)}
    k = np.broadcast_to(K, (len(truth_c), 3, 3))
    preds.update({key: lift(model, test["mp_kp18_px"], k, test["mp_lm_px"]) for key, model in models.items()})
    preds["lifter_joints18_exact_2d"] = lift(models["lifter_joints18"], test["kp_px"], k)
    if BUILTIN_LIFTER.is_file():
        shipped = LiftedBackend(backend=None, focal_px=FOCAL_PX)
        preds["lifter_shipped"] = shipped.lift_camera(test["mp_kp18_px"], (HEIGHT_PX, WIDTH_PX), test["mp_lm_px"])
        shipped.close()
    out = {"views_test_azimuth_deg": TEST_AZ_DEG, "test_clips": len(test_c), "frames": len(test_c) * 8,
           "found": len(truth_c), "train_s_per_lifter": train_s, "render_and_mediapipe_s": t_render,
           "recipe": recipe, "mp_2d_error_spread_units": np.linalg.norm(res2d.std(0), axis=1).round(4).tolist()}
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
    if "lifter_shipped" in preds:
        out["shipped_equals_benchmark_lifter"] = bool(np.allclose(preds["lifter_shipped"], preds["lifter"],
                                                                  atol=1e-5))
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
                   "(first_frames: frame 0 of each clip only); MediaPipe's world landmarks (hip-centred, metres) "
                   "mapped to the 18 joints; lifters from MediaPipe's 2D of all 18 joints and its 33 landmarks, focal "
                   "length known (550 px); lifter: the mean of the seeds' lifters (the shipped recipe); unseen "
                   "joints (MediaPipe visibility < 0.5) count at the root in MediaPipe's MPJPE and are NaN for angles; "
                   "lifter_joints18: the earlier recipe (18 joints, synthetic poses); lifter_joints18_exact_2d: it "
                   "fed the renders' exact 2D; bent_over_two: " + ", ".join(HARD))
    out["bent_passes"] = bent_passes(test_c)
    out["seconds"] = time.perf_counter() - t0
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    shown = ("mediapipe", "lifter", "lifter_seed_0", "lifter_seed_1", "lifter_seed_2", "lifter_joints18",
             "lifter_joints18_exact_2d", "lifter_shipped", "shipped_equals_benchmark_lifter", "bars",
             "found")
    print(json.dumps({k: (v if not isinstance(v, dict) or k == "bars" else
                          {m: v[m] for m in ("mpjpe_mm", "pa_mpjpe_mm", "upper_arm_mean_abs_err_deg")})
                      for k, v in out.items() if k in shown}, indent=1), f"{out['seconds']:.0f} s")


if __name__ == "__main__":
    main()
