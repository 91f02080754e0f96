"""Worker-ergonomics benchmark: scoring throughput, angle accuracy under noise, video frames/s, MediaPipe accuracy
on rendered workers, and the PyTorch lifter. Writes benchmarks/results/ergonomics.json. Run with OMP_NUM_THREADS=1.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from _cli import bench_args
from sitepose.ergonomics import RebaInputs, RulaInputs, reba_arrays, rula_arrays, score_reba, score_rula
from sitepose.ergonomics.joint_angles import ErgoContext, measure_angles
from sitepose.ergonomics.metrics import mpjpe_mm, pa_mpjpe_mm
from sitepose.ergonomics.scoring import score_angles, score_joints
from sitepose.studies.ergonomics_truth import truth_angles
from sitepose.synthetic.workers import ACTIVITIES, PARAMS, activity_motion, pose_skeleton

OUT = Path(__file__).parent / "results" / "ergonomics.json"
ANGLES = ("trunk_flexion_deg", "neck_flexion_deg", "r_upper_arm_flexion_deg", "r_lower_arm_flexion_deg",
          "r_wrist_flexion_deg", "r_knee_flexion_deg", "trunk_twist_deg", "r_upper_arm_abduction_deg")


def best(fn, repeat=3):
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts)


def random_inputs(n, rng):
    reba = {"trunk_flexion_deg": rng.uniform(-40, 100, n), "neck_flexion_deg": rng.uniform(-40, 60, n),
            "knee_flexion_deg": rng.uniform(0, 120, n), "upper_arm_flexion_deg": rng.uniform(-60, 180, n),
            "lower_arm_flexion_deg": rng.uniform(0, 150, n), "wrist_flexion_deg": rng.uniform(-40, 40, n),
            "load_kg": rng.uniform(0, 20, n), "coupling": rng.integers(0, 4, n), "trunk_twisted": rng.random(n) < .3,
            "legs_bilateral": rng.random(n) < .7, "shoulder_raised": rng.random(n) < .2}
    rula = {k: reba[k] for k in ("trunk_flexion_deg", "neck_flexion_deg", "upper_arm_flexion_deg",
                                 "lower_arm_flexion_deg", "wrist_flexion_deg", "trunk_twisted", "shoulder_raised")}
    rula["wrist_twist"] = rng.integers(1, 3, n)
    return reba, rula


def bench_scoring(rng):
    n = 1_000_000
    reba, rula = random_inputs(n, rng)
    t = best(lambda: (reba_arrays(reba), rula_arrays(rula)))
    m = 2000
    rs = [RebaInputs(**{k: v[i].item() for k, v in reba.items()}) for i in range(m)]
    us = [RulaInputs(**{k: v[i].item() for k, v in rula.items()}) for i in range(m)]
    ts = best(lambda: [(score_reba(a), score_rula(b)) for a, b in zip(rs, us, strict=True)], 1)
    # from joints: both sides, both methods, angles measured
    nj = 200_000
    joints = activity_motion("shoveling", nj, rng=0).joints_m
    tj = best(lambda: score_joints(joints), 2)
    tjs = best(lambda: [score_joints(joints[i][None]) for i in range(500)], 1)
    return {"angles_poses_per_s": n / t, "angles_scalar_poses_per_s": m / ts, "angles_speedup": (n / t) / (m / ts),
            "joints_poses_per_s": nj / tj, "joints_one_by_one_poses_per_s": 500 / tjs,
            "joints_speedup": (nj / tj) / (500 / tjs), "note": "angles: REBA+RULA of one side per pose; joints: "
            "angles measured and REBA+RULA of both sides per pose"}


def bench_angles(rng):
    out = {}
    n = 5000
    p = {k: rng.uniform(-30, 30, n) for k in PARAMS}
    p["trunk_flexion_deg"] = rng.uniform(-30, 100, n)
    p["yaw_deg"] = rng.uniform(-180, 180, n)
    for s in "lr":
        p[f"{s}_upper_arm_flexion_deg"] = rng.uniform(-50, 175, n)
        p[f"{s}_upper_arm_abduction_deg"] = rng.uniform(-20, 70, n)
        p[f"{s}_lower_arm_flexion_deg"] = rng.uniform(0, 150, n)
        p[f"{s}_wrist_flexion_deg"] = rng.uniform(0, 60, n)
        p[f"{s}_knee_flexion_deg"] = rng.uniform(0, 140, n)
    j = pose_skeleton(p)
    truth = truth_angles(p, j)
    for noise_mm in (0.0, 10.0, 20.0):
        meas = measure_angles(j + rng.normal(0, noise_mm / 1000, j.shape))
        out[f"noise_{noise_mm:g}mm"] = {k: {"mean_abs_err_deg": float(np.mean(np.abs(meas[k] - truth[k]))),
                                            "max_abs_err_deg": float(np.max(np.abs(meas[k] - truth[k])))}
                                        for k in ANGLES}
    # scores on the 14 activities under 20 mm noise
    diffs = {}
    for name in ACTIVITIES:
        m = activity_motion(name, 120, rng=rng)
        ctx = ErgoContext(**m.context)
        t = score_angles(truth_angles(m.params, m.joints_m), ctx)
        s = score_joints(m.joints_m + rng.normal(0, 0.02, m.joints_m.shape), ctx)
        diffs[name] = {meth: float(np.mean(np.abs(s.worse(meth)[0] - t.worse(meth)[0]))) for meth in ("reba", "rula")}
    out["score_abs_diff_20mm"] = diffs
    return out


def run_clip(frames, context, folder: Path, bent_passes: bool = True) -> tuple[dict, float]:
    """Write ``frames`` as a 15 fps MP4 in ``folder`` and run ``ergo video``'s analysis on it into folder/out:
    (its summary, the seconds it took end to end)."""
    import cv2

    from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend
    from sitepose.ergonomics.video import analyse_frames
    from sitepose.io.video import open_source

    path = folder / "v.mp4"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 15, (640, 480))
    for f in frames:
        vw.write(f)
    vw.release()
    backend = MediaPipeBackend(bent_passes=bent_passes)
    t = time.perf_counter()
    s = analyse_frames(open_source(str(path)), 15.0, folder / "out", backend, context)
    seconds = time.perf_counter() - t
    backend.close()
    return s, seconds


def bench_video():
    from sitepose.synthetic.workers import render_worker_frames

    out = {"activities": {}}
    fps_runs, loop_runs, mp_only = [], [], []
    for name in ("installing_windows", "lifting_both_hands", "pushing"):
        m = activity_motion(name, 40, rng=0)
        m.params["yaw_deg"][:] = 160.0
        j = pose_skeleton(m.params)
        frames = render_worker_frames(j)
        with tempfile.TemporaryDirectory() as d:
            s, seconds = run_clip(frames, ErgoContext(**m.context), Path(d))
            fps_runs.append(s["frames"] / seconds)
            loop_runs.append(s["loop_fps"])
            recs = [json.loads(x) for x in (Path(d) / "out" / "poses.jsonl").read_text().splitlines()]
        import mediapipe as mp

        pose = mp.solutions.pose.Pose(static_image_mode=False, model_complexity=1)
        t = time.perf_counter()
        for f in frames:
            pose.process(f[..., ::-1].copy())
        mp_only.append(len(frames) / (time.perf_counter() - t))
        pose.close()
        recs = [r for r in recs if r.get("reba")]
        idx = [r["frame"] for r in recs]
        pred = np.array([r["xyz_m"] for r in recs])
        truth = truth_angles({k: v[idx] for k, v in m.params.items()}, j[idx])
        meas = measure_angles(pred)
        ctx = ErgoContext(**m.context)
        ts, ps = score_angles(truth, ctx), score_joints(pred, ctx)
        out["activities"][name] = {
            "frames": len(frames), "detected": len(recs),
            "pa_mpjpe_mm": float(pa_mpjpe_mm(pred, j[idx]).mean()),
            "mpjpe_root_mm_unaligned_heading": float(mpjpe_mm(pred, j[idx]).mean()),
            "angle_mean_abs_err_deg": {k: float(np.mean(np.abs(meas[k] - truth[k]))) for k in ANGLES[:6]},
            "reba_abs_diff": float(np.mean(np.abs(ps.worse("reba")[0] - ts.worse("reba")[0]))),
            "rula_abs_diff": float(np.mean(np.abs(ps.worse("rula")[0] - ts.worse("rula")[0])))}
    # A 20 s clip (300 frames at 15 fps), end to end: the report's one-off cost (about 1 s) spread as over a
    # phone video, not over the 2.7 s clips above.
    m = activity_motion("pushing", 300, rng=1)
    m.params["yaw_deg"][:] = 160.0
    frames = render_worker_frames(pose_skeleton(m.params))
    with tempfile.TemporaryDirectory() as d:
        s, seconds = run_clip(frames, ErgoContext(**m.context), Path(d))
        out["clip_20s"] = {"frames": s["frames"], "end_to_end_fps": s["frames"] / seconds, "loop_fps": s["loop_fps"]}
    # A deeply bent worker (every frame past the bent passes' 45 deg trigger: four BlazePose runs a frame), with and
    # without the passes, alternated over two rounds
    m = activity_motion("drilling_bent_over", 40, rng=0)
    m.params["yaw_deg"][:] = 135.0
    frames = render_worker_frames(pose_skeleton(m.params))
    bent: dict[bool, list] = {True: [], False: []}
    for _ in range(2):
        for on in (True, False):
            with tempfile.TemporaryDirectory() as d:
                s, seconds = run_clip(frames, ErgoContext(**m.context), Path(d), bent_passes=on)
                bent[on].append(s["frames"] / seconds)
    out["bent_over_clip"] = {"frames": len(frames), "end_to_end_fps_bent_passes": float(np.mean(bent[True])),
                             "end_to_end_fps_no_bent_passes": float(np.mean(bent[False]))}
    # The same worker for 20 s (300 frames), the one-off discovery and report spread as over a phone video
    m = activity_motion("drilling_bent_over", 300, rng=1)
    m.params["yaw_deg"][:] = 135.0
    frames = render_worker_frames(pose_skeleton(m.params))
    long: dict = {}
    for on in (True, False):
        with tempfile.TemporaryDirectory() as d:
            s, seconds = run_clip(frames, ErgoContext(**m.context), Path(d), bent_passes=on)
            long[on] = (s["frames"] / seconds, s["loop_fps"])
    out["bent_over_clip_20s"] = {"frames": len(frames), "end_to_end_fps_bent_passes": long[True][0],
                                 "loop_fps_bent_passes": long[True][1], "end_to_end_fps_no_bent_passes": long[False][0]}
    out["pipeline_fps"] = float(np.mean(fps_runs))
    out["pipeline_loop_fps"] = float(np.mean(loop_runs))
    out["mediapipe_only_fps"] = float(np.mean(mp_only))
    out["note"] = ("640x480 rendered capsule humanoid (pyrender), one person; pipeline = decode + HOG every 15 "
                   "frames + MediaPipe on the crop + angles + REBA/RULA + JSONL + overlay video + report "
                   "(pipeline_fps); "
                   "pipeline_loop_fps leaves out the one-off report (plots, CSV, HTML) at the end; clip_20s: one "
                   "300-frame clip end to end, report included; bent_over_clip: drilling bent over, 40 frames, "
                   "with and without the bent passes (ergo video --no-bent-passes), two alternated runs each; "
                   "bent_over_clip_20s: the same worker for 300 frames, one run each")
    return out


def bench_lifter():
    import torch

    from sitepose.ergonomics.backends.torch import LifterConfig, evaluate_lifter, train_lifter
    from sitepose.ergonomics.mocap import load_coco3d
    from sitepose.studies.ergonomics_truth import synthetic_coco3d

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as d:
        for name, n, seed in (("train", 3000, 0), ("test", 600, 1)):
            (Path(d) / f"{name}.json").write_text(json.dumps(synthetic_coco3d(n, rng=seed)))
        tr, te = load_coco3d(Path(d) / "train.json"), load_coco3d(Path(d) / "test.json")
    t = time.perf_counter()
    model, hist = train_lifter(tr, LifterConfig(), steps=1500, rng=0)
    ev = evaluate_lifter(model, te)
    return {**ev, "train_s": time.perf_counter() - t, "loss_first_mm": hist[0] * 1000, "loss_last_mm": hist[-1] * 1000,
            "note": "2D-to-3D lifting MLP, 3000 synthetic poses, exact 2D input (no detector noise)"}


def main() -> None:
    rng = np.random.default_rng(0)
    res = {}
    t0 = time.perf_counter()
    load0 = round(os.getloadavg()[0], 2)
    res["scoring"] = bench_scoring(rng)
    print("scoring", json.dumps(res["scoring"], indent=1))
    res["angles"] = bench_angles(rng)
    print("angles 20 mm", json.dumps(res["angles"]["noise_20mm"], indent=1))
    res["video"] = bench_video()
    print("video", json.dumps(res["video"], indent=1))
    res["lifter"] = bench_lifter()
    print("lifter", json.dumps(res["lifter"], indent=1))
    res["bars"] = {"angles_1M_poses_per_s": res["scoring"]["angles_poses_per_s"] >= 1e6,
                   "joints_100k_poses_per_s": res["scoring"]["joints_poses_per_s"] >= 1e5,
                   "video_10_fps": res["video"]["pipeline_fps"] >= 10.0,
                   "video_20s_clip_end_to_end_10_fps": res["video"]["clip_20s"]["end_to_end_fps"] >= 10.0,
                   "video_bent_over_clip_10_fps": res["video"]["bent_over_clip"]["end_to_end_fps_bent_passes"] >= 10.0,
                   "video_bent_over_20s_clip_10_fps":
                       res["video"]["bent_over_clip_20s"]["end_to_end_fps_bent_passes"] >= 10.0,
                   "video_loop_10_fps": res["video"]["pipeline_loop_fps"] >= 10.0,
                   "angles_within_1deg_no_noise": all(v["max_abs_err_deg"] < 1.0
                                                      for v in res["angles"]["noise_0mm"].values())}
    res["seconds"] = time.perf_counter() - t0
    res["machine"] = {"cpus": os.cpu_count(), "load_average_1min_start": load0,
                      "load_average_1min_end": round(os.getloadavg()[0], 2)}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(res, indent=1) + "\n")
    print("bars", res["bars"], f"{res['seconds']:.0f} s -> {OUT}")


if __name__ == "__main__":
    OUT = bench_args(__doc__, OUT).out
    main()
