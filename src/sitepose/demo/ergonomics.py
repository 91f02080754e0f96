"""Demo stage: the fourteen synthetic construction activities scored from noisy joints against exact truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sitepose.ergonomics.joint_angles import ErgoContext
from sitepose.ergonomics.metrics import mpjpe_mm
from sitepose.ergonomics.reba import REBA_RISK, reba_risk
from sitepose.ergonomics.report import REBA_COLORS
from sitepose.ergonomics.scoring import score_angles, score_joints
from sitepose.io.report import Section, save_figure, table_html
from sitepose.studies.ergonomics_truth import truth_angles
from sitepose.synthetic.workers import ACTIVITIES, activity_motion

NOISE_M = 0.020


def evaluate_activities(rng, frames: int = 90, noise_m: float = NOISE_M) -> list[dict]:
    """Per activity: truth and measured REBA/RULA under joint noise, angle errors and band shares."""
    rng = np.random.default_rng(rng)
    rows = []
    for name in ACTIVITIES:
        m = activity_motion(name, frames, rng=rng)
        ctx = ErgoContext(**m.context)
        noisy = m.joints_m + rng.normal(0.0, noise_m, m.joints_m.shape)
        meas = score_joints(noisy, ctx)
        truth = score_angles(truth_angles(m.params, m.joints_m), ctx)
        rt, rm = truth.worse("reba")[0], meas.worse("reba")[0]
        ut, um = truth.worse("rula")[0], meas.worse("rula")[0]
        trunk = np.abs(meas.angles["trunk_flexion_deg"] - truth.angles["trunk_flexion_deg"]).mean()
        arm = np.abs(meas.angles["r_upper_arm_flexion_deg"] - truth.angles["r_upper_arm_flexion_deg"]).mean()
        level = reba_risk(rm)[0]
        rows.append({"activity": name.replace("_", " "), "REBA truth": float(rt.mean()),
                     "REBA measured": float(rm.mean()),
                     "REBA |diff|": float(np.abs(rm - rt).mean()), "RULA truth": float(ut.mean()),
                     "RULA measured": float(um.mean()), "RULA |diff|": float(np.abs(um - ut).mean()),
                     "trunk error (deg)": float(trunk), "upper arm error (deg)": float(arm),
                     "MPJPE (mm)": float(mpjpe_mm(noisy, m.joints_m).mean()),
                     "_bands": np.bincount(level, minlength=5) / len(level)})
    return rows


def demo_section(out_dir: Path, rng: np.random.Generator) -> Section:
    """Score the 14 activities from joints with 20 mm noise; a stacked plot of time per REBA band and a table."""
    import matplotlib.pyplot as plt

    rows = evaluate_activities(rng)
    fig, ax = plt.subplots(figsize=(9, 4))
    left = np.zeros(len(rows))
    for level, (lo, hi, _, name) in enumerate(REBA_RISK):
        share = np.array([r["_bands"][level] for r in rows]) * 100
        ax.barh([r["activity"] for r in rows], share, left=left, color=REBA_COLORS[level], label=f"{name} {lo}-{hi}")
        left += share
    ax.set_xlabel("share of frames (%) in each REBA risk band, measured from joints with 20 mm noise")
    ax.legend(ncol=5, fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0))
    ax.invert_yaxis()
    save_figure(fig, Path(out_dir) / "ergo_demo_bands.png")
    table = [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]
    reba_diff = float(np.mean([r["REBA |diff|"] for r in rows]))
    rula_diff = float(np.mean([r["RULA |diff|"] for r in rows]))
    body = ("<p>Fourteen construction activities as synthetic skeleton motions with exact angles; joints perturbed by "
            "20 mm Gaussian noise, then angles measured on body planes and scored (both sides, the worse kept). "
            "Task context (load, coupling, activity) is given per activity, as a user would. "
            f"Mean |REBA difference| {reba_diff:.2f}, |RULA difference| {rula_diff:.2f} "
            "(the CP3D study reports about 0.7-2.4 and 0-0.7 from video).</p>"
            '<img src="ergo_demo_bands.png">'
            + table_html(table, {k: "{:.2f}" for k in table[0] if k != "activity"} | {"MPJPE (mm)": "{:.0f}"}))
    return Section("Worker ergonomics", body,
                   {"reba_abs_diff": round(reba_diff, 3), "rula_abs_diff": round(rula_diff, 3),
                    "activities": len(rows)})
