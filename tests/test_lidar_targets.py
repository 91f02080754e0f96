"""Targets seen in pieces, beside large machines, or by their top face alone (issue #17's target centre)."""

from __future__ import annotations

import numpy as np
import pytest

from lidar_boxes_scene import build_scene
from sitepose.lidar.objects import estimate_target, top_face_only
from sitepose.lidar.split import target_pieces
from sitepose.lidar.workspace import WorkspaceConfig, process_update


def _grid(lo, hi, step=0.1):
    """Points on the axis-aligned rectangle or segment lo..hi (one or two axes of zero extent)."""
    axes = [np.arange(a, b + 1e-9, step) if b > a else np.array([a]) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def _as_parts(*parts):
    """All parts' points (N, 3) and each part's index array."""
    pts = np.concatenate(parts)
    ends = np.cumsum([len(p) for p in parts])
    return pts, [np.arange(e - len(p), e) for p, e in zip(parts, ends)]


# A 1.2 x 1.0 x 0.8 m box centred at (10.6, 0.5), seen from the scanner at the origin as far scanners see it: its
# near face (x = 10), a strip of its far corner (x = 11.2, y = 1.0), two scan rings across its top half a metre
# apart (x = 10.5 and 11.0), each its own cluster.
FACE = _grid([10.0, 0.0, 0.0], [10.0, 1.0, 0.8])
CORNER = _grid([11.2, 1.0, 0.0], [11.2, 1.0, 0.8])
RINGS = [_grid([x, 0.0, 0.8], [x, 1.0, 0.8]) for x in (10.5, 11.0)]
CENTRE = np.array([10.6, 0.5, 0.4])


def test_a_box_seen_in_pieces_is_one_target_centred_on_the_box():
    pts, (face, corner, ring1, ring2) = _as_parts(FACE, CORNER, *RINGS)
    alone = estimate_target(pts[face], pts[face, 2])
    assert np.linalg.norm(alone.centroid_m - CENTRE) == pytest.approx(0.6, abs=0.01)   # the face: half the depth off
    (joined,) = target_pieces(pts, pts[:, 2], [face, corner], [ring1, ring2])
    np.testing.assert_array_equal(joined, np.arange(len(pts)))
    t = estimate_target(pts[joined], pts[joined, 2])
    np.testing.assert_allclose(t.centroid_m, CENTRE, atol=1e-6)
    np.testing.assert_allclose(sorted(t.size_m), [0.8, 1.0, 1.2], atol=1e-6)


def test_a_piece_above_the_top_or_beyond_the_gap_stays_out():
    bucket = _grid([11.3, 0.2, 0.5], [11.3, 0.8, 1.4])           # 0.1 m beyond the box, rising above its top
    far_ring = _grid([11.8, 0.0, 0.8], [11.8, 1.0, 0.8])          # 0.6 m beyond the corner strip
    pts, (face, corner, b, f) = _as_parts(FACE, CORNER, bucket, far_ring)
    out = target_pieces(pts, pts[:, 2], [face, corner], [b, f], gap_m=0.5)
    assert [set(o) for o in out] == [set(face), set(corner)]        # nothing links the two either
    assert target_pieces(pts, pts[:, 2], [], [b, f]) == []


def test_targets_apart_stay_apart_and_a_piece_between_joins_them():
    other = FACE + [0.0, 2.0, 0.0]                                # a second load 1 m beside the first
    pts, (a, b) = _as_parts(FACE, other)
    assert sorted(len(o) for o in target_pieces(pts, pts[:, 2], [a, b], [])) == [len(a), len(b)]
    bridge = _grid([10.0, 1.4, 0.7], [10.0, 1.6, 0.7])
    pts, (a, b, c) = _as_parts(FACE, other, bridge)
    assert [len(o) for o in target_pieces(pts, pts[:, 2], [a, b], [c])] == [len(pts)]


def test_top_face_only_inside_the_ring_the_scanner_cannot_see():
    top = _grid([2.5, -0.5, 0.86], [3.5, 0.5, 0.86])
    ground = _grid([4.3, -3.0, 0.0], [8.0, 3.0, 0.0], step=0.5)   # the nearest ground return 4.3 m out
    assert top_face_only(top[:, 2], top, ground)
    assert not top_face_only(top[:, 2], top + [2.0, 0, 0], ground)                # beyond it: its sides were seen
    assert not top_face_only(top[:, 2] + 0.6, top, ground)                        # too high for an object
    assert not top_face_only(np.r_[top[:, 2][:-1], 0.5], top, ground)             # not flat
    assert not top_face_only(top[:, 2], top, np.empty((0, 3)))


@pytest.mark.parametrize(("seed", "before_m"), [(6, 0.28), (14, 0.36), (4, None), (10, None), (3, None)])
def test_box_scene_targets_found_and_centred(seed, before_m):
    """The independent builder's targets that were off or missed (before: seed 6 0.28 m, seed 14 0.36 m, seed 4's
    target beside a 37 t machine outside the fixed 9 m radius, seed 10's seen by its top alone, 2.9 m from the
    pole, seed 3's top alone 2.1 m from it, 6 voxels): measured after 0.17, 0.02, 0.02, 0.44 and 0.62 m (only the
    top's far part is seen)."""
    pts, truth = build_scene(seed, 1 + seed % 2)
    r = process_update(pts, WorkspaceConfig(estimate_geometry=True))
    t = truth["targets"][0]
    d = min(np.linalg.norm(x.centroid_m - t["centroid_m"]) for _, x in r.targets)
    assert d < {6: 0.2, 14: 0.2, 4: 0.1, 10: 0.5, 3: 0.7}[seed]


def test_a_load_lower_than_any_machine_is_a_target_not_a_phantom():
    """Box scene 9: a 1.14 m high load the classifier took for a machine was fitted as one (the benchmark's only
    phantom, 0.12 m rms with a machine's shape) and its target was lost; lower than any machine's cab (1.3 m), it
    is now refused before the fit and is a target, 0.25 m off (its far part hidden)."""
    pts, truth = build_scene(9, 2)
    r = process_update(pts, WorkspaceConfig(estimate_geometry=True))
    assert len(r.excavators) == 2
    for _, e in r.excavators:
        assert min(np.hypot(*(e.base_m[:2] - m["base_m"][:2])) for m in truth["machines"]) < 2.0
    assert any("lower than a machine" in x["reason"] for x in r.rejected)
    t = truth["targets"][0]
    assert min(np.linalg.norm(x.centroid_m - t["centroid_m"]) for _, x in r.targets) < 0.3
