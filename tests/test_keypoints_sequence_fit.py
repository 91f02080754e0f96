import numpy as np
import pytest

from sitepose.core.camera import PinholeCamera
from sitepose.core.transforms import look_at
from sitepose.errors import InputError
from sitepose.io.machines import load_machine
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


def test_static_tracks_follow_each_machine_by_its_boom_foot_or_its_box():
    from sitepose.keypoints.sequence_fit import link_static_tracks

    rng = np.random.default_rng(0)
    a, b = np.array([60.0, 120.0]), np.array([180.0, 130.0])
    box_a, box_b = np.array([20.0, 70.0, 80.0, 70.0]), np.array([150.0, 80.0, 80.0, 70.0])
    feet, boxes = [], []
    for t in range(10):
        pts = [a + rng.normal(0, 1.5, 2)] + ([b + rng.normal(0, 1.5, 2)] if t % 3 else [])   # b missed at times
        bxs = [box_a + rng.normal(0, 2, 4)] + ([box_b + rng.normal(0, 2, 4)] if t % 3 else [])
        if t == 7:
            pts[0] = a + [45.0, -40.0]                   # a grossly wrong boom foot: the box still links it
        if t == 5:
            pts.append(np.array([120.0, 30.0]))          # one stray detection
            bxs.append(np.array([100.0, 0.0, 40.0, 40.0]))
        order = rng.permutation(len(pts))
        feet.append(np.array(pts)[order])
        boxes.append(np.array(bxs)[order])
    tracks = link_static_tracks(feet, boxes)
    assert sorted(len(tr) for tr in tracks) == [1, 6, 10]
    for tr in tracks:
        assert [t for t, _ in tr] == sorted({t for t, _ in tr})               # at most once per frame
        assert np.ptp(np.array([boxes[t][i] for t, i in tr]), axis=0).max() < 20.0
    assert len(link_static_tracks(feet, boxes, min_iou=1.01)) == 4   # without the box, the wrong foot splits off


def test_cli_predict_static_camera_writes_sequence_fits(tmp_path):
    import json

    from typer.testing import CliRunner

    from sitepose.cli.main import app
    from sitepose.keypoints.dataset import load_coco
    from sitepose.synthetic.images import SynthOptions, write_dataset

    write_dataset(tmp_path / "seq", 6, SynthOptions("lab", sequence_frames=6), seed=301, workers=1)
    r = load_coco(tmp_path / "seq")[0]
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps({"camera": r.camera, "world_from_camera": r.world_from_camera.tolist()}))
    out = tmp_path / "o.jsonl"
    runner = CliRunner()
    res = runner.invoke(app, ["keypoints", "predict", str(tmp_path / "seq" / "images"), "--out", str(out),
                              "--camera", str(cam), "--machine", r.annotations[0].machine, "--static-camera"])
    assert res.exit_code == 0, res.output
    rows = [json.loads(x) for x in (tmp_path / "o.sequence.jsonl").read_text().splitlines()]
    assert len({row["frame"] for row in rows}) == 6 and all(row["joints_m"] for row in rows)
    assert {row["track"] for row in rows} == {0}
    res = runner.invoke(app, ["keypoints", "predict", str(tmp_path / "seq" / "images"), "--out", str(out),
                              "--static-camera"])
    assert res.exit_code == 2 and "needs --camera" in res.output
