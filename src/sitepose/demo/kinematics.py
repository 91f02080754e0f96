"""Demo section of the shared excavator model."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sitepose.core.kinematics import tip_error
from sitepose.io.machines import load_machine
from sitepose.io.report import Section, save_figure, table_html
from sitepose.viz.kinematics import arm_poses_figure, tip_error_figure, tip_error_grid


def demo_section(out_dir: Path, rng: np.random.Generator) -> Section:
    g = load_machine("midsize-20t")
    save_figure(arm_poses_figure(g, [(40, -60, -30), (20, -100, -90), (0, -40, -10), (-20, -120, -100)]),
                out_dir / "kinematics_poses.png")
    save_figure(tip_error_figure(g, 0.742), out_dir / "kinematics_tip_error.png")
    rows = []
    for kind in ("absolute", "relative"):
        grid = tip_error_grid(g, 0.742, kind)
        r = tip_error(g, np.radians([0, 30, -60, 0]), np.radians([0, 0.742, 0.742, 0]), angles=kind, rng=rng)
        rows.append({"angles measured": kind, "study rule (cm)": r.simple_rule_m * 100,
                     "first order at 30/-60 (cm)": r.rms_first_order_m * 100,
                     "Monte Carlo at 30/-60 (cm)": r.rms_monte_carlo_m * 100,
                     "min over grid (cm)": grid.min() * 100, "max over grid (cm)": grid.max() * 100})
    fmt = {k: "{:.2f}" for k in rows[0] if k.endswith("(cm)")}
    body = ("<p>Midsize 20 t excavator (5.6 m boom, 2.7 m stick). Side view of the arm at four poses, and the "
            "bucket-pin error that 0.742 deg of error on both boom and stick causes: the marker study's rule "
            "(boom length x angle error) gives 7.25 cm everywhere; the full chain gives more.</p>"
            '<img src="kinematics_poses.png"><img src="kinematics_tip_error.png">' + table_html(rows, fmt))
    return Section("Excavator model", body, {"tip_error_absolute_cm": rows[0]["first order at 30/-60 (cm)"]})
