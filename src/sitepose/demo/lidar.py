"""Demo section of the LiDAR stage: a simulated two-machine workspace, processed, drawn and checked against truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sitepose.io.report import Section, save_figure, table_html
from sitepose.lidar.workspace import process_update
from sitepose.viz.lidar import snapshot_figure


def demo_section(out_dir: Path, rng: np.random.Generator) -> Section:
    from sitepose.lidar.classify import load_classifier
    from sitepose.studies.lidar_scene import random_scene, simulate_update

    load_classifier()        # fitted once per process; kept out of the update's timing
    scene = random_scene(rng, n_excavators=2)
    upd = simulate_update(scene, rng=rng, n_slices=4)
    res = process_update(upd.points_m, with_segments=True)
    save_figure(snapshot_figure(upd.points_m, res, truth=upd.truth), out_dir / "lidar_snapshot.png")
    rows, errs = [], []
    for tr in upd.truth["excavators"]:
        if not res.excavators:
            break
        k = int(np.argmin([np.linalg.norm(e.base_m[:2] - tr["base_m"][:2]) for _, e in res.excavators]))
        e = res.excavators[k][1]
        td = min((d for d in upd.truth["distances"] if d["excavator"] == tr["id"]), key=lambda d: d["d1_m"])
        eds = [d for d in res.distances if d["excavator"] == k and d["d1_m"] is not None]
        ed = min(eds, key=lambda d: d["d1_m"]) if eds else {"d1_m": np.nan, "d2_m": np.nan, "d3_m": np.nan}
        ee_err = float(np.linalg.norm(e.end_effector_m - tr["end_effector_m"]))
        errs.append(ee_err)
        rows.append({"machine": k + 1, "tool (est/true)": f"{e.tool}/{tr['tool']}",
                     "end effector error (m)": f"{ee_err:.3f}",
                     "d1 est/true (m)": f"{ed['d1_m']:.3f} / {td['d1_m']:.3f}",
                     "d2 est/true (m)": f"{ed['d2_m']:.3f} / {td['d2_m']:.3f}",
                     "d3 est/true (m)": f"{ed['d3_m']:.3f} / {td['d3_m']:.3f}",
                     "boom est/true (deg)": f"{e.boom_deg:.1f} / {tr['boom_deg']:.1f}"})
    ms = {k: round(v * 1000, 1) for k, v in res.timing_s.items()}
    body = (f"<p>One simulated update of a sideways VLP-16 (2.4 s, {len(upd.points_m):,} points) seeing two "
            "compact excavators (bucket and gripper), target assets, debris and a slope. Segmentation, "
            "classification and the kinematic fit of each machine; crosses mark the true end effectors.</p>"
            f'<img src="lidar_snapshot.png">{table_html(rows)}<p>Time per step of the update, this run:</p>'
            + table_html([{"step": k.replace("_", " "), "time (ms)": f"{v:.1f}"} for k, v in ms.items()]))
    ok = len(res.excavators) == len(upd.truth["excavators"]) and bool(errs) and max(errs) < 0.5
    return Section("LiDAR workspace", body, {"machines_found": len(res.excavators),
                                             "end_effector_error_m_max": max(errs) if errs else None,
                                             "update_ms": ms.get("total")}, ok)
