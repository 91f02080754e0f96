"""Exact truth of the synthetic workers as the ergonomics stage measures it: the angles a posed skeleton must
measure back to, and COCO-style 3D annotations of random activity poses (the ergonomics study's test material).

These read both :mod:`sitepose.synthetic.workers` (the generator) and :mod:`sitepose.ergonomics` (the measure), so
they live above both layers.
"""

from __future__ import annotations

import numpy as np

from sitepose.synthetic.workers import _DEFAULT, ACTIVITIES, PARAMS, activity_motion

__all__ = ["synthetic_coco3d", "truth_angles"]


def truth_angles(params: dict, joints_m) -> dict[str, np.ndarray]:
    """The exact :func:`~sitepose.ergonomics.joint_angles.measure_angles` output of a posed skeleton: angles from
    the parameters, distances (wrist offsets, ankle heights) from the noiseless joints."""
    from sitepose.ergonomics.joint_angles import measure_angles

    meas = measure_angles(joints_m)
    shape = np.shape(joints_m)[:-2]
    g = {k: np.broadcast_to(np.asarray(params.get(k, _DEFAULT[k]), float), shape) for k in PARAMS}
    exact = {k: g[k] for k in ("trunk_flexion_deg", "trunk_side_bend_deg", "trunk_twist_deg", "neck_flexion_deg",
                                "neck_side_bend_deg")}
    exact["r_shoulder_elevation_deg"] = g["shoulder_tilt_deg"]
    exact["l_shoulder_elevation_deg"] = -g["shoulder_tilt_deg"]
    for p in ("l_", "r_"):
        for k in ("upper_arm_flexion_deg", "lower_arm_flexion_deg", "wrist_flexion_deg", "knee_flexion_deg"):
            exact[p + k] = g[p + k]
        exact[p + "upper_arm_abduction_deg"] = g[p + "upper_arm_abduction_deg"]
    return {**meas, **exact}


def synthetic_coco3d(n: int, rng=None, width_px: int = 640, height_px: int = 480) -> dict:
    """COCO-style 3D annotations (3DMPPE/CP3D layout) of random activity poses seen by random cameras."""
    from sitepose.core.camera import PinholeCamera
    from sitepose.core.transforms import look_at
    from sitepose.ergonomics.mocap import to_coco3d

    rng = np.random.default_rng(rng)
    names = sorted(ACTIVITIES)
    images, anns = [], []
    doc = None
    for i in range(n):
        m = activity_motion(names[i % len(names)], 1, rng=rng, jitter_deg=8.0)
        a, dist = rng.uniform(0, 2 * np.pi), rng.uniform(3.0, 7.0)
        eye = np.array([dist * np.cos(a), dist * np.sin(a), rng.uniform(0.8, 2.5)])
        cam = PinholeCamera.from_fov(width_px, height_px, rng.uniform(50, 75))
        d = to_coco3d(m.joints_m, cam, look_at(eye, [0.0, 0.0, 0.9]), [f"{i:06d}.jpg"])
        d["images"][0]["id"] = d["annotations"][0]["id"] = d["annotations"][0]["image_id"] = i
        images += d["images"]
        anns += d["annotations"]
        doc = d
    return {"images": images, "annotations": anns, "categories": doc["categories"] if doc else []}
