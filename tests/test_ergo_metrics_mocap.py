"""MPJPE / PA-MPJPE / per-activity tables; 48-marker MoCap conversion, COCO-style JSON and its loader."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from sitepose.cli.main import app
from sitepose.core.camera import PinholeCamera
from sitepose.core.transforms import look_at
from sitepose.ergonomics.metrics import ergo_tables, mpjpe_mm, pa_mpjpe_mm, parameter_differences, procrustes_align
from sitepose.ergonomics.mocap import (
    MARKERS,
    joints_from_markers,
    load_coco3d,
    markers_from_joints,
    read_marker_csv,
    to_coco3d,
    write_marker_csv,
)
from sitepose.ergonomics.scoring import score_joints
from sitepose.errors import InputError
from sitepose.synthetic.workers import activity_motion

runner = CliRunner()


def _motion(n=10, name="shoveling"):
    return activity_motion(name, n, rng=1)


def test_mpjpe_of_a_known_offset_and_root_alignment():
    gt = _motion().joints_m
    shifted = gt + np.array([0.03, 0.0, 0.04])  # 50 mm everywhere
    np.testing.assert_allclose(mpjpe_mm(shifted, gt, root_relative=False), 50.0, atol=1e-9)
    np.testing.assert_allclose(mpjpe_mm(shifted, gt), 0.0, atol=1e-9)
    pred = gt.copy()
    pred[:, 0] += np.array([0.0, 0.018, 0.0])  # one of 18 joints 18 mm off
    np.testing.assert_allclose(mpjpe_mm(pred, gt, root_relative=False), 1.0, atol=1e-9)


def test_pa_mpjpe_removes_similarity_transforms_only():
    gt = _motion().joints_m
    c, s = np.cos(0.9), np.sin(0.9)
    r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    pred = 1.3 * gt @ r.T + np.array([1.0, 2.0, -0.5])
    np.testing.assert_allclose(pa_mpjpe_mm(pred, gt), 0.0, atol=1e-7)
    np.testing.assert_allclose(procrustes_align(pred, gt), gt, atol=1e-9)
    noisy = gt + np.random.default_rng(0).normal(0, 0.02, gt.shape)
    assert np.all(pa_mpjpe_mm(noisy, gt) <= mpjpe_mm(noisy, gt, root_relative=False) + 1e-9)
    with pytest.raises(InputError, match="equal shapes"):
        mpjpe_mm(gt[:, :17], gt)


def test_parameter_differences_mean_std_per_group():
    d = parameter_differences({"a": np.array([1.0, 3.0, 10.0])}, {"a": np.array([0.0, 0.0, 0.0])},
                              np.array(["x", "x", "y"]))
    assert d["x"]["a"]["mean"] == 2.0 and d["x"]["a"]["std"] == 1.0 and d["y"]["a"]["mean"] == 10.0
    assert d["all"]["a"]["n"] == 3


def test_tables_layout_and_zero_for_identical_input():
    m = _motion(8)
    s = score_joints(m.joints_m)
    t = ergo_tables(m.joints_m, m.joints_m, s, s, [m.activity] * 8)
    assert [r["activity"] for r in t["table8"]] == ["shoveling", "all"]
    assert t["table8"][-1]["mpjpe_mm"] == 0.0 and t["table11"][-1]["reba"] == 0.0
    assert set(t["table9"][0]) >= {"activity", "trunk_flexion_deg", "wrist_flexion_deg"}


def test_markers_to_joints_round_trip_and_noise():
    m = _motion(12)
    mk = markers_from_joints(m.joints_m)
    assert mk.shape == (12, 48, 3) and len(set(MARKERS)) == 48
    np.testing.assert_allclose(joints_from_markers(mk), m.joints_m, atol=1e-9)
    noisy = markers_from_joints(m.joints_m, rng=0, noise_m=0.005)
    err = mpjpe_mm(joints_from_markers(noisy), m.joints_m, root_relative=False).mean()
    assert 1.0 < err < 15.0


def test_marker_csv_round_trip_and_errors(tmp_path):
    mk = markers_from_joints(_motion(4).joints_m)
    path = write_marker_csv(tmp_path / "m.csv", mk)
    np.testing.assert_allclose(read_marker_csv(path), mk, atol=1e-6)
    bad = tmp_path / "bad.csv"
    bad.write_text("frame,LFHD_x,LFHD_y,LFHD_z\n0,1,2,3\n")
    with pytest.raises(InputError, match="missing markers"):
        read_marker_csv(bad)


def test_coco3d_projection_and_loader(tmp_path):
    m = _motion(5)
    cam = PinholeCamera.from_fov(640, 480, 60)
    pose = look_at([4.0, 0.5, 1.4], [0.0, 0.0, 0.9])
    doc = to_coco3d(m.joints_m, cam, pose)
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc))
    c = load_coco3d(path)
    assert c.keypoints_cam_m.shape == (5, 18, 3) and c.K.shape == (5, 3, 3)
    # keypoints_img is the pinhole projection of keypoints_cam with the stored intrinsics
    k = c.keypoints_cam_m
    uv = np.stack([c.K[:, 0, 0, None] * k[..., 0] / k[..., 2] + c.K[:, 0, 2, None],
                   c.K[:, 1, 1, None] * k[..., 1] / k[..., 2] + c.K[:, 1, 2, None]], -1)
    np.testing.assert_allclose(uv, c.keypoints_img_px, atol=1e-3)
    # and keypoints_cam maps back to the world joints
    np.testing.assert_allclose(pose.apply(k), m.joints_m, atol=1e-5)
    path.write_text(json.dumps({"images": [], "annotations": [{"id": 0, "image_id": 0, "keypoints_cam": [[0, 0]]}]}))
    with pytest.raises(InputError, match="18 x 3"):
        load_coco3d(path)


def test_cli_mocap_and_evaluate(tmp_path):
    m = _motion(6)
    csv = write_marker_csv(tmp_path / "m.csv", markers_from_joints(m.joints_m))
    out, poses = tmp_path / "coco.json", tmp_path / "poses.json"
    res = runner.invoke(app, ["ergo", "mocap", str(csv), "--out", str(out), "--poses", str(poses)])
    assert res.exit_code == 0, res.output
    assert len(load_coco3d(out).file_names) == 6
    gt = tmp_path / "gt.json"
    assert runner.invoke(app, ["ergo", "synth", "kneeling", "--out", str(gt), "--frames", "5"]).exit_code == 0
    pred = tmp_path / "pred.json"
    assert runner.invoke(app, ["ergo", "synth", "kneeling", "--out", str(pred), "--frames", "5",
                               "--noise-mm", "20"]).exit_code == 0
    ev = tmp_path / "eval.json"
    res = runner.invoke(app, ["ergo", "evaluate", str(pred), str(gt), "--out", str(ev)])
    assert res.exit_code == 0, res.output
    t = json.loads(ev.read_text())
    assert t["matched"] == 5 and 10 < t["table8"][-1]["mpjpe_mm"] < 60
    res = runner.invoke(app, ["ergo", "evaluate", str(pred), str(tmp_path / "none.json")])
    assert res.exit_code == 2 and "no such file" in res.output


def test_pa_mpjpe_skips_joints_not_seen():
    """A joint not seen (NaN) takes no part: the error is that of the other joints, the same as without it."""
    rng = np.random.default_rng(4)
    gt = rng.normal(size=(2, 18, 3))
    pred = gt * 1.3 + rng.normal(scale=0.01, size=gt.shape)
    holed = pred.copy()
    holed[:, 5] = np.nan
    keep = [j for j in range(18) if j != 5]
    got = pa_mpjpe_mm(holed, gt)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, pa_mpjpe_mm(pred[:, keep], gt[:, keep]), rtol=1e-9)
