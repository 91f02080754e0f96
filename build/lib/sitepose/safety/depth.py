"""Bucket depth below a reference surface (grade), and the calibration of that reference from one touch."""

from __future__ import annotations

import numpy as np

from sitepose.errors import InputError

__all__ = ["depth_below_plane_m", "plane_from_touch"]


def plane_from_touch(tip_m, normal=(0.0, 0.0, 1.0), surface_offset_m: float = 0.0) -> tuple[np.ndarray, float]:
    """Reference plane ``n . x = d`` through a bucket tip resting on a surface ``surface_offset_m`` above grade."""
    n = np.asarray(normal, dtype=float)
    if n.shape != (3,) or np.linalg.norm(n) < 1e-12:
        raise InputError(f"normal: expected a non-zero 3-vector, got {n.tolist()}")
    n = n / np.linalg.norm(n)
    tip = np.asarray(tip_m, dtype=float).reshape(3)
    return n, float(n @ tip - surface_offset_m)


def depth_below_plane_m(points_m, normal, offset_m: float) -> np.ndarray:
    """Depth (m, positive below) of points (..., 3) under the plane ``normal . x = offset_m``."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    return offset_m - np.asarray(points_m, dtype=float) @ n
