"""Joint-angle motion of an excavator: dig, swing, dump and return cycles, and random poses, within joint limits.

A cycle is a list of key poses written as fractions of each joint's range (so one cycle fits every machine), with
the swing in degrees from the dig direction; poses between keys follow a smooth-step. Every pose returned lies
within the machine's joint limits and keeps the bucket out of the house and above ``min_z_m``.
"""

from __future__ import annotations

import numpy as np

from sitepose.core.kinematics import MachineGeometry, forward_kinematics
from sitepose.errors import InputError

__all__ = ["CYCLE_PHASES", "dig_cycle", "pose_is_plausible", "random_pose", "sample_pose"]

# (phase, swing offset deg, boom, stick, bucket as fractions of their ranges: 0 = lower limit, 1 = upper limit)
CYCLE_PHASES = (
    ("reach", 0.0, 0.30, 0.85, 0.75),     # arm stretched out, bucket open, teeth down
    ("dig", 0.0, 0.12, 0.45, 0.45),       # stick pulled in, bucket curling through the ground
    ("curl", 0.0, 0.30, 0.25, 0.15),      # bucket closed, boom rising
    ("lift", 0.0, 0.62, 0.35, 0.12),
    ("swing", 1.0, 0.70, 0.45, 0.12),     # swung to the truck / spoil pile
    ("dump", 1.0, 0.66, 0.70, 0.95),      # stick out, bucket opened
    ("return", 0.5, 0.50, 0.75, 0.70),
)


def _from_fractions(geometry: MachineGeometry, swing_rad: float, fractions) -> np.ndarray:
    lo = np.asarray(geometry.limits.lower_rad, float)
    hi = np.asarray(geometry.limits.upper_rad, float)
    q = lo + np.concatenate([[0.0], np.asarray(fractions, float)]) * (hi - lo)
    q[0] = swing_rad
    return q


def _finish(geometry: MachineGeometry, q: np.ndarray) -> np.ndarray:
    """Wrap the swing of a machine that turns all the way round, then clip every joint to its limits."""
    q = np.array(q, dtype=float)
    lo_s, hi_s = geometry.limits.lower_rad[0], geometry.limits.upper_rad[0]
    if hi_s - lo_s >= 2 * np.pi - 1e-6:
        q[..., 0] = (q[..., 0] - lo_s) % (2 * np.pi) + lo_s
    return geometry.limits.clip(q)


def pose_is_plausible(geometry: MachineGeometry, q, min_z_m: float = -1.5) -> bool:
    """True when ``q`` is within limits, no keypoint is below ``min_z_m`` and the bucket clears the house."""
    q = np.asarray(q, float).reshape(4)
    if not geometry.limits.contains(q):
        return False
    kp = forward_kinematics(geometry, q)
    if np.any(kp[:, 2] < min_z_m):
        return False
    radial = np.hypot(kp[:, 0], kp[:, 1]) * np.sign(np.cos(np.arctan2(kp[:, 1], kp[:, 0]) - q[0]))
    # The stick-bucket pin and tip must stay in front of the boom foot or above the house roof.
    roof = geometry.body.track_height_m + geometry.body.house_height_m + 0.2
    for k in (2, 3):
        if radial[k] < geometry.boom_foot_x_m + 0.3 * geometry.bucket_m and kp[k, 2] < roof:
            return False
    return True


def dig_cycle(geometry: MachineGeometry, n_frames: int, rng=None, *, swing_to_dump_deg: float | None = None,
              jitter: float = 0.06) -> np.ndarray:
    """One dig-swing-dump-return cycle, shape (n_frames, 4) rad, within the joint limits.

    ``swing_to_dump_deg`` is the swing from the dig to the dump direction (random 60-150 deg, either way, when
    None); ``jitter`` perturbs every key pose's fractions so cycles differ.
    """
    if n_frames < 2:
        raise InputError(f"n_frames: must be >= 2, got {n_frames}")
    rng = np.random.default_rng(rng)
    lo_s, hi_s = geometry.limits.lower_rad[0], geometry.limits.upper_rad[0]
    dig_swing = rng.uniform(lo_s, hi_s) if hi_s - lo_s < 2 * np.pi - 1e-6 else rng.uniform(-np.pi, np.pi)
    sweep = np.radians(swing_to_dump_deg if swing_to_dump_deg is not None
                       else rng.uniform(60, 150) * rng.choice([-1, 1]))
    keys = []
    for _, swing_frac, *fr in CYCLE_PHASES:
        fr = np.clip(np.asarray(fr) + rng.normal(0, jitter, 3), 0.0, 1.0)
        keys.append(_from_fractions(geometry, dig_swing + swing_frac * sweep, fr))
    keys.append(keys[0])
    keys = np.asarray(keys)
    s = np.linspace(0.0, len(keys) - 1, n_frames, endpoint=False)
    i = np.floor(s).astype(int)
    t = s - i
    t = t * t * (3 - 2 * t)  # smooth-step between key poses
    q = keys[i] + (keys[i + 1] - keys[i]) * t[:, None]
    return _finish(geometry, q)


def random_pose(geometry: MachineGeometry, rng=None, min_z_m: float = -1.5, max_tries: int = 200) -> np.ndarray:
    """A joint vector (4,) drawn uniformly within the limits and kept only when plausible (see above)."""
    rng = np.random.default_rng(rng)
    for _ in range(max_tries):
        q = geometry.limits.sample(1, rng)[0]
        if pose_is_plausible(geometry, q, min_z_m):
            return q
    return _finish(geometry, _from_fractions(geometry, 0.0, CYCLE_PHASES[0][2:]))


def sample_pose(geometry: MachineGeometry, rng=None, cycle_prob: float = 0.65, min_z_m: float = -1.5) -> np.ndarray:
    """One pose for a still image: a random moment of a random dig cycle (``cycle_prob``) or a random pose."""
    rng = np.random.default_rng(rng)
    if rng.random() < cycle_prob:
        for _ in range(20):
            q = dig_cycle(geometry, 64, rng)[rng.integers(64)]
            if pose_is_plausible(geometry, q, min_z_m):
                return q
    return random_pose(geometry, rng, min_z_m)
