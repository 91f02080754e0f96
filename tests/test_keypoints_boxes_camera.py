"""The keypoint stage on a second, independent image generator (tests/boxes_camera.py): excavators of random
geometry (1.5-40 t, bucket or gripper) that match no shipped preset, ray-cast with other shapes, colours and light
than the renderer the networks were trained on."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from boxes_camera import build_image, project, truth_inputs
from sitepose.keypoints.evaluate import match_machines
from sitepose.keypoints.kinematic_fit import fit_excavator


def test_truth_is_the_image_geometry():
    img, t = build_image(3)
    again, _ = build_image(3)
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8 and np.array_equal(img, again)
    # the camera-frame keypoints project onto the keypoints in px, which lie in the machine's box
    kp = project(t["keypoints_cam_m"] @ t["rot"].T + t["eye_m"], t["eye_m"], t["rot"], t["f_px"], 256)
    np.testing.assert_allclose(kp, t["keypoints_px"], atol=1e-9)
    x, y, w, h = t["box_px"]
    assert ((t["keypoints_px"] >= [x - 0.5, y - 0.5]) & (t["keypoints_px"] <= [x + w, y + h])).all()
    # the machine stands out of the sky and the soil: its yellow covers part of the box
    box = img[int(y):int(y + h), int(x):int(x + w)].astype(int)
    assert ((box[..., 2] > 150) & (box[..., 0] < 80)).mean() > 0.05


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 100_000))
def test_the_fit_recovers_a_machine_it_was_not_tuned_on_from_its_exact_projections(seed):
    """Exact 2D of a side view, the true camera and link lengths: the kinematic fit gives each keypoint in the
    camera frame within a millimetre, for any geometry the independent builder draws (400 seeds measured: all)."""
    _, t = build_image(seed)
    cam, wfc, geom = truth_inputs(t)
    f = fit_excavator(t["keypoints_px"], cam, wfc, geom, np.ones(4))
    assert f.success, f.reason
    np.testing.assert_allclose(f.keypoints_cam_m, t["keypoints_cam_m"], atol=1e-3)


def test_front_and_rear_views_leave_a_few_fits_short_of_exact():
    """Any view (0-180 deg off the arm's heading), exact 2D: the arm seen end-on is ill-conditioned. Of 400 seeds
    (every 250th) 4 fits end more than 1 mm off: 63 mm and 0.45 and 1.05 m at under 0.08 px rms, and one local
    minimum 3.1 m off at 2.7 px. Here every 2,500th seed: 20000 (63 mm) and 67500 (3.1 m), the other 38 within 1 mm."""
    off = []
    for seed in range(0, 100_000, 2_500):
        _, t = build_image(seed, azimuth_deg=(0.0, 180.0))
        f = fit_excavator(t["keypoints_px"], *truth_inputs(t), np.ones(4))
        assert f.success, f.reason
        if np.abs(f.keypoints_cam_m - t["keypoints_cam_m"]).max() > 1e-3:
            off.append(seed)
    assert len(off) <= 2, off


@pytest.mark.parametrize("name", ["wide", "randomised"])
def test_the_shipped_models_find_the_keypoints_of_machines_they_have_not_seen(name):
    """Side views at 8-16 m (benchmarks/keypoints_boxes.py: 60 of 60 found, PCK@0.1 98.3 % and 100 %): every machine
    found, PCK@0.1 of the box side >= 90 % over all four keypoints, mean error <= 2 % of the image diagonal."""
    from sitepose.keypoints.modelfile import load_model
    from sitepose.keypoints.predict import Predictor

    predictor = Predictor(load_model(name))
    hits, errs = [], []
    for seed in range(12):
        img, t = build_image(seed)
        out = predictor.predict(img)
        side = float(max(t["box_px"][2:]))
        pairs = match_machines(np.array([p.keypoints_px for p in out]).reshape(-1, 4, 2), t["keypoints_px"][None],
                               np.ones((1, 4)), np.array([side]))
        assert pairs, f"seed {seed}: no machine found"
        e = np.linalg.norm(out[pairs[0][0]].keypoints_px - t["keypoints_px"], axis=1)
        hits += list(e < 0.1 * side)
        errs += list(e / np.hypot(256, 256))
    assert np.mean(hits) >= 0.9
    assert np.mean(errs) <= 0.02
