"""Stated size limits for inputs, and the checks that keep C libraries away from sizes they crash on.

A limit hit is one InputError that names the file, the limit and the size found; an image below a detector's
minimum is not an error but a frame skipped with a recorded reason (:func:`image_size_problem`).
"""

from __future__ import annotations

import numpy as np

from sitepose.errors import InputError

__all__ = ["MAX_CLOUD_POINTS", "MAX_IMAGE_PIXELS", "MAX_IMAGE_SIDE_PX", "MIN_IMAGE_SIDE_PX", "check_cloud_size",
           "check_image_dims", "check_int_range", "image_size_problem", "short_read_reason"]

#: Largest image side read, pixels (a 16K frame; beyond is a header lie or a mistake).
MAX_IMAGE_SIDE_PX = 16_384
#: Most pixels in one image (about 100 MP).
MAX_IMAGE_PIXELS = 100_000_000
#: Smallest image side any stage processes; a detector states its own larger minimum.
MIN_IMAGE_SIDE_PX = 8
#: Most points in one point cloud (a 128-beam revolution has about 260 k; 20 M is a full merged survey).
MAX_CLOUD_POINTS = 20_000_000


def check_image_dims(width_px: int, height_px: int, source: str) -> None:
    """InputError unless ``width_px`` x ``height_px`` is within the stated image limits."""
    if width_px < 1 or height_px < 1:
        raise InputError(f"{source}: image has no pixels ({width_px} x {height_px} px)")
    if max(width_px, height_px) > MAX_IMAGE_SIDE_PX or width_px * height_px > MAX_IMAGE_PIXELS:
        raise InputError(f"{source}: image of {width_px} x {height_px} px is over the limit "
                         f"({MAX_IMAGE_SIDE_PX} px a side, {MAX_IMAGE_PIXELS // 1_000_000} MP; "
                         "sitepose.io.limits)")


def image_size_problem(image: np.ndarray | None, min_side_px: int = MIN_IMAGE_SIDE_PX,
                       what: str = "the detector") -> str | None:
    """The reason a frame must be skipped (too small for ``what``, or empty), or None when it can be processed.

    Use it before handing a frame to a C library (AprilTag, OpenCV, ONNX): a stream records the reason and goes on.
    """
    if image is None:
        return "no image"
    if image.ndim < 2 or image.size == 0:
        return "empty image"
    h, w = image.shape[:2]
    if min(h, w) < min_side_px:
        return f"image of {w} x {h} px is smaller than {what}'s minimum of {min_side_px} px a side"
    if max(h, w) > MAX_IMAGE_SIDE_PX or h * w > MAX_IMAGE_PIXELS:
        return f"image of {w} x {h} px is over the limit of {MAX_IMAGE_SIDE_PX} px a side"
    return None


def check_cloud_size(n_points: int, source: str) -> int:
    """``n_points`` if a cloud of that many points may be read, else InputError naming the limit."""
    if n_points < 0:
        raise InputError(f"{source}: point count {n_points} is negative (damaged header)")
    if n_points > MAX_CLOUD_POINTS:
        raise InputError(f"{source}: {n_points} points is over the limit of {MAX_CLOUD_POINTS} "
                         "(sitepose.io.limits.MAX_CLOUD_POINTS; a damaged header?)")
    return int(n_points)


def check_int_range(name: str, value, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an int within [lo, hi], else InputError ``name: must be ...`` (for parameters bound for C)."""
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: must be an integer, got {value!r}") from None
    if not np.isfinite(f) or f != int(f):
        raise InputError(f"{name}: must be an integer, got {value!r}")
    v = int(f)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        rng = f"between {lo} and {hi}" if lo is not None and hi is not None else (
            f">= {lo}" if lo is not None else f"<= {hi}")
        raise InputError(f"{name}: must be {rng}, got {v}")
    return v


def short_read_reason(source: str, declared: int, got: int, unit: str = "points") -> str | None:
    """The reason to record when a file holds fewer items than its header declares (a truncated cloud, a capture
    cut short), or None when it holds them all. Readers keep what they got and report this, never silently."""
    if got >= declared:
        return None
    return f"{source}: truncated: header declares {declared} {unit}, file holds {got} ({declared - got} lost)"
