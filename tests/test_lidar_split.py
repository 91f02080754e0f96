"""Objects on the ground cut out of a machine's cluster (sitepose.lidar.split), on hand-built surfaces of boxes."""

from __future__ import annotations

import numpy as np

from lidar_boxes_scene import build_scene
from sitepose.lidar.split import ground_objects
from sitepose.lidar.workspace import WorkspaceConfig, process_update


def _box(lo, hi, step=0.1, faces="all"):
    """Points on the faces of the axis-aligned box lo..hi (``faces``: "all", or "sides" without the top)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    axes = [np.arange(lo[i], hi[i] + 1e-9, step) for i in range(3)]
    pts = []
    for i in range(3):
        for v, is_top in ((lo[i], False), (hi[i], i == 2)):
            if i == 2 and (not is_top or faces == "sides"):
                continue                                     # the bottom lies on the ground; no top for "sides"
            others = [axes[j] for j in range(3) if j != i]
            g = np.stack(np.meshgrid(*others, indexing="ij"), -1).reshape(-1, 2)
            pts.append(np.insert(g, i, v, axis=1))
    return np.unique(np.round(np.concatenate(pts), 6), axis=0)


def _cut(points):
    p = np.asarray(points, float)
    return [set(map(tuple, p[i])) for i in ground_objects(p, p[:, 2])]


def test_a_load_under_the_tool_is_cut_out():
    load = _box([5.0, -0.5, 0.1], [6.0, 0.5, 0.9])
    stick = _box([5.3, -0.15, 1.3], [5.6, 0.15, 3.5])            # the stick hangs 0.4 m over the load
    cut = _cut(np.concatenate([load, stick]))
    assert cut == [set(map(tuple, load))]


def test_a_load_seen_in_pieces_stays_whole():
    sides = _box([5.0, -0.5, 0.1], [6.0, 0.5, 0.9], faces="sides")
    top = _box([5.0, -0.5, 0.9], [6.0, 0.5, 0.9])                # its own top face, another face of the object
    assert _cut(np.concatenate([sides, top])) == []


def test_a_machines_two_tracks_and_body_stay_the_machine():
    tracks = [_box([-1.5, y0, 0.1], [1.5, y0 + 0.6, 0.6]) for y0 in (-1.5, 0.9)]   # 1.8 m apart
    car_body = _box([-0.8, -0.9, 0.5], [0.8, 0.9, 0.9])
    house = _box([-1.2, -1.0, 0.9], [1.2, 1.0, 1.6])
    assert _cut(np.concatenate([*tracks, car_body, house])) == []


def test_a_load_beside_the_body_is_cut_out_but_not_a_bucket_on_the_ground():
    body = _box([-1.5, -1.0, 0.1], [1.5, 1.0, 2.0])
    load = _box([4.0, -0.5, 0.1], [5.0, 0.5, 0.8])
    assert _cut(np.concatenate([body, load])) == [set(map(tuple, load))]
    bucket = _box([4.0, -0.4, 0.1], [4.8, 0.4, 0.7])
    stick = _box([4.2, -0.15, 0.7], [4.5, 0.15, 3.2])           # the stick rises from the bucket without a gap
    assert _cut(np.concatenate([body, bucket, stick])) == []


def test_nothing_near_the_ground_nothing_cut():
    assert _cut(_box([0, 0, 1.0], [1, 1, 2.0])) == []


def test_loads_by_the_tool_of_unseen_machines_are_targets_not_machines():
    """Seeds 12 and 15 of the independent builder: a load within the clustering tolerance of a tool joined that
    tool's piece of the machine. Before the cut: a phantom machine in seed 15 and targets 1.27 m (seed 12) and
    22 m (seed 15, lost) off; measured after: no phantom, targets 0.02, 0.03 and 0.03 m off."""
    for seed in (12, 15):
        pts, truth = build_scene(seed, 1 + seed % 2)
        r = process_update(pts, WorkspaceConfig(estimate_geometry=True))
        for _, e in r.excavators:
            assert min(np.hypot(*(e.base_m[:2] - m["base_m"][:2])) for m in truth["machines"]) < 2.0, seed
        for t in truth["targets"]:
            assert min(np.linalg.norm(x.centroid_m - t["centroid_m"]) for _, x in r.targets) < 0.1, seed
