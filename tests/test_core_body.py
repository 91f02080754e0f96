"""One machine body: the LiDAR fit's boxes, the safety shape and the renderer's meshes against core's boxes.

:func:`sitepose.core.shapes.body_boxes` is the definition. For every preset (and the LiDAR stage's own machine):

- ``lidar.machine_model.machine_boxes`` are those boxes (to 1e-9 m);
- the safety shape's house, tracks and cab are those boxes, and each link capsule runs along its box's pin-to-pin
  axis with a radius of half the larger side of the box's cross-section;
- the renderer's meshes of the tracks, the house and the cab have the boxes' extents and volumes (stated
  tolerances below), and its link meshes have the link boxes' widths and lengths. Not compared (the renderer draws
  them on purpose so, and the shipped keypoint network was trained on that look): the house's position along the
  machine's x axis (the renderer puts the house's front 0.1 house length behind the boom foot; core centres it
  0.15 house length behind the swing axis), the 8 cm slewing ring under the house, and the links' depth in the arm
  plane (the renderer's bent boom and its cross-sections from the link length). The KUKA lab stand-in (a pedestal
  and a column, not tracks and a house) is compared on its links only.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from sitepose.core.body import MachineBody
from sitepose.core.kinematics import MachineGeometry
from sitepose.core.shapes import BODY_PARTS, body_boxes
from sitepose.errors import InputError
from sitepose.io.machines import load_machine, preset_names
from sitepose.lidar.machine_model import default_machine, machine_boxes
from sitepose.safety.proximity import PARTS, machine_shape, proximity
from sitepose.synthetic.excavator_scene import MachineInstance, MachineLook, machine_parts, mesh_for_key

MACHINES = {**{n: load_machine(n) for n in preset_names()}, "lidar-default": default_machine()}
Q = np.deg2rad([25.0, 35.0, -70.0, -60.0])

# Renderer tolerances: the body parts' meshes fill their box to within this (track rollers round its ends).
EXTENT_TOL_M = 0.02
HULL_VOLUME_TOL = 0.05          # the track rollers cut the box's four long edges: pi/4 of th^2/4 each end


def _by_name(boxes):
    return {b.name: b for b in boxes}


@pytest.mark.parametrize("name", sorted(MACHINES))
@pytest.mark.parametrize("tool", ["bucket", "gripper"])
def test_lidar_boxes_are_core_boxes(name, tool):
    g = MACHINES[name]
    for q in (np.zeros(4), Q, -Q):
        core = body_boxes(g, q, tool, opening_rad=0.4)
        lidar = machine_boxes(g, [0.0, 0.0, 0.0], 0.0, q, tool, opening_rad=0.4)
        assert lidar.names == tuple(b.name for b in core)
        np.testing.assert_allclose(lidar.centers_m, [b.center_m for b in core], atol=1e-9)
        np.testing.assert_allclose(lidar.rotations, [b.axes for b in core], atol=1e-9)
        np.testing.assert_allclose(lidar.half_m, [b.half_m for b in core], atol=1e-9)


@pytest.mark.parametrize("name", sorted(MACHINES))
def test_safety_shape_is_built_on_core_boxes(name):
    g = MACHINES[name]
    boxes = _by_name(body_boxes(g, Q))
    shape = machine_shape(g, Q)
    for (centre, axes, half), part in zip(shape.boxes, ("house", "track", "cab"), strict=True):
        np.testing.assert_allclose(centre, boxes[part].center_m, atol=1e-9)
        np.testing.assert_allclose(axes, boxes[part].axes, atol=1e-9)
        np.testing.assert_allclose(half, boxes[part].half_m, atol=1e-9)
    for k, part in enumerate(("boom", "stick", "bucket")):
        b = boxes[part]
        along = b.axes[:, 0] * b.half_m[0]
        np.testing.assert_allclose(shape.segments_m[k], [b.center_m - along, b.center_m + along], atol=1e-9)
        assert shape.radii_m[k] == pytest.approx(max(b.half_m[1], b.half_m[2]))
    # A worker standing on the cab roof is 0 m from the cab (the shape has a cab).
    roof = boxes["cab"].center_m + boxes["cab"].axes[:, 2] * boxes["cab"].half_m[2]
    joints = np.tile(roof + [0.0, 0.0, 0.5], (18, 1))
    joints[0] = roof
    r = proximity(joints, shape)
    assert r.part == "cab" if g.body.cab_height_m > 0 else r.part in PARTS
    assert r.distance_m == pytest.approx(0.0, abs=1e-9)


def _role_vertices(parts, role: str, frame: np.ndarray) -> np.ndarray:
    """Vertices (N, 3) of the parts of ``role``, in the box frame ``frame`` (4x4 box_from_world)."""
    pts = []
    for p in parts:
        if p.role == role:
            v = np.asarray(mesh_for_key(p.mesh_key).vertices)
            w = v @ p.world_from_mesh[:3, :3].T + p.world_from_mesh[:3, 3]
            pts.append(w @ frame[:3, :3].T + frame[:3, 3])
    return np.concatenate(pts)


def _box_from_world(box) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = box.axes.T
    m[:3, 3] = -box.axes.T @ box.center_m
    return m


@pytest.mark.parametrize("name", sorted(MACHINES))
def test_renderer_meshes_have_core_boxes_extents_and_volumes(name):
    g = MACHINES[name]
    kuka = name.startswith("kuka")
    look = MachineLook(style="kuka", undercarriage="pedestal") if kuka else MachineLook()
    parts = machine_parts(MachineInstance(name, 1, g, Q, np.eye(4), look))
    assert {p.role for p in parts} >= {"track", "house", "boom", "stick", "bucket"}
    boxes = _by_name(body_boxes(g, Q))
    for part in ([] if kuka else list(BODY_PARTS)):
        if part == "cab" and g.body.cab_height_m == 0:
            continue
        b = boxes[part]
        v = _role_vertices(parts, part, _box_from_world(b))
        extent = v.max(0) - v.min(0)
        if part == "house":  # the counterweight reaches 0.05 m behind the house box and is 10 % higher
            extent = extent - [0.05, 0.0, 0.1 * b.size_m[2]]
        if part == "cab":    # the roof overhangs the glass by 5 % at the back, 4 % at the sides, 1 % on top
            extent = extent - b.size_m * [0.05, 0.04, 0.01]
        np.testing.assert_allclose(extent, b.size_m, atol=EXTENT_TOL_M, err_msg=f"{name} {part}")
        hull = trimesh.convex.convex_hull(v).volume
        if part == "track":
            assert hull == pytest.approx(b.volume_m3, rel=HULL_VOLUME_TOL), f"{name} {part}"
        if part == "cab":  # the box, plus at most the overhangs above
            assert b.volume_m3 <= hull <= 1.05 * 1.04 * 1.01 * b.volume_m3, f"{name} {part}"
        if part == "house":  # the box, plus at most the counterweight's overhang
            assert b.volume_m3 <= hull <= (1 + 0.05 / b.size_m[0]) * 1.1 * b.volume_m3, f"{name} {part}"
    # The links: the rendered boom and stick are as wide as their boxes (the stick 85 %: it slides inside the
    # boom's fork) and reach from pin to pin (plus their ends around the pins); the bucket as wide as its box.
    for part, width_share in (("boom", 1.0), ("stick", 0.85), ("bucket", 1.0)):
        b = boxes[part]
        v = _role_vertices(parts, part, _box_from_world(b))
        extent = v.max(0) - v.min(0)
        assert extent[1] == pytest.approx(width_share * b.size_m[1], abs=EXTENT_TOL_M), f"{name} {part}"
        assert b.size_m[0] - EXTENT_TOL_M <= extent[0] <= b.size_m[0] + 0.45 * b.size_m[0], f"{name} {part}"


def test_body_boxes_rejects_an_unknown_tool():
    with pytest.raises(InputError, match="tool: expected bucket or gripper"):
        body_boxes(MACHINES["midsize-20t"], Q, tool="hammer")


@settings(max_examples=40, deadline=None)
@given(st.floats(1.0, 8.0), st.floats(1.0, 4.0), st.floats(0.3, 1.5), st.floats(1.0, 5.0), st.floats(1.0, 4.0),
       st.floats(0.4, 2.0), st.floats(0.0, 2.0), st.lists(st.floats(-1.5, 1.5), min_size=4, max_size=4))
def test_body_boxes_invariants_on_random_bodies(tl, tw, th, hl, hw, hh, ch, q):
    body = MachineBody(track_length_m=tl, track_width_m=tw, track_height_m=th, house_length_m=hl,
                       house_width_m=hw, house_height_m=hh, cab_height_m=ch)
    g = MachineGeometry(name="random", boom_m=5.0, stick_m=2.5, bucket_m=1.2, boom_foot_x_m=0.3,
                        boom_foot_z_m=th + hh, body=body)
    boxes = _by_name(body_boxes(g, q))
    for b in boxes.values():  # proper rotations
        np.testing.assert_allclose(b.axes.T @ b.axes, np.eye(3), atol=1e-12)
        assert np.linalg.det(b.axes) == pytest.approx(1.0)
    # Tracks on the ground, the house on the tracks, the cab on the house: stacked, touching, whatever the swing.
    assert boxes["track"].corners_m()[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    assert boxes["house"].corners_m()[:, 2].min() == pytest.approx(th)
    assert boxes["cab"].corners_m()[:, 2].min() == pytest.approx(th + hh)
    assert boxes["cab"].corners_m()[:, 2].max() == pytest.approx(body.top_m)
    assert boxes["track"].volume_m3 == pytest.approx(tl * tw * th)
    # The swing turns the house about the z axis through the origin; the tracks stay.
    zero = _by_name(body_boxes(g, [0.0, *q[1:]]))
    c, s = np.cos(q[0]), np.sin(q[0])
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(boxes["house"].center_m, rz @ zero["house"].center_m, atol=1e-12)
    np.testing.assert_allclose(boxes["track"].center_m, zero["track"].center_m)
