import numpy as np
import pytest

from sitepose.core.camera import PinholeCamera
from sitepose.core.machines import load_machine
from sitepose.core.transforms import look_at
from sitepose.errors import InputError
from sitepose.keypoints.kinematic_fit import fit_excavator, keypoints_world
from sitepose.keypoints.sequence_fit import fit_static_sequence

G = load_machine("midsize-20t")


def _sequence(n=24, seed=0):
    """A machine standing at a fixed place, its arm moving monotonically, seen by a fixed camera 10 m away."""
    rng = np.random.default_rng(seed)
    pos = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), 0.0])
    lo, hi = np.asarray(G.limits.lower_rad), np.asarray(G.limits.upper_rad)
    a, b = lo + 0.3 * (hi - lo), lo + 0.7 * (hi - lo)
    t = np.linspace(0, 1, n)[:, None]
    q = a + (b - a) * t
    heading = np.radians(40) + np.radians(50) * t[:, 0]
    kw = np.stack([keypoints_world(G, h, qq[1:], pos) for h, qq in zip(heading, q, strict=True)])
    wfc = look_at([2.0, -10.0, 3.0], kw.reshape(-1, 3).mean(0))
    cam = PinholeCamera.from_fov(1024, 1024, 60)
    uv = np.stack([cam.project(wfc.inverse().apply(k)) for k in kw])
    return pos, kw, wfc, cam, uv


def test_exact_keypoints_give_exact_poses_and_position():
    pos, kw, wfc, cam, uv = _sequence()
    for window in (1, 5):
        fits = fit_static_sequence(uv, cam, wfc, G, median_window=window)
        assert all(f.success for f in fits)
        np.testing.assert_allclose(fits[0].position_m, pos, atol=1e-4)
        np.testing.assert_allclose(np.stack([f.keypoints_world_m for f in fits]), kw, atol=1e-3)


def test_shared_position_and_median_beat_per_frame_fits_on_noisy_keypoints():
    rng = np.random.default_rng(3)
    per_frame, static, pos_err = [], [], []
    for seed in range(3):
        pos, kw, wfc, cam, uv = _sequence(seed=seed)
        noisy = uv + rng.normal(0, 2.0, uv.shape)
        bad = rng.choice(len(uv), 4, replace=False)
        noisy[bad, 3] += rng.normal(0, 40, (4, 2))             # gross bucket-tip errors in a few frames
        fits = fit_static_sequence(noisy, cam, wfc, G)
        static += [np.linalg.norm(f.keypoints_world_m - k, axis=1).mean() for f, k in zip(fits, kw, strict=True)]
        pos_err.append(np.linalg.norm(fits[0].position_m - pos))
        for u, k in zip(noisy, kw, strict=True):
            f = fit_excavator(u, cam, wfc, G)
            per_frame.append(np.linalg.norm(f.keypoints_world_m - k, axis=1).mean())
    assert np.mean(static) < 0.8 * np.mean(per_frame)
    assert max(pos_err) < 0.15


def test_frames_without_keypoints_and_bad_window():
    _, _, wfc, cam, uv = _sequence(n=9)
    uv = uv.copy()
    uv[4, 1:] = np.nan
    fits = fit_static_sequence(uv, cam, wfc, G, median_window=3)
    assert not fits[4].success and "usable" in fits[4].reason
    assert sum(f.success for f in fits) == 8
    with pytest.raises(InputError, match="median_window"):
        fit_static_sequence(uv, cam, wfc, G, median_window=4)
    with pytest.raises(InputError, match="points_px"):
        fit_static_sequence(uv[:, :3], cam, wfc, G)
