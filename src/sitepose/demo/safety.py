"""Demo section: a worker walks past a digging excavator; clearance and bucket depth over time."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from sitepose.core.kinematics import forward_kinematics, inverse_kinematics
from sitepose.io.machines import load_machine
from sitepose.io.report import Section, save_figure, table_html
from sitepose.safety.depth import depth_below_plane_m, plane_from_touch
from sitepose.safety.proximity import machine_shape, proximity

# A standing worker, pelvis at the origin, facing +x (metres); the 18 joints in the shared order.
_STANDING = np.array([
    [0.0, 0, 1.62], [0.0, 0, 1.51], [0.0, 0, 1.40],
    [0.0, -0.19, 1.40], [0.0, -0.21, 1.10], [0.0, -0.22, 0.84], [0.0, -0.22, 0.76],
    [0.0, 0.19, 1.40], [0.0, 0.21, 1.10], [0.0, 0.22, 0.84], [0.0, 0.22, 0.76],
    [0.0, -0.10, 0.93], [0.0, 0.10, 0.93], [0.0, 0, 0.93],
    [0.0, -0.10, 0.50], [0.0, -0.10, 0.08], [0.0, 0.10, 0.50], [0.0, 0.10, 0.08],
])


def scenario(n: int = 120):
    """Joint angles (n, 4) of a dig-and-swing cycle and worker skeletons (n, 18, 3) walking past on a line."""
    t = np.linspace(0, 1, n)
    q = np.stack([np.radians(35) * np.sin(2 * np.pi * t), np.radians(25 - 40 * np.sin(np.pi * t)),
                  np.radians(-70 - 40 * np.sin(np.pi * t)), np.radians(-60 - 60 * t)], axis=1)
    walk = np.stack([np.full(n, 6.0), np.linspace(-9, 9, n), np.zeros(n)], axis=1)
    return q, _STANDING[None] + walk[:, None]


def demo_section(out_dir: Path, rng: np.random.Generator) -> Section:
    g = load_machine("midsize-20t")
    q, workers = scenario()
    res = [proximity(w, machine_shape(g, qi)) for qi, w in zip(q, workers, strict=True)]
    dist = np.array([r.distance_m for r in res])
    # Calibration: the bucket tip touches the ground (z = 0) once; depths are measured from that plane.
    touch = inverse_kinematics(g, [7.0, 0.0, 0.0], np.radians(-90))
    normal, offset = plane_from_touch(forward_kinematics(g, touch)[3], surface_offset_m=0.0)
    depth = depth_below_plane_m(forward_kinematics(g, q)[:, 3], normal, offset)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    colours = {"danger": "tab:red", "warning": "tab:orange", "safe": "tab:green"}
    a1.scatter(np.arange(len(dist)), dist, c=[colours[r.zone] for r in res], s=8)
    a1.set_ylabel("worker to machine\nsurface (m)")
    a1.axhline(1.0, color="tab:red", lw=0.7, label="danger: under 1 m")
    a1.axhline(3.0, color="tab:orange", lw=0.7, label="warning: under 3 m")
    a1.legend(fontsize=7, loc="upper center")
    a2.plot(depth, color="k")
    a2.set_ylabel("bucket tip below\ngrade (m)")
    a2.set_xlabel("frame of the dig-and-swing cycle (120 frames)")
    save_figure(fig, out_dir / "safety_timeline.png")
    zones = [r.zone for r in res]
    rows = [{"zone": z, "frames": zones.count(z)} for z in ("danger", "warning", "safe")]
    worst = res[int(np.argmin(dist))]
    body = ("<p>The shared models combined: the excavator posed by the kinematic model (capsules for the arm, boxes "
            "for house and tracks) and an 18-joint worker walking past at 6 m from the swing axis while the machine "
            "digs and swings. Zones: danger &lt; 1 m, warning &lt; 3 m from the machine's surface. The reference "
            f"grade comes from one touch of the bucket tip on the ground.</p><img src='safety_timeline.png'>"
            f"<p>Closest approach {worst.distance_m:.2f} m ({worst.joint.replace('_', ' ')} to {worst.part}); "
            "deepest bucket "
            f"{depth.max():.2f} m below grade.</p>" + table_html(rows))
    return Section("Site safety", body, {"min_clearance_m": float(dist.min()), "max_depth_m": float(depth.max())})
