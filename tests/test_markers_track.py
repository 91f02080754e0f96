"""Tracking streams and the CLI: records, nulls, bad input in one line, overlay, ground calibration."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from sitepose.cli.main import app
from sitepose.core.kinematics import forward_kinematics, relative_from_absolute
from sitepose.io.machines import load_machine
from sitepose.io.results import read_jsonl
from sitepose.io.video import ListSource
from sitepose.markers.kinematics import calibrate_ground, pins_from_inclinations
from sitepose.markers.rig import rig_from_dict
from sitepose.markers.track import MarkerTracker
from sitepose.synthetic.marker_scene import (
    MarkerLayout,
    make_marker_scene,
    render_marker_frame,
    scene_rig_dict,
    sweep_inclinations_deg,
)

runner = CliRunner()
CENTER = (30.0, -60.0, -30.0)


@pytest.fixture(scope="module")
def scene():
    return make_marker_scene(rng=0, width_px=960, height_px=540, distance_m=4.5,
                             layout=MarkerLayout(bucket_ids=(4, 5)), aim_inclinations_deg=CENTER)


def _tip_z(incl_deg):
    q = np.concatenate([[0.0], relative_from_absolute(np.radians(incl_deg))])
    return forward_kinematics(load_machine("midsize-20t"), q)[3, 2]


def test_tracker_records_and_nulls(scene):
    truth, _ = sweep_inclinations_deg(8, 30.0, CENTER, (4, 4, 4))
    images = [render_marker_frame(scene, a, rng=i).image for i, a in enumerate(truth)]
    images[3] = None  # an unreadable frame
    images[5] = np.full_like(images[0], 128)  # a frame without tags
    tracker = MarkerTracker(rig_from_dict(scene_rig_dict(scene)), "pnp")
    recs = [tracker.process(f) for f in ListSource(images)]
    # An unreadable frame and a frame without tags: the best value available is the prediction, so marked.
    assert recs[3]["boom_status"] == "predicted" and recs[3]["quality"] == "none" and recs[3]["error"]
    assert recs[3]["reason"] and abs(recs[3]["boom_abs_deg"] - truth[3, 0]) < 1.0
    assert recs[5]["boom_status"] == "predicted" and recs[5]["links"]["boom"]["filter"] == "predicted"
    assert recs[5]["pins_m"] is not None  # the prediction carries the pins through the dropout
    for i in (0, 1, 2, 4, 6, 7):
        r = recs[i]
        assert r["quality"] == "good"
        for k, name in enumerate(("boom", "stick", "bucket")):
            assert abs(r[f"{name}_abs_deg"] - truth[i, k]) < 0.3 and r[f"{name}_status"] == "measured"
        assert r["stick_rel_deg"] == pytest.approx(r["stick_abs_deg"] - r["boom_abs_deg"]) and r["reason"] is None
        assert r["tip_m"] == r["pins_m"]["bucket_tip"] and r["clock"] == "stream"
        assert all(t["reproj_px"] < 0.5 for t in r["tags"])
        assert abs(r["pins_m"]["bucket_tip"][2] - _tip_z(truth[i])) < 0.05
        assert r["tip_point"] == "bucket_tip" and {t["id"] for t in r["tags"]} == set(range(6))
    json.dumps(recs, allow_nan=False)
    s = tracker.summary.to_dict(tracker.rig)
    assert s["frames"] == 8 and s["frames_with_image"] == 7
    assert s["detection_rate"]["boom"] == pytest.approx(6 / 7) and s["tags_never_seen"] == {}
    assert s["reported_rate"]["boom"] == 1.0 and s["status_counts"]["boom"] == {"measured": 6, "predicted": 2}
    assert s["detector"]["backend"] == "apriltag" and s["detector"]["package"] == "apriltag-python"


def test_pins_and_calibration_helpers():
    g = load_machine("midsize-20t")
    pins, tip = pins_from_inclinations(g, np.radians(30), np.radians(-60))
    assert tip == "stick_bucket" and "bucket_tip" not in pins
    q = np.radians([0, 30, -90, 0])
    np.testing.assert_allclose(pins["stick_bucket"], forward_kinematics(g, q)[2])
    cal = calibrate_ground([1.0, 1.02, 0.98, None], surface_height_m=0.5, point="stick_bucket")
    assert cal.base_height_m == pytest.approx(-0.5) and cal.depth_below_m(0.7) == pytest.approx(0.3)


@pytest.fixture(scope="module")
def folder(tmp_path_factory, scene):
    root = tmp_path_factory.mktemp("markers")
    frames = root / "frames"
    frames.mkdir()
    truth, _ = sweep_inclinations_deg(6, 30.0, CENTER, (3, 3, 3))
    video = cv2.VideoWriter(str(root / "clip.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (960, 540))
    for i, a in enumerate(truth):
        image = render_marker_frame(scene, a, rng=i).image
        cv2.imwrite(str(frames / f"f{i:03d}.png"), image)
        video.write(image)
    video.release()
    (frames / "f002.png").write_bytes(b"not a png")
    rig = root / "rig.yaml"
    rig.write_text(yaml.safe_dump(scene_rig_dict(scene)))
    return root, truth


def test_cli_track_folder_with_overlay(folder):
    root, truth = folder
    out = root / "out.jsonl"
    res = runner.invoke(app, ["markers", "track", str(root / "frames"), "--rig", str(root / "rig.yaml"),
                              "--out", str(out), "--method", "pnp", "--overlay", str(root / "ov.mp4"),
                              "--fps", "30"])
    assert res.exit_code == 0, res.output
    assert "6 frames" in res.output and "unreadable" in res.output
    recs = read_jsonl(out)
    assert len(recs) == 6 and recs[2]["boom_status"] == "predicted" and "cannot decode" in recs[2]["error"]
    assert abs(recs[4]["stick_abs_deg"] - truth[4, 1]) < 0.3
    summary = json.loads((root / "out.summary.json").read_text())
    assert summary["frames"] == 6 and summary["detection_rate"]["stick"] == 1.0
    cap = cv2.VideoCapture(str(root / "ov.mp4"))
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 5


def test_cli_track_video_file(folder):
    root, truth = folder
    out = root / "clip.jsonl"
    res = runner.invoke(app, ["markers", "track", str(root / "clip.avi"), "--rig", str(root / "rig.yaml"),
                              "--out", str(out), "--max-frames", "4"])
    assert res.exit_code == 0, res.output
    recs = read_jsonl(out)
    assert [r["frame"] for r in recs] == [0, 1, 2, 3]
    assert recs[1]["t_s"] == pytest.approx(1 / 30)
    assert all(abs(r["boom_abs_deg"] - truth[r["frame"], 0]) < 0.3 for r in recs)
    # The rig file picks the binding; the summary names it.
    rig = yaml.safe_load((root / "rig.yaml").read_text())
    rig["detector"] = {**rig.get("detector", {}), "backend": "pupil"}
    (root / "rig_pupil.yaml").write_text(yaml.safe_dump(rig))
    res = runner.invoke(app, ["markers", "track", str(root / "clip.avi"), "--rig", str(root / "rig_pupil.yaml"),
                              "--out", str(root / "pupil.jsonl"), "--max-frames", "4"])
    assert res.exit_code == 0, res.output
    pupil = read_jsonl(root / "pupil.jsonl")
    assert all(abs(a["boom_abs_deg"] - b["boom_abs_deg"]) < 0.1 for a, b in zip(recs, pupil, strict=True))
    summary = json.loads((root / "pupil.summary.json").read_text())
    assert summary["detector"]["backend"] == "pupil" and summary["detector"]["package"] == "pupil-apriltags"


def test_cli_bad_inputs_one_line(folder, tmp_path):
    root, _ = folder
    bad_video = tmp_path / "broken.mp4"
    bad_video.write_bytes(b"\x00" * 100)
    res = runner.invoke(app, ["markers", "track", str(bad_video), "--rig", str(root / "rig.yaml"),
                              "--out", str(tmp_path / "o.jsonl")])
    assert res.exit_code == 2 and res.output.count("\n") == 1 and "broken.mp4" in res.output
    rig = yaml.safe_load((root / "rig.yaml").read_text())
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text(yaml.safe_dump({**rig, "tag_sise": 1}))
    res = runner.invoke(app, ["markers", "track", str(root / "frames"), "--rig", str(wrong),
                              "--out", str(tmp_path / "o.jsonl")])
    assert res.exit_code == 2 and res.output.count("\n") == 1 and "tag_sise" in res.output
    nocam = tmp_path / "nocam.yaml"
    nocam.write_text(yaml.safe_dump({k: v for k, v in rig.items() if k != "camera"}))
    res = runner.invoke(app, ["markers", "track", str(root / "frames"), "--rig", str(nocam), "--method", "pnp",
                              "--out", str(tmp_path / "o.jsonl")])
    assert res.exit_code == 2 and "intrinsics" in res.output
    ghost = tmp_path / "ghost.yaml"
    ghost.write_text(yaml.safe_dump({**rig, "links": {**rig["links"], "stick": {"tags": [2, 77]}}}))
    res = runner.invoke(app, ["markers", "track", str(root / "frames"), "--rig", str(ghost),
                              "--out", str(tmp_path / "g.jsonl")])
    assert res.exit_code == 0
    lines = [ln for ln in res.output.splitlines() if "77" in ln]
    assert lines == ["warning: tag 77 (stick) never appeared in 6 frames"]
    recs = read_jsonl(tmp_path / "g.jsonl")
    assert recs[0]["links"]["stick"]["measured"] == "single"


def test_cli_calibrate_ground_then_depth(folder, scene, tmp_path):
    root, truth = folder
    cal = tmp_path / "ground.json"
    res = runner.invoke(app, ["markers", "calibrate-ground", str(root / "frames"), "--rig", str(root / "rig.yaml"),
                              "--out", str(cal), "--frame", "0", "--frames", "1", "--surface-height-m", "0.3"])
    assert res.exit_code == 0, res.output
    data = json.loads(cal.read_text())
    assert data["point"] == "bucket_tip"
    assert data["base_height_m"] == pytest.approx(0.3 - _tip_z(truth[0]), abs=0.03)
    out = tmp_path / "t.jsonl"
    res = runner.invoke(app, ["markers", "track", str(root / "frames"), "--rig", str(root / "rig.yaml"),
                              "--out", str(out), "--ground", str(cal)])
    assert res.exit_code == 0, res.output
    recs = read_jsonl(out)
    assert abs(recs[0]["tip_depth_m"]) < 0.02
    assert recs[5]["tip_depth_m"] == pytest.approx(_tip_z(truth[0]) - _tip_z(truth[5]), abs=0.03)
    res = runner.invoke(app, ["markers", "track", str(root / "frames"), "--rig", str(root / "rig.yaml"),
                              "--out", str(out), "--ground", str(tmp_path / "nope.json")])
    assert res.exit_code == 2 and "nope.json" in res.output


def test_kinematic_equivalency_offset_applied():
    # Tags mounted 5 deg above the boom's pin line: the rig's offset of -5 deg restores the pin-line angle.
    scene = make_marker_scene(rng=0, width_px=960, height_px=540, distance_m=4.5,
                              layout=MarkerLayout(marker_tilt_deg=(5.0, 0.0, 0.0)), aim_inclinations_deg=CENTER)
    rig = scene_rig_dict(scene)
    image = render_marker_frame(scene, CENTER, rng=0).image
    plain = MarkerTracker(rig_from_dict(rig), "pnp").process(next(iter(ListSource([image]))))
    rig["links"]["boom"]["offset_deg"] = -5.0
    fixed = MarkerTracker(rig_from_dict(rig), "pnp").process(next(iter(ListSource([image]))))
    assert plain["boom_abs_deg"] == pytest.approx(35.0, abs=0.2)
    assert fixed["boom_abs_deg"] == pytest.approx(30.0, abs=0.2)
    assert fixed["links"]["boom"]["raw_deg"] == pytest.approx(fixed["boom_abs_deg"], abs=0.2)
    q = np.radians([0.0, 30.0, -90.0, 0.0])
    np.testing.assert_allclose(fixed["pins_m"]["stick_bucket"], forward_kinematics(load_machine("midsize-20t"), q)[2],
                               atol=0.03)
