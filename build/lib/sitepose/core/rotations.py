"""Rotations as (3, 3) matrices. SciPy's Rotation does the conversions; this module names the few we use."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "from_euler_rad",
    "from_rotvec",
    "inclination_rad",
    "is_rotation",
    "rot_x",
    "rot_y",
    "rot_z",
    "to_rotvec",
    "wrap_rad",
]


def rot_x(angle_rad: float) -> np.ndarray:
    """Rotation about x by ``angle_rad`` (right hand)."""
    return Rotation.from_euler("x", angle_rad).as_matrix()


def rot_y(angle_rad: float) -> np.ndarray:
    """Rotation about y by ``angle_rad`` (right hand)."""
    return Rotation.from_euler("y", angle_rad).as_matrix()


def rot_z(angle_rad: float) -> np.ndarray:
    """Rotation about z by ``angle_rad`` (right hand)."""
    return Rotation.from_euler("z", angle_rad).as_matrix()


def from_euler_rad(seq: str, angles_rad) -> np.ndarray:
    """Rotation matrix from Euler angles (SciPy sequence, e.g. ``"zyx"``)."""
    return Rotation.from_euler(seq, angles_rad).as_matrix()


def from_rotvec(rotvec_rad) -> np.ndarray:
    """Rotation matrix from an axis-angle vector (radians)."""
    return Rotation.from_rotvec(np.asarray(rotvec_rad, dtype=float)).as_matrix()


def to_rotvec(matrix) -> np.ndarray:
    """Axis-angle vector (radians) of a rotation matrix."""
    return Rotation.from_matrix(np.asarray(matrix, dtype=float)).as_rotvec()


def is_rotation(matrix, atol: float = 1e-9) -> bool:
    """True when ``matrix`` is orthonormal with determinant +1."""
    m = np.asarray(matrix, dtype=float)
    if m.shape[-2:] != (3, 3):
        return False
    eye = np.eye(3)
    return bool(np.allclose(m @ np.swapaxes(m, -1, -2), eye, atol=atol) and np.allclose(np.linalg.det(m), 1, atol=atol))


def wrap_rad(angle_rad):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2 * np.pi) - np.pi


def inclination_rad(direction, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Signed elevation of ``direction`` (..., 3) above the plane normal to ``up``, in radians."""
    d = np.asarray(direction, dtype=float)
    u = np.asarray(up, dtype=float)
    u = u / np.linalg.norm(u)
    along = d @ u
    across = np.linalg.norm(d - along[..., None] * u, axis=-1)
    return np.arctan2(along, across)
