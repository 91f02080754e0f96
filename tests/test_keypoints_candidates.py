"""Candidate choice by the kinematic model (sitepose.keypoints.candidates), on exact projective scenes built here
by hand (camera orientation from explicit rotations, not the library's look_at)."""

import numpy as np
import pytest

from sitepose.core.camera import PinholeCamera
from sitepose.core.kinematics import forward_kinematics
from sitepose.core.transforms import RigidTransform
from sitepose.errors import InputError
from sitepose.io.machines import load_machine
from sitepose.keypoints.candidates import Candidates, choose_candidates, heatmap_peaks
from sitepose.keypoints.heatmaps import decode_heatmaps, gaussian_targets
from sitepose.keypoints.kinematic_fit import fit_excavator


def _camera_pose(eye, yaw, pitch):
    """world_from_camera of a camera at ``eye`` looking along heading ``yaw`` and tilted down by ``pitch``
    (camera axes: x right, y down, z forward)."""
    fwd = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), -np.sin(pitch)])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    down = np.cross(fwd, right)
    m = np.eye(4)
    m[:3, :3] = np.column_stack([right, down, fwd])
    m[:3, 3] = eye
    return RigidTransform.from_matrix(m, "world", "camera")


def _scene(seed):
    g = load_machine("midsize-20t")
    rng = np.random.default_rng(seed)
    q = np.array([rng.uniform(-np.pi, np.pi), np.radians(rng.uniform(10, 45)), np.radians(rng.uniform(-120, -60)),
                  np.radians(rng.uniform(-100, -30))])
    kw = forward_kinematics(g, q)
    az = rng.uniform(-np.pi, np.pi)
    centre = kw.mean(0)
    eye = centre + 12.0 * np.array([np.cos(az), np.sin(az), 0.0]) + [0, 0, 3.0]
    d = centre - eye
    wfc = _camera_pose(eye, np.arctan2(d[1], d[0]), np.arctan2(-d[2], np.hypot(d[0], d[1])))
    cam = PinholeCamera(1000.0, 1000.0, 511.5, 511.5, 1024, 1024)
    kc = wfc.inverse().apply(kw)
    uv = cam.project(kc)
    side = float(np.ptp(uv, axis=0).max())
    _scene.q, _scene.kw = q, kw
    return g, cam, wfc, kc, uv, side


def _cands(uv, extra=None):
    """The true points as the only candidate column, plus ``extra`` {(keypoint, column): (point, score)}."""
    pts = np.full((4, 3, 2), np.nan)
    sc = np.zeros((4, 3))
    pts[:, 0], sc[:, 0] = uv, 0.9
    for (k, j), (p, s) in (extra or {}).items():
        pts[k, j], sc[k, j] = p, s
    return Candidates(pts, sc, ("heatmap_1", "heatmap_2", "heatmap_3"))


def test_heatmap_peaks_finds_both_blobs_best_first_and_the_first_is_the_plain_decode():
    maps = np.maximum(gaussian_targets([[10.3, 20.6]], [True], 64, 1.5)[0],
                      0.6 * gaussian_targets([[40.7, 12.2]], [True], 64, 1.5)[0])[None]
    pts, val = heatmap_peaks(maps, max_peaks=3)
    first, _conf = decode_heatmaps(maps)
    np.testing.assert_allclose(pts[0, 0], first[0])
    np.testing.assert_allclose(pts[0, 0], [10.3, 20.6], atol=0.05)
    np.testing.assert_allclose(pts[0, 1], [40.7, 12.2], atol=0.05)
    assert val[0, 0] > val[0, 1] > 0.5 and np.isnan(pts[0, 2]).all() and val[0, 2] == 0
    with pytest.raises(InputError, match="window_px"):
        heatmap_peaks(maps, window_px=4)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exact_candidates_are_kept_with_one_fit(seed):
    g, cam, wfc, kc, uv, side = _scene(seed)
    ch = choose_candidates(_cands(uv), cam, wfc, g, side)
    assert ch.n_hypotheses == 1 and not ch.occluded.any()
    np.testing.assert_allclose(ch.fit.keypoints_cam_m, kc, atol=1e-3)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_gross_top_peak_loses_to_the_second_peak_the_model_explains(seed):
    g, cam, wfc, kc, uv, side = _scene(seed)
    wrong = uv[1] + np.array([0.35, -0.3]) * side            # boom-stick pin: breaks the boom length
    c = _cands(uv, {(1, 0): (wrong, 0.95), (1, 1): (uv[1], 0.5)})
    plain = fit_excavator(c.points_px[:, 0], cam, wfc, g, c.scores[:, 0])      # one fit on the top peaks
    ch = choose_candidates(c, cam, wfc, g, side)
    assert ch.source[1] == "heatmap_2" and not ch.occluded.any()
    err = np.linalg.norm(ch.fit.keypoints_cam_m - kc, axis=1)
    assert err.max() < 1e-2 < np.linalg.norm(plain.keypoints_cam_m - kc, axis=1).max()


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_keypoint_no_candidate_explains_is_occluded_and_predicted_from_the_fit(seed):
    g, cam, wfc, _kc, uv, side = _scene(seed)
    # The boom foot. Its predicted position is only the fit's projection: a three-point fit is exactly determined
    # and its start (a heading sweep from the boom foot's ray) is poor without that point, so where it lands is not
    # asserted (docs/model-card.md, limits).
    c = _cands(uv, {(0, 0): (uv[0] + np.array([1.2, -1.0]) * side, 0.9)})       # beyond the machine's reach
    ch = choose_candidates(c, cam, wfc, g, side)
    assert ch.occluded.tolist() == [True, False, False, False] and ch.source[0] == "predicted"
    assert ch.confidence[0] == 0
    np.testing.assert_allclose(ch.points_px[0], cam.project(ch.fit.keypoints_cam_m)[0])
    np.testing.assert_allclose(ch.points_px[1:], uv[1:])


def test_the_detector_prior_picks_this_machines_peak_among_two_the_model_explains():
    g, cam, wfc, _kc, uv, side = _scene(5)
    # A second machine's bucket tip: as strong and, alone, as explainable (the bucket angle is free): where this
    # machine's tip would be with the bucket 60 deg further in.
    q2 = _scene.q + [0, 0, 0, np.radians(60)]
    assert g.limits.lower_rad[3] <= q2[3] <= g.limits.upper_rad[3]
    other = cam.project(wfc.inverse().apply(forward_kinematics(g, q2)))[3]
    assert np.linalg.norm(other - uv[3]) > 0.15 * side
    c = _cands(uv, {(3, 0): (other, 0.95), (3, 1): (uv[3], 0.9)})
    prior = uv + np.array([0.02, -0.01]) * side                # the detector's coarse keypoints of this machine
    assert choose_candidates(c, cam, wfc, g, side).source[3] == "heatmap_1"
    assert choose_candidates(c, cam, wfc, g, side, prior_px=prior).source[3] == "heatmap_2"


def test_bad_settings_are_refused():
    g, cam, wfc, _, uv, side = _scene(0)
    with pytest.raises(InputError, match="inlier_frac"):
        choose_candidates(_cands(uv), cam, wfc, g, side, inlier_frac=0)
