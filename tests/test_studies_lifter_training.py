"""The lifter's training recipe end to end on a tiny run: renders, MediaPipe, the error bank, an ensemble file."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("mediapipe")

from sitepose.studies.lifter_training import (
    TEST_AZ_DEG,
    error_bank,
    frames_of,
    render_lifters,
    synthetic_poses,
    train_azimuth,
    train_clips,
    training_set,
)


def test_training_views_keep_away_from_the_held_out_ones():
    rng = np.random.default_rng(0)
    az = np.array([train_azimuth(rng) for _ in range(500)])
    gap = np.min([np.abs((az - t + 180) % 360 - 180) for t in TEST_AZ_DEG], axis=0)
    assert gap.min() > 25.0


def test_error_bank_draws_the_same_activity_from_a_near_view():
    """Each banked error is one of MediaPipe's errors on a frame of the same activity within the window."""
    rng = np.random.default_rng(0)
    kp = rng.uniform(100, 300, (6, 18, 2))
    real = {"kp_px": kp, "mp_kp18_px": kp + rng.normal(0, 5, kp.shape),
            "name": np.array(["a", "a", "a", "b", "b", "b"]), "az_deg": np.array([0.0, 90.0, 180.0, 0.0, 90, 180])}
    from sitepose.studies.lifter_training import spread_px

    res = (real["mp_kp18_px"] - kp) / spread_px(kp)[:, None, None]
    out = error_bank(kp[:2], np.array(["a", "b"]), np.array([85.0, 175.0]), real, rng, window_deg=20.0,
                     gauss_share=0.0)
    np.testing.assert_allclose(out[0], res[1])
    np.testing.assert_allclose(out[1], res[5])


def test_a_tiny_recipe_run_renders_finds_the_worker_and_trains(tmp_path):
    from sitepose.ergonomics.backends.torch import INPUTS_JOINTS, INPUTS_LANDMARKS

    seen = []
    models, recipe = render_lifters(views=1, seeds=(0, 1), steps=20, n_synth=40, frames=2,
                                    activities=["lifting_both_hands"], hidden=16, cache=tmp_path,
                                    progress=lambda *a: seen.append(a))
    assert len(models) == 2 and recipe["real_2d_frames"] >= 1 and recipe["activities"] == ["lifting_both_hands"]
    assert ("renders", 4, 4) in seen and ("lifters", 2, 2) in seen     # 1 view: the activity and the 3 upright
    assert recipe["inputs"] == INPUTS_LANDMARKS == models[0].config.inputs and recipe["synthetic_poses"] == 0
    assert recipe["upright_activities"] == ["standing_relaxed", "standing_working", "walking_upright"]
    assert len(list(tmp_path.glob("walking_upright-*.npz"))) == 1
    old, rec_old = render_lifters(views=1, seeds=(0,), steps=20, n_synth=40, frames=2, hidden=16, cache=tmp_path,
                                  activities=["lifting_both_hands"], inputs=INPUTS_JOINTS)
    assert old[0].config.inputs == INPUTS_JOINTS and rec_old["synthetic_poses"] == 40
    assert rec_old["upright_activities"] == [] and rec_old["real_2d_frames"] < recipe["real_2d_frames"]
    with pytest.raises(ValueError, match="is not 'joints18' or 'joints18\\+landmarks33'"):
        render_lifters(views=1, seeds=(0,), steps=1, frames=2, activities=["lifting_both_hands"], cache=tmp_path,
                       inputs="joints17")
    assert len(list(tmp_path.glob("lifting_both_hands-*.npz"))) == 1         # the clip is cached
    again = frames_of(train_clips(1, 2, activities=["lifting_both_hands"], cache=tmp_path))
    poses = synthetic_poses(10, np.random.default_rng(0), ["lifting_both_hands"])
    data = training_set(again, poses, np.random.default_rng(0), real_weight=2)
    assert len(data.keypoints_cam_m) == 10 + 2 * len(again["cam_m"])
    with pytest.raises(ValueError, match="not 'bank' or 'gauss'"):
        training_set(again, poses, np.random.default_rng(0), "uniform")
