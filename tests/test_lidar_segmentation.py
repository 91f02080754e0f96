"""Voxels, ground (RANSAC and non-flat), Euclidean clusters (batch, incremental, stable ids), classifier."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitepose.lidar.classify import CLASSES, cluster_descriptors, load_classifier
from sitepose.lidar.clusters import ClusterTracker, IncrementalClusters, euclidean_clusters
from sitepose.lidar.ground import ground_nonflat, ground_ransac, voxel_downsample


def test_voxel_downsample_means_and_inverse():
    p = np.array([[0.01, 0.01, 0.01], [0.09, 0.09, 0.09], [0.55, 0.0, 0.0], [np.nan, 0, 0]])
    v = voxel_downsample(p, 0.1)
    assert len(v.points_m) == 2 and v.counts.sum() == 3 and v.inverse[3] == -1
    np.testing.assert_allclose(v.points_m[v.inverse[0]], [0.05, 0.05, 0.05])


@settings(max_examples=15)
@given(st.floats(0.05, 0.5), st.integers(0, 1000))
def test_voxel_invariants(voxel, seed):
    p = np.random.default_rng(seed).uniform(-5, 5, (500, 3))
    v = voxel_downsample(p, voxel)
    # each centroid lies in its voxel, and every point maps to the voxel it falls in
    np.testing.assert_array_equal(np.floor(p / voxel), np.floor(v.points_m[v.inverse] / voxel))
    assert v.counts.sum() == 500


def _plane_scene(rng, tilt_deg=0.0):
    xy = rng.uniform(-20, 20, (20000, 2))
    z = np.tan(np.radians(tilt_deg)) * xy[:, 0] + rng.normal(0, 0.01, len(xy))
    box = rng.uniform([3, 3, 0.2], [4, 4, 1.5], (2000, 3))
    box[:, 2] += np.tan(np.radians(tilt_deg)) * box[:, 0]
    return np.vstack([np.c_[xy, z], box]), np.r_[np.ones(len(xy), bool), np.zeros(len(box), bool)]


def test_ransac_finds_the_tilted_plane():
    p, is_ground = _plane_scene(np.random.default_rng(0), tilt_deg=8.0)
    g = ground_ransac(p, rng=0)
    n_true = np.array([-np.sin(np.radians(8)), 0, np.cos(np.radians(8))])
    assert np.degrees(np.arccos(g.normal @ n_true)) < 0.3 and abs(g.offset_m) < 0.01
    assert (g.inliers == is_ground).mean() > 0.99


def test_nonflat_ground_on_a_ramp_beats_a_plane():
    rng = np.random.default_rng(1)
    xy = rng.uniform(-20, 20, (30000, 2))
    z = np.tan(np.radians(12)) * np.maximum(xy[:, 0] - 5, 0) + rng.normal(0, 0.01, len(xy))
    box = rng.uniform([-4, -4, 0.3], [-2, -2, 1.5], (2000, 3))
    p = np.vstack([np.c_[xy, z], box])
    truth = np.r_[np.ones(len(xy), bool), np.zeros(len(box), bool)]
    flat = ground_ransac(p, rng=0)
    nonflat = ground_nonflat(p)
    inner = np.r_[np.abs(xy).max(1) < 16, np.ones(len(box), bool)]     # the opening is biased within 4 m of the edge
    assert (nonflat.inliers == truth)[inner].mean() > 0.98 > (flat.inliers == truth)[inner].mean()
    assert np.all(~nonflat.inliers[len(xy):])                  # the box stays off the ground
    np.testing.assert_allclose(nonflat.height_of(np.array([[12.0, 0.0, np.tan(np.radians(12)) * 7 + 1.0]])), 1.0,
                               atol=0.2)


def test_no_ground_is_a_result_with_a_reason():
    wall = np.c_[np.zeros(2000), np.random.default_rng(0).uniform(-5, 5, (2000, 2))]
    g = ground_ransac(wall, rng=0)
    assert not g and "ground" in g.reason
    assert not ground_ransac(np.zeros((2, 3)))


def _block(n=8, step=0.1):
    g = np.arange(n) * step
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)


def test_euclidean_clusters_match_the_gaps():
    a = _block()
    b = _block() + [0.7 + 0.3, 0, 0]                          # 0.3 m gap: separate at 0.15 m
    lab = euclidean_clusters(np.vstack([a, b, [[10, 10, 10]]]), 0.15, 5)
    n = len(a)
    assert lab[-1] == -1 and len(set(lab[:n])) == 1 and len(set(lab[n:2 * n])) == 1 and lab[0] != lab[n]
    assert len(euclidean_clusters(np.zeros((0, 3)))) == 0
    # a point with a non-finite coordinate is in no cluster, the others as without it
    with_nan = np.vstack([a[:3], [[np.nan, 0, 0]], a[3:], [[0, np.inf, 0]]])
    lab2 = euclidean_clusters(with_nan, 0.15, 5)
    assert lab2[3] == -1 and lab2[-1] == -1 and len(set(lab2[np.r_[0:3, 4:len(a) + 1]])) == 1


def _reference_clusters(p, tolerance_m, min_points):
    """The textbook construction: every pair within the tolerance (cKDTree), connected components, by size."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(p).query_pairs(tolerance_m, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(p), len(p)))
    comp = connected_components(g, directed=False)[1]
    sizes = np.bincount(comp)
    rank = np.empty(len(sizes), np.int64)
    rank[np.argsort(-sizes, kind="stable")] = np.arange(len(sizes))
    return np.where(sizes[comp] < min_points, -1, rank[comp])


@given(st.integers(1, 600), st.floats(0.03, 0.6), st.integers(1, 6), st.integers(0, 2**31 - 1),
       st.sampled_from(["uniform", "clumps", "grid"]))
@settings(max_examples=60, deadline=None)
def test_euclidean_clusters_equal_all_pairs_components(n, tolerance_m, min_points, seed, layout):
    """The compiled cell grid against every pair within the tolerance: the same labels, point for point (also
    points exactly on cell borders and at the tolerance's distance, as on a voxel grid)."""
    rng = np.random.default_rng(seed)
    if layout == "uniform":
        p = rng.uniform(-2, 2, (n, 3)) * rng.uniform(0.2, 3, 3)
    elif layout == "clumps":
        p = rng.normal(0, 0.2, (n, 3)) + rng.integers(0, 4, (n, 1)) * rng.uniform(0.3, 1.5, 3)
    else:
        p = rng.integers(-8, 8, (n, 3)) * 0.1 + 0.05
    np.testing.assert_array_equal(euclidean_clusters(p, tolerance_m, min_points),
                                  _reference_clusters(p, tolerance_m, min_points))


def test_incremental_clusters_equal_batch_and_keep_ids():
    a = _block() + 0.05
    b = _block() + [3.05, 0.05, 0.05]
    bridge = np.c_[np.arange(0.75, 3.05, 0.1), np.full(23, 0.45), np.full(23, 0.45)]
    inc = IncrementalClusters(0.15, 0.1)
    inc.add(a)
    inc.add(b)
    ids_before = inc.labels()
    assert len(set(ids_before)) == 2
    first_a = ids_before[0]
    inc.add(bridge)                                           # the bridge arrives: the two merge, older id kept
    ids = inc.labels()
    assert len(set(ids)) == 1 and ids[0] == first_a
    batch = euclidean_clusters(inc.points_m, 0.15, 1)
    assert len(set(batch)) == 1


def test_cluster_tracker_gives_stable_ids():
    t = ClusterTracker(gate_m=1.0)
    ids0 = t.assign([[0, 0, 0], [10, 0, 0]])
    ids1 = t.assign([[10.2, 0, 0], [0.3, 0, 0], [30, 0, 0]])
    assert ids1[:2] == [ids0[1], ids0[0]] and ids1[2] not in ids0


def test_descriptor_and_classifier_on_simple_shapes():
    rng = np.random.default_rng(4)
    line = np.c_[np.linspace(0, 4, 200), np.zeros(200), np.full(200, 1.0)] + rng.normal(0, 0.01, (200, 3))
    blob = rng.normal([5, 5, 0.4], 0.3, (200, 3))
    pts = np.vstack([line, blob])
    f = cluster_descriptors(pts, pts[:, 2], np.r_[np.zeros(200, int), np.ones(200, int)], 2)
    assert f.shape == (2, 13)
    assert f[0, 4] > 0.9 > f[1, 4]                              # linearity of the line
    assert f[0, 6] == pytest.approx(4 * 4 / np.sqrt(12), rel=0.05)  # length = 4 sigma of a uniform 4 m segment
    clf = load_classifier()
    assert list(clf.classes_) == list(range(len(CLASSES)))


def _unique_voxels(p, voxel):
    """Reference: voxels grouped by np.unique on the integer cell (the sort-based method)."""
    k = np.floor(p * (1.0 / voxel)).astype(np.int64)
    _, inv = np.unique(k, axis=0, return_inverse=True)
    inv = inv.ravel()
    counts = np.bincount(inv)
    return np.stack([np.bincount(inv, p[:, i]) for i in range(3)], 1) / counts[:, None], counts, inv


@pytest.mark.parametrize("dense_cells", [1 << 24, 64, 1])
def test_sort_free_voxels_equal_the_sorted_reference(dense_cells, monkeypatch):
    import sitepose.lidar.ground as ground

    monkeypatch.setattr(ground, "_MAX_DENSE_CELLS", dense_cells)     # dense tables, and both fallbacks
    rng = np.random.default_rng(3)
    p = np.vstack([rng.uniform([-30, -30, -1], [30, 30, 8], (4000, 3)),
                   rng.normal([2.0, 3.0, 1.0], 0.2, (3000, 3))])     # sparse, and dense (many points a voxel)
    p = p[rng.permutation(len(p))]
    v = voxel_downsample(p, 0.1)
    ref_pts, ref_counts, ref_inv = _unique_voxels(p, 0.1)
    np.testing.assert_array_equal(v.inverse, ref_inv)
    np.testing.assert_array_equal(v.counts, ref_counts)
    np.testing.assert_allclose(v.points_m, ref_pts, atol=1e-12)
    # the result does not depend on the order of the points
    perm = rng.permutation(len(p))
    w = voxel_downsample(p[perm], 0.1)
    np.testing.assert_allclose(w.points_m, v.points_m, atol=1e-12)
    np.testing.assert_array_equal(w.inverse, v.inverse[perm])


def test_plane_fit_equals_the_svd_plane():
    from sitepose.lidar.ground import plane_fit

    rng = np.random.default_rng(4)
    xy = rng.uniform(-5, 5, (500, 2))
    p = np.c_[xy, 0.2 * xy[:, 0] - 0.1 * xy[:, 1] + 1.5 + rng.normal(0, 0.01, 500)]
    n, off = plane_fit(p)
    c = p.mean(0)
    ref = np.linalg.svd(p - c)[2][2]
    ref *= np.sign(ref[2])
    np.testing.assert_allclose(n, ref, atol=1e-9)
    assert abs(off - ref @ c) < 1e-9 and n[2] > 0


def test_voxels_of_absurd_extents_and_tiny_clouds():
    p = np.array([[0, 0, 0], [1e7, 1e7, 1e7], [1e7, 1e7, 1e7 + 0.05], [1e12, 0, 0], [np.inf, 0, 0]])
    v = voxel_downsample(p, 0.1)                     # packed keys would overflow int64: unique rows
    np.testing.assert_array_equal(v.counts, [1, 2, 1])
    np.testing.assert_array_equal(v.inverse, [0, 1, 1, 2, -1])
    one = voxel_downsample(np.ones((4, 3)), 0.1)
    assert len(one.points_m) == 1 and one.counts[0] == 4


def test_ground_first_segmentation_matches_the_truth():
    from sitepose.lidar.segment import segment_cloud
    from sitepose.studies.lidar_scene import LABELS, random_scene, simulate_update

    u = simulate_update(random_scene(5, n_excavators=2), rng=5, n_slices=3)
    p = u.points_m
    s = segment_cloud(p, seed=0)
    ground = s.ground.inliers
    assert np.mean(ground[u.labels == LABELS["ground"]]) > 0.95      # the rest is on slopes off the plane
    assert np.mean(ground[u.labels == LABELS["excavator"]]) < 0.08   # track bottoms within 12 cm
    # the voxels are exactly the voxel grid of the points above the ground, heights from the plane
    ref = voxel_downsample(p[s.above], 0.1)
    np.testing.assert_allclose(s.points_m, ref.points_m)
    np.testing.assert_allclose(s.heights_m, s.points_m @ s.ground.normal - s.ground.offset_m)
    assert np.all(s.heights_m > -0.3 - 0.1)
    assert set(np.flatnonzero(~ground)) >= set(s.above) and len(s.ground_points_m) <= 120_000
    assert abs(s.ground.offset_m) < 0.01 and s.ground.normal[2] > 0.9999      # the simulated ground is z = 0
    assert set(s.timing_s) == {"ground", "voxel"}
    # no ground: the falsy model with its reason
    wall = np.c_[np.zeros(2000), np.random.default_rng(0).uniform(-5, 5, (2000, 2))]
    assert not segment_cloud(wall) and "ground" in segment_cloud(wall).reason


def test_predict_classes_is_the_forests_own_predict():
    from sitepose.lidar.classify import load_classifier, predict_classes

    clf = load_classifier()
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(0, 3, (300, clf.n_features_in_)),
                        rng.uniform(-1, 8, (300, clf.n_features_in_))])
    np.testing.assert_array_equal(predict_classes(clf, x), clf.predict(x))


def test_finite_rows_flags_nan_and_infinity_in_any_column():
    from sitepose.lidar.ground import finite_rows

    p = np.zeros((7, 3))
    p[1, 0], p[2, 1], p[3, 2], p[4, 0], p[5] = np.nan, np.inf, -np.inf, np.inf, [np.inf, -np.inf, 0]
    np.testing.assert_array_equal(finite_rows(p), [True, False, False, False, False, False, True])
