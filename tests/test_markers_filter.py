"""The constant-velocity Kalman filter: noise reduction, ramps, outliers, dropouts."""

from __future__ import annotations

import numpy as np

from sitepose.markers.filter import AngleFilter


def _run(f, t, z, sigma):
    return [f.step(ti, zi, sigma) for ti, zi in zip(t, z, strict=True)]


def test_static_noise_is_reduced_and_ramp_followed():
    rng = np.random.default_rng(0)
    t = np.arange(200) / 30.0
    sigma = np.radians(0.3)
    truth = np.radians(20.0) + 0.3 * t  # 0.3 rad/s ramp
    z = truth + rng.normal(0, sigma, t.size)
    steps = _run(AngleFilter(accel_sigma_rad_s2=np.radians(10.0)), t, z, sigma)
    est = np.array([s.angle_rad for s in steps])
    assert all(s.status == "measured" for s in steps)
    raw_err = np.abs(z - truth)[50:].mean()
    assert np.abs(est - truth)[50:].mean() < 0.7 * raw_err
    assert abs(steps[-1].rate_rad_s - 0.3) < 0.05


def test_outlier_rejected_then_reset_when_persistent():
    t = np.arange(40) / 30.0
    z = np.full(t.size, 0.5)
    z[10] = 0.9  # one glitch
    z[20:] = 1.2  # a real jump (the arm moved while occluded)
    steps = _run(AngleFilter(reset_after=3), t, z, np.radians(0.2))
    assert steps[10].status == "outlier" and abs(steps[10].angle_rad - 0.5) < 1e-3
    # Two consecutive measurements that agree re-acquire at once (not after reset_after rejections).
    assert [s.status for s in steps[20:22]] == ["outlier", "reacquired"]
    assert abs(steps[-1].angle_rad - 1.2) < 1e-3


def test_dropout_predicts_then_loses_the_link():
    f = AngleFilter(max_gap_s=0.2)
    t = np.arange(30) / 30.0
    z = [0.1 + 0.2 * ti if i < 10 else None for i, ti in enumerate(t)]
    steps = _run(f, t, z, np.radians(0.2))
    assert steps[11].status == "predicted"
    assert abs(steps[11].angle_rad - (0.1 + 0.2 * t[11])) < 0.01
    assert steps[-1].status == "lost" and steps[-1].angle_rad is None
    assert f.step(2.0, 0.7, 0.01).status == "measured"


def test_disabled_filter_passes_through():
    f = AngleFilter(enabled=False)
    assert f.step(0.0, 0.3, 0.01).angle_rad == 0.3
    assert f.step(0.1, None, 0.01).status == "lost"


def test_precise_measurement_reacquires_at_once_weak_one_needs_a_second():
    t = np.arange(12) / 30.0
    f = AngleFilter()
    for ti in t[:6]:
        f.step(ti, 0.5, np.radians(0.15), precise=True)
    # A precise measurement 0.1 rad (5.7 deg) away, as after dropped frames: taken, not the prediction.
    s = f.step(t[6], 0.6, np.radians(0.15), precise=True)
    assert s.status == "reacquired" and s.angle_rad == 0.6
    # Weak ones far away: the first is an outlier, the second agreeing with it re-acquires.
    assert f.step(t[7], 0.9, np.radians(0.6)).status == "outlier"
    s = f.step(t[8], 0.905, np.radians(0.6))
    assert s.status == "reacquired" and s.angle_rad == 0.905
    # A precise measurement within 3 sigma of the prediction is folded in (smoothing kept on smooth motion).
    s = f.step(t[9], 0.905 + 1e-4, np.radians(0.15), precise=True)
    assert s.status == "measured"
