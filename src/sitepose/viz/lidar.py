"""PNG snapshot of one workspace update: segmented points from above and from the side, fitted arms, targets."""

from __future__ import annotations

import numpy as np

from sitepose.lidar.excavator import keypoints_scan
from sitepose.lidar.io import SEGMENT_COLOURS

__all__ = ["snapshot_figure"]


def snapshot_figure(points_m, result, geometry=None, truth: dict | None = None, max_points: int = 60000,
                    span_m: float = 16.0):
    """Matplotlib figure: top view of the cloud coloured by segment, each machine's fitted arm and end effector,
    target boxes and the d1 segments; ``truth`` (simulator truth) adds the true end effectors as crosses."""
    import matplotlib.pyplot as plt

    from sitepose.lidar.machine_model import default_machine

    geometry = geometry or default_machine()
    p = np.asarray(points_m, float)
    seg = result.point_segments if result.point_segments is not None else np.zeros(len(p), int)
    keep = np.isfinite(p).all(1) & (np.abs(p[:, 0]) < span_m) & (np.abs(p[:, 1]) < span_m)
    idx = np.flatnonzero(keep)
    if len(idx) > max_points:
        idx = idx[np.linspace(0, len(idx) - 1, max_points).astype(int)]
    fig, ax = plt.subplots(figsize=(7.5, 7))
    g = seg[idx] == 0
    ax.scatter(p[idx[g], 0], p[idx[g], 1], s=0.2, c=[SEGMENT_COLOURS[0] / 255.0], alpha=0.25, linewidths=0)
    obj = np.flatnonzero(keep & (seg != 0))
    ax.scatter(p[obj, 0], p[obj, 1], s=1.2, c=SEGMENT_COLOURS[np.clip(seg[obj], 0, 5)] / 255.0, linewidths=0)
    ax.plot(0, 0, "k^", ms=8, label="scanner")
    planes = (result.clusters or {}).get("planes", [])
    for k, (_i, e) in enumerate(result.excavators):
        normal, offset = planes[k] if k < len(planes) else (result.ground.normal, result.ground.offset_m)
        kp = keypoints_scan(e, geometry, normal, offset)
        ax.plot(kp[:, 0], kp[:, 1], "-o", color="navy", lw=2, ms=3)
        ax.plot(*e.end_effector_m[:2], "o", color="magenta", ms=7, label="end effector" if k == 0 else None)
        ax.annotate(f"machine {k + 1} ({e.tool})", e.base_m[:2], fontsize=8, xytext=(6, 6),
                    textcoords="offset points")
    for _j, t in result.targets:
        c, (l_, w, _h), a = t.centroid_m, t.size_m, np.radians(t.yaw_deg)
        u, v = np.array([np.cos(a), np.sin(a)]) * l_ / 2, np.array([-np.sin(a), np.cos(a)]) * w / 2
        box = np.array([c[:2] + u + v, c[:2] - u + v, c[:2] - u - v, c[:2] + u - v, c[:2] + u + v])
        ax.plot(box[:, 0], box[:, 1], "-", color="red", lw=1.5)
    ex = {i: e for i, e in result.excavators}
    tg = {j: t for j, t in result.targets}
    nearest: dict = {}   # the nearest target of each machine gets its line and label (more would overlap)
    for d in result.distances:
        if d.get("target") is not None and d["excavator"] in ex and d["target"] in tg and d["d1_m"] is not None \
                and d["d1_m"] < 4 and d["d1_m"] < nearest.get(d["excavator"], {"d1_m": np.inf})["d1_m"]:
            nearest[d["excavator"]] = d
    for d in nearest.values():
        a, b = ex[d["excavator"]].end_effector_m, tg[d["target"]].centroid_m
        ax.plot([a[0], b[0]], [a[1], b[1]], ":", color="magenta", lw=1)
        ax.annotate(f"d1 {d['d1_m']:.2f} m", b[:2], fontsize=7, xytext=(6, -10), textcoords="offset points")
    if truth:
        for m in truth.get("excavators", []):
            ax.plot(*np.asarray(m["end_effector_m"])[:2], "x", color="k", ms=8,
                    label="true end effector" if m is truth["excavators"][0] else None)
    ax.set_aspect("equal")
    ax.set_xlim(-span_m, span_m)
    ax.set_ylim(-span_m, span_m)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("LiDAR workspace from above: ground brown, excavators orange, targets red", fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    return fig
