"""The machine's shape as named oriented boxes, derived from its :class:`~sitepose.core.body.MachineBody`.

One definition for every stage: the LiDAR fit's boxes (``lidar.machine_model``), the renderer's body parts
(``synthetic.excavator_scene``) and the safety capsules (``safety.proximity``) are these boxes, or are built on
them; ``tests/test_core_body.py`` checks that they agree for every preset.

Machine frame (that of :mod:`sitepose.core.kinematics`): origin on the swing axis at ground level, x forward at zero
swing, z up. The tracks do not swing; the house and the cab swing with ``q[0]``; each link box runs from pin to pin
(the bucket's from its pin to the tip), its axes (along the link, across the arm plane, the link's normal in the arm
plane).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitepose.core.kinematics import MachineGeometry, absolute_from_relative, forward_kinematics
from sitepose.errors import InputError

__all__ = ["ARM_PARTS", "BODY_PARTS", "Box", "body_boxes", "cab_size_m", "house_center_m", "link_cross_section_m"]

BODY_PARTS = ("track", "house", "cab")
ARM_PARTS = ("boom", "stick", "bucket")

# Proportions of the parts the body does not give directly (one place: the LiDAR fit, the renderer and the safety
# shape all read them from here).
CAB_LENGTH_OF_HOUSE = 0.45            # cab length / house length
CAB_WIDTH_OF_HOUSE = 0.42             # cab width / house width
HOUSE_CENTER_OF_LENGTH = -0.15        # house centre ahead of the swing axis / house length
BOOM_DEPTH_OF_LINK_WIDTH = 1.3        # boom depth (in the arm plane) / link width
BUCKET_DEPTH_OF_LENGTH = 0.45         # bucket depth (in the arm plane) / bucket length
FINGER_WIDTH_OF_BUCKET = 0.6          # gripper finger width / bucket width
FINGER_DEPTH_M = 0.12                 # gripper finger depth


@dataclass(frozen=True)
class Box:
    """One oriented box: a name, its centre (3,), axes (3, 3) as columns and half sizes (3,), machine frame, m."""

    name: str
    center_m: np.ndarray
    axes: np.ndarray
    half_m: np.ndarray

    @property
    def size_m(self) -> np.ndarray:
        """Full extents (3,) along the box's own axes."""
        return 2.0 * self.half_m

    @property
    def volume_m3(self) -> float:
        return float(np.prod(2.0 * self.half_m))

    def corners_m(self) -> np.ndarray:
        """The eight corners (8, 3)."""
        signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        return self.center_m + (signs * self.half_m) @ self.axes.T


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def cab_size_m(geometry: MachineGeometry) -> tuple[float, float, float]:
    """Cab length, width and height, m."""
    b = geometry.body
    return CAB_LENGTH_OF_HOUSE * b.house_length_m, CAB_WIDTH_OF_HOUSE * b.house_width_m, b.cab_height_m


def house_center_m(geometry: MachineGeometry) -> np.ndarray:
    """Centre (3,) of the house at zero swing."""
    b = geometry.body
    return np.array([HOUSE_CENTER_OF_LENGTH * b.house_length_m, 0.0, b.track_height_m + b.house_height_m / 2])


def link_cross_section_m(geometry: MachineGeometry, name: str, tool: str = "bucket") -> tuple[float, float]:
    """Width (across the arm plane) and depth (in the arm plane) of a link's box, m."""
    b = geometry.body
    if name == "boom":
        return b.link_width_m, BOOM_DEPTH_OF_LINK_WIDTH * b.link_width_m
    if name == "stick":
        return b.link_width_m, b.link_width_m
    if name == "bucket":
        if tool == "gripper":
            return FINGER_WIDTH_OF_BUCKET * b.bucket_width_m, FINGER_DEPTH_M
        return b.bucket_width_m, BUCKET_DEPTH_OF_LENGTH * geometry.bucket_m
    raise InputError(f"link: expected one of {', '.join(ARM_PARTS)}, got {name!r}")


def body_boxes(geometry: MachineGeometry, q=(0.0, 0.0, 0.0, 0.0), tool: str = "bucket",
               opening_rad: float = 0.0) -> tuple[Box, ...]:
    """The machine's boxes at joint angles ``q`` (4,) rad, machine frame.

    Names: ``track``, ``house``, ``cab``, ``boom``, ``stick`` and ``bucket`` (or, with ``tool="gripper"``,
    ``finger_a``/``finger_b``, the two fingers at +-``opening_rad``/2 about the bucket's line). The cab sits on the
    house at its front left.
    """
    if tool not in ("bucket", "gripper"):
        raise InputError(f"tool: expected bucket or gripper, got {tool!r}")
    q = np.asarray(q, float).reshape(4)
    b = geometry.body
    th, hh = b.track_height_m, b.house_height_m
    hl, hw = b.house_length_m, b.house_width_m
    cab_l, cab_w, ch = cab_size_m(geometry)
    swing = _rz(q[0])
    boxes = [
        Box("track", np.array([0.0, 0.0, th / 2]), np.eye(3), np.array([b.track_length_m, b.track_width_m, th]) / 2),
        Box("house", swing @ house_center_m(geometry), swing, np.array([hl, hw, hh]) / 2),
        Box("cab", swing @ np.array([0.5 * hl - cab_l / 2, hw / 2 - cab_w / 2, th + hh + ch / 2]), swing,
            np.array([cab_l, cab_w, ch]) / 2),
    ]
    kp = forward_kinematics(geometry, q)
    incl = absolute_from_relative(q)
    c, s = np.cos(q[0]), np.sin(q[0])
    links = [("boom", 0, incl[0]), ("stick", 1, incl[1])]
    links += ([("finger_a", 2, incl[2] + opening_rad / 2), ("finger_b", 2, incl[2] - opening_rad / 2)]
              if tool == "gripper" else [("bucket", 2, incl[2])])
    for name, k, a in links:
        length = float(geometry.lengths_m[min(k, 2)])
        ca, sa = np.cos(a), np.sin(a)
        along = np.array([ca * c, ca * s, sa])
        axes = np.column_stack([along, [-s, c, 0.0], [-sa * c, -sa * s, ca]])
        width, depth = link_cross_section_m(geometry, "bucket" if k == 2 else name, tool)
        boxes.append(Box(name, kp[k] + 0.5 * length * along, axes, np.array([length, width, depth]) / 2))
    return tuple(boxes)
