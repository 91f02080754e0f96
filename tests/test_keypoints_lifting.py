import numpy as np
import torch

from sitepose.io.machines import load_machine
from sitepose.keypoints.lifting import (
    UNIT_CAMERA,
    LiftingConfig,
    NoiseModel,
    _decode,
    _pair_features,
    _targets,
    synthetic_pairs,
    train_lifting,
)


def test_pairs_are_consistent_projections():
    g = load_machine("midsize-20t")
    p = synthetic_pairs(g, 50, rng=0, length_jitter=0.0)
    uv = p.points_cam_m[..., :2] / p.points_cam_m[..., 2:]
    np.testing.assert_allclose(p.points_px, uv, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(np.diff(p.points_cam_m, axis=1), axis=-1),
                               np.broadcast_to(g.lengths_m, (50, 3)), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(p.up_cam, axis=1), 1.0, atol=1e-12)


def test_targets_decode_back_to_truth():
    g = load_machine("kuka-kr120")
    p = synthetic_pairs(g, 20, rng=1, length_jitter=0.0)
    feats, _ = _pair_features(p, g)
    y = _targets(p.points_cam_m, feats, p.boom_m)
    np.testing.assert_allclose(_decode(y.astype(float), p.points_px, UNIT_CAMERA, feats, g), p.points_cam_m,
                               atol=1e-4)


def test_noise_model_scales_with_box():
    rng = np.random.default_rng(0)
    pts = np.zeros((2000, 4, 2))
    pts[:, 3] = [100.0, 0.0]
    noisy = NoiseModel(sigma_frac=(0.01, 0.01, 0.01, 0.02), outlier_rate=0.0).apply(pts, rng)
    std = (noisy - pts).std(axis=0).mean(-1)
    np.testing.assert_allclose(std, [1.0, 1.0, 1.0, 2.0], rtol=0.15)


def test_short_training_beats_untrained():
    torch.set_num_threads(1)
    g = load_machine("midsize-20t")
    test = synthetic_pairs(g, 300, rng=9, length_jitter=0.0)
    feats, _ = _pair_features(test, g)
    y = torch.from_numpy(_targets(test.points_cam_m, feats, test.boom_m))
    cfg = LiftingConfig(hidden=64, dropout=0.0)
    torch.manual_seed(0)
    from sitepose.keypoints.lifting import LiftingNet

    untrained = LiftingNet(cfg).eval()
    net, rep = train_lifting([g], n_train=4000, epochs=3, config=cfg, seed=0)
    with torch.no_grad():
        before = float(((untrained(torch.from_numpy(feats)) - y) ** 2).mean())
        after = float(((net(torch.from_numpy(feats)) - y) ** 2).mean())
    assert after < 0.5 * before and rep["loss_per_epoch"][-1] < rep["loss_per_epoch"][0]


def test_noise_model_is_recovered_from_its_own_errors():
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 100, (4000, 4, 2))
    truth = NoiseModel(sigma_frac=(0.008, 0.01, 0.012, 0.02), outlier_rate=0.1)
    err = np.linalg.norm(truth.apply(pts, rng) - pts, axis=-1)
    extent = np.linalg.norm(pts.max(1) - pts.min(1), axis=-1)
    fit = NoiseModel.from_errors(err, extent, np.ones((4000, 4), bool))
    np.testing.assert_allclose(fit.sigma_frac, truth.sigma_frac, rtol=0.12)
    # outliers jump 5-20 % of the extent; the few that land back under 5 % are counted as inliers
    assert 0.08 < fit.outlier_rate < 0.12


def test_noise_model_ignores_unlabelled_and_refuses_none():
    err = np.array([[1.0, 1.0, 1.0, 50.0]] * 10)
    lab = np.array([[True, True, True, False]] * 10)
    fit = NoiseModel.from_errors(err, np.full(10, 100.0), lab)
    assert fit.outlier_rate == 0.0
    import pytest

    from sitepose.errors import InputError

    with pytest.raises(InputError, match="no labelled"):
        NoiseModel.from_errors(err, np.full(10, 100.0), np.zeros((10, 4), bool))
