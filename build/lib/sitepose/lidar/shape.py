"""Is a fitted candidate an excavator? Its shape decides, not the fit's rms: an articulated arm on a body on the ground.

A box model fitted to any cluster (a shelf, a wall corner, a parked car) can reach a low rms by folding its links
into the points. A machine needs, among its own points, a body standing on the ground (points on the tracks, low
points near the ground) and an arm: points along the boom over much of its length and points on the stick. The
phantom that issue #17 found on the real VLP-16 bag fits at 0.13 m rms with 5 points on its boom and one on its
tracks; the project's simulated machines have 56 to 170 boom points and 140 to 270 track points at 10 cm voxels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitepose.lidar.machine_model import BoxSet, signed_distance_boxes

__all__ = ["ShapeRules", "machine_shape_reason"]


@dataclass(frozen=True)
class ShapeRules:
    """Minimum support of each part, counted on the candidate's points within ``near_m`` of that part's box."""

    near_m: float = 0.15
    min_body_points: int = 20          # tracks + house + cab
    min_track_points: int = 5          # the undercarriage: the body stands on the ground
    max_lowest_m: float = 0.5          # the candidate's lowest point above the local ground
    min_boom_points: int = 8
    min_boom_cover: float = 0.4        # fraction of the boom's length (0.25 m bins) holding boom points
    min_stick_points: int = 5


def machine_shape_reason(points_g, boxes: BoxSet, rules: ShapeRules = ShapeRules()) -> str:
    """Why the candidate is not a machine ("" when it is one), from its points (N, 3) in the ground frame (ground at
    z = 0) and its fitted boxes (:func:`sitepose.lidar.machine_model.machine_boxes`, ground frame)."""
    p = np.asarray(points_g, float).reshape(-1, 3)
    if not len(p):
        return "shape: no points"
    d = np.abs(signed_distance_boxes(p, boxes))                       # (B, N)
    nearest = d.argmin(0)
    on = d.min(0) <= rules.near_m
    count = {n: int(((nearest == i) & on).sum()) for i, n in enumerate(boxes.names)}
    body = count.get("track", 0) + count.get("house", 0) + count.get("cab", 0)
    lowest = float(p[:, 2].min())
    if lowest > rules.max_lowest_m:
        return f"shape: nothing on the ground (lowest point {lowest:.2f} m above it)"
    if body < rules.min_body_points or count.get("track", 0) < rules.min_track_points:
        return f"shape: no body on the ground ({count.get('track', 0)} track, {body} body points)"
    if count.get("boom", 0) < rules.min_boom_points or count.get("stick", 0) < rules.min_stick_points:
        return f"shape: no arm ({count.get('boom', 0)} boom, {count.get('stick', 0)} stick points)"
    ib = boxes.names.index("boom")
    axis = boxes.rotations[ib][:, 0]
    length = 2 * float(boxes.half_m[ib][0])
    s = (p[(nearest == ib) & on] - boxes.centers_m[ib]) @ axis + length / 2
    bins = max(int(np.ceil(length / 0.25)), 1)
    cover = len(np.unique(np.clip((s / length * bins).astype(int), 0, bins - 1))) / bins
    if cover < rules.min_boom_cover:
        return f"shape: the boom's points cover {cover:.0%} of its length (< {rules.min_boom_cover:.0%})"
    return ""
