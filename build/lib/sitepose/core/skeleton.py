"""The shared 18-joint worker skeleton and conversions from common layouts.

Joint definitions follow the construction-pose dataset of the ergonomics study: thorax = shoulder midpoint,
pelvis = hip midpoint, head = centre of the head, nose = midpoint of head and thorax. Arrays are (..., 18, 3) in
metres, z up in the world frame. A conversion returns the joints and a boolean mask of those it could define;
undefined joints are NaN, never invented.

References
----------
The construction-pose 3D (CP3D) ergonomics study: its 18-joint layout and joint definitions.
"""

from __future__ import annotations

import numpy as np

from sitepose.errors import InputError

__all__ = [
    "BONES",
    "COCO17",
    "H36M17",
    "JOINTS",
    "LEFT_RIGHT",
    "MEDIAPIPE33",
    "from_coco17",
    "from_h36m17",
    "from_mediapipe33",
    "index",
    "mirror",
]

JOINTS = (
    "head", "nose", "thorax",
    "r_shoulder", "r_elbow", "r_wrist", "r_hand",
    "l_shoulder", "l_elbow", "l_wrist", "l_hand",
    "r_hip", "l_hip", "pelvis",
    "r_knee", "r_ankle", "l_knee", "l_ankle",
)
_IDX = {n: i for i, n in enumerate(JOINTS)}

LEFT_RIGHT = tuple(
    (_IDX["l_" + n[2:]], _IDX[n]) for n in JOINTS if n.startswith("r_")
)
"""(left, right) index pairs."""

BONES = tuple((_IDX[a], _IDX[b]) for a, b in (
    ("thorax", "nose"), ("nose", "head"), ("thorax", "pelvis"),
    ("thorax", "r_shoulder"), ("r_shoulder", "r_elbow"), ("r_elbow", "r_wrist"), ("r_wrist", "r_hand"),
    ("thorax", "l_shoulder"), ("l_shoulder", "l_elbow"), ("l_elbow", "l_wrist"), ("l_wrist", "l_hand"),
    ("pelvis", "r_hip"), ("r_hip", "r_knee"), ("r_knee", "r_ankle"),
    ("pelvis", "l_hip"), ("l_hip", "l_knee"), ("l_knee", "l_ankle"),
))
"""(parent, child) index pairs."""

COCO17 = ("nose", "l_eye", "r_eye", "l_ear", "r_ear", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow",
          "l_wrist", "r_wrist", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle")
H36M17 = ("pelvis", "r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle", "spine", "thorax", "neck_nose",
          "head_top", "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist")
MEDIAPIPE33 = ("nose", "l_eye_inner", "l_eye", "l_eye_outer", "r_eye_inner", "r_eye", "r_eye_outer", "l_ear",
               "r_ear", "mouth_l", "mouth_r", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist",
               "r_wrist", "l_pinky", "r_pinky", "l_index", "r_index", "l_thumb", "r_thumb", "l_hip", "r_hip",
               "l_knee", "r_knee", "l_ankle", "r_ankle", "l_heel", "r_heel", "l_foot_index", "r_foot_index")


def index(name: str) -> int:
    """Index of a joint name in :data:`JOINTS`."""
    try:
        return _IDX[name]
    except KeyError:
        raise InputError(f"joint: unknown name {name!r}; expected one of {JOINTS}") from None


def mirror(joints) -> np.ndarray:
    """Swap left and right joints (..., 18, D); a reflection of the body maps to this relabelling."""
    j = np.array(joints, dtype=float, copy=True)
    for left, right in LEFT_RIGHT:
        j[..., [left, right], :] = j[..., [right, left], :]
    return j


def _take(src: np.ndarray, layout: tuple[str, ...], names: dict[str, tuple[str, ...]]) -> tuple[np.ndarray, np.ndarray]:
    pos = {n: i for i, n in enumerate(layout)}
    out = np.full(src.shape[:-2] + (18, src.shape[-1]), np.nan)
    for joint, parts in names.items():
        out[..., _IDX[joint], :] = np.mean([src[..., pos[p], :] for p in parts], axis=0)
    # Derived joints by the dataset's definitions.
    out[..., _IDX["thorax"], :] = 0.5 * (out[..., _IDX["r_shoulder"], :] + out[..., _IDX["l_shoulder"], :])
    out[..., _IDX["pelvis"], :] = 0.5 * (out[..., _IDX["r_hip"], :] + out[..., _IDX["l_hip"], :])
    if "head" in names:
        out[..., _IDX["nose"], :] = 0.5 * (out[..., _IDX["head"], :] + out[..., _IDX["thorax"], :])
    defined = np.zeros(18, dtype=bool)
    defined[[_IDX[n] for n in names]] = True
    defined[[_IDX["thorax"], _IDX["pelvis"]]] = True
    defined[_IDX["nose"]] = "head" in names
    return out, defined


def _check(points, layout: tuple[str, ...], name: str) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim < 2 or p.shape[-2] != len(layout) or p.shape[-1] not in (2, 3):
        raise InputError(f"{name}: expected shape (..., {len(layout)}, 2 or 3), got {p.shape}")
    return p


_LIMBS = {n: (n,) for n in ("r_shoulder", "r_elbow", "r_wrist", "l_shoulder", "l_elbow", "l_wrist",
                            "r_hip", "l_hip", "r_knee", "r_ankle", "l_knee", "l_ankle")}


def from_coco17(points) -> tuple[np.ndarray, np.ndarray]:
    """COCO-17 keypoints (..., 17, D) to the 18 joints; head = ear midpoint, hands are not defined."""
    p = _check(points, COCO17, "coco17")
    return _take(p, COCO17, {**_LIMBS, "head": ("l_ear", "r_ear")})


def from_mediapipe33(points) -> tuple[np.ndarray, np.ndarray]:
    """MediaPipe Pose (BlazePose) 33 landmarks to the 18 joints; head = ear midpoint, hand = index/pinky midpoint."""
    p = _check(points, MEDIAPIPE33, "mediapipe33")
    names = {**_LIMBS, "head": ("l_ear", "r_ear"), "r_hand": ("r_index", "r_pinky"), "l_hand": ("l_index", "l_pinky")}
    return _take(p, MEDIAPIPE33, names)


def from_h36m17(points) -> tuple[np.ndarray, np.ndarray]:
    """Human3.6M 17 joints to the 18 joints; head = midpoint of neck/nose and head top, hands are not defined."""
    p = _check(points, H36M17, "h36m17")
    return _take(p, H36M17, {**_LIMBS, "head": ("neck_nose", "head_top")})
