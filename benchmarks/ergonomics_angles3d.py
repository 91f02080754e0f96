"""Per body part: the angle errors of 3D from video on rendered workers from held-out views, as the study's per-part
angle tables report them. The shipped lifter (``ergo video --lifter shipped``) against MediaPipe's world landmarks
(the default), on the held-out clips of ``benchmarks/ergonomics_lifter3d.py`` (14 activities, camera azimuths 45,
135, 225 and 315 deg, 8 frames each; read from its cache, rendered and run through MediaPipe when missing, about
620 s). Mean and median absolute error per angle over every frame where the angle is measured (MediaPipe's unseen
joints give no angle), both sides pooled, and per activity for the lifter. Writes
benchmarks/results/ergonomics_angles3d.json and a bar chart beside it (.png). Run with OMP_NUM_THREADS=1.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from _cli import bench_args
from sitepose.core.skeleton import JOINTS
from sitepose.io.results import write_bytes_atomic, write_text_atomic

OUT = Path(__file__).parent / "results" / "ergonomics_angles3d.json"
ROOT = JOINTS.index("pelvis")
# (part, the angles that measure it: left and right pooled)
PARTS = (("trunk flexion", ("trunk_flexion_deg",)), ("trunk side bend", ("trunk_side_bend_deg",)),
         ("trunk twist", ("trunk_twist_deg",)), ("neck flexion", ("neck_flexion_deg",)),
         ("upper arm flexion", ("l_upper_arm_flexion_deg", "r_upper_arm_flexion_deg")),
         ("upper arm abduction", ("l_upper_arm_abduction_deg", "r_upper_arm_abduction_deg")),
         ("lower arm flexion", ("l_lower_arm_flexion_deg", "r_lower_arm_flexion_deg")),
         ("wrist flexion", ("l_wrist_flexion_deg", "r_wrist_flexion_deg")),
         ("knee flexion", ("l_knee_flexion_deg", "r_knee_flexion_deg")))


def part_errors(pred_c: np.ndarray, truth_c: np.ndarray, rot: np.ndarray) -> dict[str, np.ndarray]:
    """Absolute error (deg) per part, one entry per frame and side where the predicted angle is measured; both
    skeletons turned into the world frame by ``rot`` (camera to world, per frame) first."""
    from sitepose.ergonomics.joint_angles import measure_angles

    out: dict[str, list] = {p: [] for p, _ in PARTS}
    for p, t, r in zip(pred_c, truth_c, rot, strict=True):
        a_p, a_t = measure_angles((r @ p.T).T), measure_angles((r @ t.T).T)
        for part, keys in PARTS:
            out[part] += [abs(float(a_p[k] - a_t[k])) for k in keys if np.isfinite(a_p[k]) and np.isfinite(a_t[k])]
    return {k: np.asarray(v) for k, v in out.items()}


def summary(err: dict[str, np.ndarray]) -> dict:
    return {p: {"mean_deg": float(e.mean()) if len(e) else None, "median_deg": float(np.median(e)) if len(e) else None,
                "n": len(e)} for p, e in err.items()}


def chart(res: dict) -> bytes:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parts = [p for p, _ in PARTS]
    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=110)
    x = np.arange(len(parts))
    for i, (key, label) in enumerate((("lifter_shipped", "shipped lifter"), ("mediapipe", "MediaPipe world"))):
        vals = [res[key]["parts"][p]["mean_deg"] or 0.0 for p in parts]
        ax.bar(x + (i - 0.5) * 0.38, vals, 0.38, label=label)
    ax.set_xticks(x, parts, rotation=30, ha="right")
    ax.set_ylabel("mean abs. error (deg)")
    ax.set_title("Angle error per body part, rendered workers, held-out views")
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def main(out: Path) -> None:
    from sitepose.ergonomics.backends.lifted import LiftedBackend
    from sitepose.studies.lifter_training import FOCAL_PX, HEIGHT_PX, WIDTH_PX, frames_of, test_clips
    from sitepose.synthetic.workers import ACTIVITIES

    t0 = time.perf_counter()
    test = frames_of(test_clips())
    truth_c = test["cam_m"] - test["cam_m"][:, ROOT:ROOT + 1]
    mp_w = test["mp_joints_m"]                      # level world (x away, y left, z up) back to camera axes
    preds = {"mediapipe": np.stack([-mp_w[..., 1], -mp_w[..., 2], mp_w[..., 0]], -1)}
    shipped = LiftedBackend(backend=None, focal_px=FOCAL_PX)
    preds["lifter_shipped"] = shipped.lift_camera(test["mp_kp18_px"], (HEIGHT_PX, WIDTH_PX), test["mp_lm_px"])
    shipped.close()
    res: dict = {"frames": len(truth_c)}
    for key, pc in preds.items():
        res[key] = {"parts": summary(part_errors(pc, truth_c, test["R"]))}
    lifter = preds["lifter_shipped"]
    res["lifter_shipped"]["per_activity"] = {
        a: {p: v["mean_deg"] for p, v in summary(part_errors(lifter[sel], truth_c[sel], test["R"][sel])).items()}
        for a in sorted(ACTIVITIES) for sel in [test["name"] == a]}
    res["note"] = ("absolute angle errors against the renders' exact joints, both skeletons root-relative in camera "
                   "axes turned into the level world frame; left and right pooled; MediaPipe's unseen joints "
                   "(visibility < 0.5) give no angle; the held-out clips of benchmarks/ergonomics_lifter3d.py")
    res["seconds"] = time.perf_counter() - t0
    res["machine"] = f"{os.cpu_count()} CPUs, shared with other jobs while measured"
    write_text_atomic(out, json.dumps(res, indent=1) + "\n")
    write_bytes_atomic(out.with_suffix(".png"), chart(res))
    for key in preds:
        print(key, {p: round(v["mean_deg"], 1) for p, v in res[key]["parts"].items() if v["mean_deg"] is not None})
    print(f"{res['seconds']:.0f} s -> {out}")


if __name__ == "__main__":
    main(bench_args(__doc__, OUT).out)
