"""The study's Table 2 on simulated trials: d1, d2, d3 errors of line fitting, ICP and the kinematic fit.

Each trial simulates one update of a random workspace (``studies.lidar_scene``), runs the segmentation once,
and for every machine found (matched to truth by its base) computes d1 (to its nearest target), d2 and d3 with each
method. Errors are |estimate - truth| in metres, reported as mean and standard deviation.
"""

from __future__ import annotations

import numpy as np

from sitepose.lidar.baselines import icp_end_effector, line_fit_end_effector
from sitepose.lidar.machine_model import default_machine
from sitepose.lidar.objects import point_to_points
from sitepose.lidar.workspace import WorkspaceConfig, local_plane, process_update

__all__ = ["METHODS", "STUDY_TABLE2", "evaluate_trials", "table2_rows"]

METHODS = ("line_fit", "icp", "kinematic_fit")
# The study's Table 2: mean, std (m) of d1, d2, d3 errors.
STUDY_TABLE2 = {"line_fit": {"d1": (0.93, 1.06), "d2": (0.39, 0.50), "d3": (0.15, 0.07)},
                "icp": {"d1": (0.15, 0.11), "d2": (0.10, 0.07), "d3": (0.24, 0.26)},
                "study": {"d1": (0.13, 0.07), "d2": (0.09, 0.09), "d3": (0.10, 0.08)}}


def _distances(ee, target_pts, ground_pts, plane, body_d3):
    gn, go = local_plane(ground_pts, ee[:2], 2.5, plane)
    d1 = min((point_to_points(ee, t) for t in target_pts), default=np.nan)
    return {"d1": d1, "d2": float(ee @ gn - go), "d3": body_d3}


def evaluate_trials(n_trials: int = 10, rng=0, n_excavators: int = 2, progress=None) -> dict:
    """Errors per method and distance over ``n_trials`` simulated updates; also counts of machines found."""
    from sitepose.studies.lidar_scene import random_scene, simulate_update

    rng = np.random.default_rng(rng)
    geometry = default_machine()
    errors = {m: {"d1": [], "d2": [], "d3": []} for m in METHODS}
    ee_err = {m: [] for m in METHODS}
    found = expected = 0
    times = []
    for i in range(n_trials):
        scene = random_scene(rng, n_excavators=n_excavators)
        upd = simulate_update(scene, rng=rng, n_slices=4)
        res = process_update(upd.points_m, WorkspaceConfig(geometry=geometry))
        times.append(res.timing_s.get("total", np.nan))
        cl = res.clusters or {}
        expected += len(upd.truth["excavators"])
        for tr in upd.truth["excavators"]:
            if not res.excavators:
                continue
            k = int(np.argmin([np.linalg.norm(e.base_m[:2] - tr["base_m"][:2]) for _, e in res.excavators]))
            est = res.excavators[k][1]
            if np.linalg.norm(est.base_m[:2] - tr["base_m"][:2]) > 2.0:
                continue
            found += 1
            truth_d = min((d for d in upd.truth["distances"] if d["excavator"] == tr["id"]),
                          key=lambda d: d["d1_m"])
            pts, plane = cl["excavator_points"][k], cl["planes"][k]
            ours = next(d for d in res.distances if d["excavator"] == k and (d["target"] is None or d["d1_m"] ==
                        min(x["d1_m"] for x in res.distances if x["excavator"] == k and x["d1_m"] is not None)))
            estimates = {"kinematic_fit": (est.end_effector_m, {"d1": ours["d1_m"], "d2": ours["d2_m"],
                                                                 "d3": ours["d3_m"]})}
            for name, fn in (("line_fit", line_fit_end_effector), ("icp", icp_end_effector)):
                b = fn(pts, geometry, *plane)
                if not b:
                    continue
                d3 = point_to_points(b.end_effector_m, b.body_points_m)
                estimates[name] = (b.end_effector_m, _distances(b.end_effector_m, cl["target_points"],
                                                                cl["ground_points"], plane, d3))
            for name, (ee, d) in estimates.items():
                ee_err[name].append(float(np.linalg.norm(ee - tr["end_effector_m"])))
                for key in ("d1", "d2", "d3"):
                    if d[key] is not None and np.isfinite(d[key]):
                        errors[name][key].append(abs(d[key] - truth_d[f"{key}_m"]))
        if progress:
            progress(i)
    summary = {m: {k: {"mean_m": float(np.mean(v)) if v else None, "std_m": float(np.std(v)) if v else None,
                       "n": len(v)} for k, v in errors[m].items()} for m in METHODS}
    for m in METHODS:
        summary[m]["end_effector"] = {"mean_m": float(np.mean(ee_err[m])) if ee_err[m] else None,
                                      "std_m": float(np.std(ee_err[m])) if ee_err[m] else None}
    return {"trials": n_trials, "machines_expected": expected, "machines_found": found,
            "update_total_s_median": float(np.nanmedian(times)), "methods": summary, "study": STUDY_TABLE2}


def table2_rows(result: dict) -> list[dict]:
    """Rows of Table 2: ours beside the study's published numbers."""
    names = {"line_fit": ("line fitting", "line_fit"), "icp": ("ICP", "icp"),
             "kinematic_fit": ("kinematic fit (ours)", "study")}
    rows = []
    for m in METHODS:
        label, study_key = names[m]
        row = {"method": label}
        for k in ("d1", "d2", "d3"):
            s = result["methods"][m][k]
            row[f"{k}_m"] = f"{s['mean_m']:.3f} ± {s['std_m']:.3f}" if s["mean_m"] is not None else "n/a"
            mu, sd = STUDY_TABLE2[study_key][k]
            row[f"{k}_study_m"] = f"{mu:.2f} ± {sd:.2f}"
        rows.append(row)
    return rows
