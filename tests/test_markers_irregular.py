"""Real-footage cases on scenes from the independent generator (tests/marker_world.py): irregular motion, jumps,
dropped frames, a restart after the arm was hidden, a 1 fps time-lapse folder, flips and the IPPE ambiguity."""

from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest
import yaml
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import marker_world as mw
from sitepose.cli.main import app
from sitepose.core.camera import PinholeCamera
from sitepose.io.results import read_jsonl
from sitepose.io.video import Frame
from sitepose.markers.angles import pnp_link_angle, resolve_pair, tag_pose_candidates
from sitepose.markers.rig import rig_from_dict
from sitepose.markers.track import MarkerTracker

runner = CliRunner()


def _track(world, poses, method, times=None, hidden=None, filter_kind=None):
    tracker = MarkerTracker(rig_from_dict(world.rig()), method, filter_kind=filter_kind)
    recs = []
    for i, a in enumerate(poses):
        t = i / 30.0 if times is None else times[i]
        if a is None:
            recs.append(tracker.process(Frame(i, t, None, error="dropped")))
            continue
        img, _ = mw.render(world, a, i, hidden=(hidden or {}).get(i, ()))
        recs.append(tracker.process(Frame(i, t, img)))
    return recs, tracker


def _errors(recs, poses):
    return np.array([[abs(r[f"{n}_abs_deg"] - a[k]) if r[f"{n}_abs_deg"] is not None else np.inf
                      for k, n in enumerate(mw.LINKS)] for r, a in zip(recs, poses, strict=True) if a is not None])


@pytest.mark.parametrize(("off_normal_deg", "method", "tol_deg"), [(0.0, "planar", 0.3), (20.0, "pnp", 1.0)])
def test_irregular_motion_every_frame_measured(off_normal_deg, method, tol_deg):
    world = mw.make_world(off_normal_deg, seed=3)
    poses = mw.random_poses(world, 10, 7)  # an independent pose every frame at 30 fps
    recs, tracker = _track(world, poses, method)
    err = _errors(recs, poses)
    assert np.all(err < tol_deg), err
    for r in recs:
        assert all(r[f"{n}_status"] in ("measured", "reacquired", "single") for n in mw.LINKS), r
    s = tracker.summary.to_dict()
    assert all(v == 1.0 for v in s["reported_rate"].values())
    json.dumps(recs, allow_nan=False)


def test_jumps_of_30_deg_between_frames_are_kept():
    world = mw.make_world(0.0, seed=4)
    cands = mw.random_poses(world, 60, 2)
    low, high = next((a, b) for a in cands for b in cands if np.all(np.abs(a - b) >= (15.0, 30.0, 30.0)))
    poses = [low, high] * 4  # every frame: at least 30 deg on the stick and the bucket, 15 on the boom
    recs, _ = _track(world, poses, "planar")
    assert np.all(_errors(recs, poses) < 0.3)
    assert recs[1]["boom_status"] == "reacquired" and recs[1]["links"]["boom"]["precise"]


def test_dropped_frames_then_measurement_not_prediction():
    world = mw.make_world(0.0, seed=5)
    poses = list(mw.random_poses(world, 6, 11))
    poses[2] = poses[3] = None  # two dropped frames (no image), the arm moved meanwhile
    times = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
    recs, tracker = _track(world, poses, "planar", times)
    assert recs[2]["boom_status"] == "predicted" and recs[2]["reason"] == "dropped"
    assert np.all(_errors(recs, poses) < 0.3)  # frames 4 and 5 are measured, whatever the prediction said
    assert recs[4]["boom_status"] in ("measured", "reacquired")
    assert tracker.summary.bad_frames == [2, 3]


def test_restart_after_the_arm_was_hidden():
    world = mw.make_world(0.0, seed=6)
    a, b = mw.random_poses(world, 2, 9)
    all_ids = tuple(t for ids in mw.IDS.values() for t in ids)
    poses = [a] * 3 + [a] * 20 + [b] * 2
    hidden = {i: all_ids for i in range(3, 23)}  # 20 frames (0.67 s > max_gap_s) without a tag
    recs, _ = _track(world, poses, "planar", hidden=hidden)
    assert recs[5]["boom_status"] == "predicted" and recs[22]["boom_status"] == "lost"
    assert recs[22]["boom_abs_deg"] is None and "no tag" in recs[22]["reason"]
    assert recs[23]["boom_status"] == "measured" and abs(recs[23]["boom_abs_deg"] - b[0]) < 0.3


def test_time_lapse_folder_at_1_fps(tmp_path):
    world = mw.make_world(0.0, seed=8)
    poses = mw.random_poses(world, 5, 13)
    folder = tmp_path / "lapse"
    folder.mkdir()
    for i, a in enumerate(poses):
        cv2.imwrite(str(folder / f"img_{i:04d}.png"), mw.render(world, a, i)[0])
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(world.rig(camera=False)))
    out = tmp_path / "lapse.jsonl"
    res = runner.invoke(app, ["markers", "track", str(folder), "--rig", str(rig), "--out", str(out), "--fps", "1"])
    assert res.exit_code == 0, res.output
    assert "link reported: boom 100.0 %, stick 100.0 %, bucket 100.0 %" in res.output
    recs = read_jsonl(out)
    assert [r["t_s"] for r in recs] == pytest.approx([0.0, 1.0, 2.0, 3.0, 4.0])
    assert np.all(_errors(recs, poses) < 0.3)
    rows = list(csv.DictReader((tmp_path / "lapse.csv").read_text().splitlines()))
    assert len(rows) == 5 and float(rows[3]["stick_abs_deg"]) == pytest.approx(recs[3]["stick_abs_deg"], abs=1e-4)
    assert rows[0]["clock"] == "stream" and rows[0]["reason"] == ""
    # --filter none: the measurements themselves.
    res = runner.invoke(app, ["markers", "track", str(folder), "--rig", str(rig), "--out", str(out), "--fps", "1",
                              "--filter", "none"])
    assert res.exit_code == 0, res.output
    raw = read_jsonl(out)
    assert all(r["boom_abs_deg"] == r["links"]["boom"]["raw_deg"] for r in raw)
    res = runner.invoke(app, ["markers", "track", str(folder), "--rig", str(rig), "--out", str(out),
                              "--filter", "median"])
    assert res.exit_code == 2 and "--filter" in res.output


def test_link_direction_is_the_tag_order_and_edge_on_planes_give_none():
    cam = PinholeCamera(1000.0, 1000.0, 640.0, 360.0, 1280, 720)
    h = 0.08
    pose_a = tag_pose_candidates(cam.project(np.array([[-1 - h, h, 6], [-1 + h, h, 6], [-1 + h, -h, 6],
                                                       [-1 - h, -h, 6]])), cam, 2 * h)[0]
    pose_b = tag_pose_candidates(cam.project(np.array([[1 - h, -1 + h, 6], [1 + h, -1 + h, 6], [1 + h, -1 - h, 6],
                                                       [1 - h, -1 - h, 6]])), cam, 2 * h)[0]
    centres = [cam.project(np.array([-1.0, 0, 6])), cam.project(np.array([1.0, -1.0, 6]))]
    up, fwd, n = np.array([0.0, -1, 0]), np.array([1.0, 0, 0]), np.array([0.0, 0, 1])
    ab = pnp_link_angle([pose_a, pose_b], centres, cam, n, up, fwd)
    ba = pnp_link_angle([pose_b, pose_a], centres[::-1], cam, n, up, fwd)
    assert np.degrees(ab) == pytest.approx(np.degrees(np.arctan2(1, 2)), abs=0.01)
    assert np.degrees(ba) == pytest.approx(np.degrees(ab) - 180.0, abs=0.01)  # the other order: the other way
    # A normal lying in the image plane: the rays meet the plane behind the camera or never; no angle.
    assert pnp_link_angle([pose_a, pose_b], centres, cam, np.array([1.0, 0, 0]), up, fwd) is None


def test_ippe_ambiguity_resolved_by_the_pair():
    """Long lens (a near-affine view, the worst case), tags tilted 20 deg, 0.25 px corner noise: the
    lower-reprojection IPPE solution of a single tag is the wrong one for about a third of the tags; the pair's
    shared plane and axis pick the right one for all but a few in a hundred."""
    cam = PinholeCamera(4000.0, 4000.0, 640.0, 360.0, 1280, 720)
    rot = cv2.Rodrigues(np.array([0.15, np.radians(20.0), 0.0]))[0]
    true_n = rot[:, 2]
    h = 0.08
    local = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
    centres = [np.array([-0.5, 0.0, 20.0])]
    centres.append(centres[0] + rot @ np.array([1.0, -0.1, 0.0]))  # the pair's second tag, in the same plane
    rng = np.random.default_rng(0)
    naive_wrong = ours_wrong = 0
    for _ in range(60):
        cands = []
        for c in centres:
            px = cam.project(local @ rot.T + c)
            cands.append(tag_pose_candidates(px + rng.normal(0, 0.25, px.shape), cam, 2 * h))
        naive_wrong += sum(np.degrees(np.arccos(np.clip(c[0].normal @ true_n, -1, 1))) > 10 for c in cands)
        (pa, pb), _, _ = resolve_pair(*cands)
        ours_wrong += sum(np.degrees(np.arccos(np.clip(p.normal @ true_n, -1, 1))) > 10 for p in (pa, pb))
    assert naive_wrong >= 30 and ours_wrong <= 3


@settings(max_examples=40)
@given(yaw=st.floats(-50, 50), pitch=st.floats(-25, 25), dist=st.floats(3.0, 12.0), f=st.floats(600, 3000),
       along=st.floats(0.6, 1.5), incl=st.floats(-80, 80))
def test_pair_resolution_exact_corners_hypothesis(yaw, pitch, dist, f, along, incl):
    """Exact corners of a coplanar pair, any tilt, any lens, any direction of the pair's axis: the pair's pick is
    the true plane for both tags."""
    cam = PinholeCamera(f, f, 640.0, 360.0, 1280, 720)
    rot = cv2.Rodrigues(np.array([0.0, np.radians(yaw), 0.0]))[0] @ cv2.Rodrigues(
        np.array([np.radians(pitch), 0.0, 0.0]))[0]
    h = 0.08
    local = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
    a = np.radians(incl)
    c0 = np.array([0.0, 0.0, dist]) - rot @ np.array([along / 2 * np.cos(a), -along / 2 * np.sin(a), 0.0])
    c1 = c0 + rot @ np.array([along * np.cos(a), -along * np.sin(a), 0.0])
    pts = [cam.project(local @ rot.T + c) for c in (c0, c1)]
    assume(all(np.all((p > 0) & (p < [1280, 720])) for p in pts))
    cands = [tag_pose_candidates(p, cam, 2 * h) for p in pts]
    (pa, pb), _, _ = resolve_pair(*cands)
    for p in (pa, pb):
        assert np.degrees(np.arccos(np.clip(p.normal @ rot[:, 2], -1, 1))) < 1.0


def test_face_on_pair_gives_finite_poses():
    """A pair seen exactly face-on (IPPE's two solutions coincide, OpenCV returns NaN): finite, true poses."""
    cam = PinholeCamera(601.0, 601.0, 640.0, 360.0, 1280, 720)
    h = 0.08
    local = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
    cands = [tag_pose_candidates(cam.project(local + [x, 0.0, 5.0]), cam, 2 * h) for x in (-0.375, 0.375)]
    assert all(cands)
    (pa, pb), _, _ = resolve_pair(*cands)
    for p in (pa, pb):
        assert np.all(np.isfinite(p.translation_m)) and p.normal @ [0, 0, 1] > np.cos(np.radians(1.0))


def test_full_scans_find_blurred_then_read_in_windows_same_corners():
    """A full scan finds the tags in a blurred copy and reads them in windows of the original: the corners of a
    plain full-frame scan (to the window read's precision), no plain scan while every rig tag is found."""
    from sitepose.markers.detect import TagDetector
    from sitepose.markers.track import RoiDetector

    world = mw.make_world(0.0, seed=21)
    rig = rig_from_dict(world.rig())
    plain = TagDetector(rig.detector)
    roi = RoiDetector(TagDetector(rig.detector), set(rig.tag_ids))
    for i, a in enumerate(mw.random_poses(world, 6, 22)):   # independent poses: every frame needs a full scan
        gray = cv2.cvtColor(mw.render(world, a, i)[0], cv2.COLOR_BGR2GRAY)
        ours, ref = roi.detect(gray), plain.detect(gray)
        assert [d.tag_id for d in ours] == [d.tag_id for d in ref] == sorted(rig.tag_ids)
        for d, r in zip(ours, ref, strict=True):
            assert np.abs(d.corners_px - r.corners_px).max() < 0.1
    assert roi.full_scans == 6 and roi.plain_scans == 0


def test_a_tag_the_blurred_search_misses_gets_a_plain_scan(monkeypatch):
    from sitepose.markers.detect import TagDetector
    from sitepose.markers.track import RoiDetector

    world = mw.make_world(0.0, seed=21)
    rig = rig_from_dict(world.rig())
    roi = RoiDetector(TagDetector(rig.detector), set(rig.tag_ids), full_scan_every=1)
    finder = roi._finder
    real = finder.detect
    monkeypatch.setattr(finder, "detect", lambda g: [d for d in real(g) if d.tag_id != 3])   # as if too small
    gray = cv2.cvtColor(mw.render(world, (30.0, -60.0, -30.0), 0)[0], cv2.COLOR_BGR2GRAY)
    assert 3 in {d.tag_id for d in roi.detect(gray)} and roi.plain_scans == 1   # the first scan is plain
    for _ in range(RoiDetector.PLAIN_SCAN_EVERY + 1):
        roi.detect(gray)
    # Tag 3 was found by the plain scan, not by the blurred search: every full scan after it is plain too.
    assert roi.plain_scans == RoiDetector.PLAIN_SCAN_EVERY + 2


def test_windows_back_off_while_tags_jump_between_frames(monkeypatch):
    from sitepose.markers.detect import TagDetector
    from sitepose.markers.track import RoiDetector

    world = mw.make_world(0.0, seed=21)
    rig = rig_from_dict(world.rig())
    roi = RoiDetector(TagDetector(rig.detector), set(rig.tag_ids), full_scan_every=10)
    tries = []
    real = roi._read_windows
    monkeypatch.setattr(roi, "_read_windows", lambda g, d, m, mm: tries.append(m) or real(g, d, m, mm))
    for i, a in enumerate(mw.random_poses(world, 12, 5)):
        roi.detect(cv2.cvtColor(mw.render(world, a, i)[0], cv2.COLOR_BGR2GRAY))
    # Tracking windows (margin 1.0) were tried on frames 1, 3 and 7 only: after k misses, 2**k - 1 frames skip them.
    assert tries.count(1.0) == 3 and roi.full_scans == 12


def test_real_photos_with_known_turns_no_wrong_solution_and_no_worse_than_pupil_apriltags():
    """Fifteen real photographs of one tag turned on a stand by -70..70 deg (lib-dt-apriltags' rotation set):
    sitepose's per-tag pose (IPPE, LM-refined, lower reprojection) never takes the wrong planar solution, and its
    rotation error against the turntable is no worse than pupil-apriltags' own ``estimate_tag_pose``."""
    import apriltag_rotation as ar
    from sitepose.markers.detect import DetectorConfig, TagDetector

    cam = ar.camera()
    ours_det = TagDetector(DetectorConfig(quad_decimate=1.0))
    pupil_wrapper = TagDetector(DetectorConfig(backend="pupil", quad_decimate=1.0))   # keeps the families alive
    pupil = pupil_wrapper._impl._det
    angles, ours, theirs = [], [], []
    for a, gray in ar.photos():
        (d,) = [x for x in ours_det.detect(gray) if x.tag_id == ar.TAG_ID]
        ours.append(tag_pose_candidates(d.corners_px, cam, ar.TAG_SIZE_M, refine=True)[0].rotation)
        (p,) = [x for x in pupil.detect(gray, estimate_tag_pose=True, tag_size=ar.TAG_SIZE_M,
                                        camera_params=(cam.fx, cam.fy, cam.cx + 0.5, cam.cy + 0.5))
                if x.tag_id == ar.TAG_ID]
        theirs.append(np.asarray(p.pose_R))
        angles.append(a)
    assert len(angles) == 15
    e_ours = ar.turntable_errors_deg(np.array(ours), np.array(angles))
    e_pupil = ar.turntable_errors_deg(np.array(theirs), np.array(angles))
    assert e_ours.max() < ar.WRONG_SOLUTION_DEG
    assert e_ours.mean() <= e_pupil.mean() and e_ours.mean() < 2.5
