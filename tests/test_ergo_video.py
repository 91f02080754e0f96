"""Video pipeline: a fake backend (exact), the quality gate, MediaPipe on rendered workers, no-person video."""

from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from sitepose.cli.main import app
from sitepose.ergonomics.backends.base import PersonPose3D, camera_to_world_level
from sitepose.ergonomics.quality import QualityGate
from sitepose.ergonomics.scoring import score_joints
from sitepose.ergonomics.video import analyse_frames
from sitepose.io.results import read_jsonl
from sitepose.io.video import Frame, ListSource
from sitepose.studies.ergonomics_truth import truth_angles
from sitepose.synthetic.workers import activity_motion, pose_skeleton, render_worker_frames

runner = CliRunner()


def _person(j, conf=0.9, box=(100.0, 50.0, 300.0, 400.0), tid=0):
    kp = np.column_stack([np.linspace(110, 290, 18), np.linspace(60, 390, 18)])
    return PersonPose3D(j, kp, np.full(18, conf), box, tid)


def test_pipeline_with_an_exact_backend(tmp_path):
    m = activity_motion("drilling_bent_over", 6, rng=0)
    frames = [Frame(i, i / 10, np.zeros((480, 640, 3), np.uint8)) for i in range(6)]
    frames[2] = Frame(2, 0.2, None, "bad", "cannot decode")
    calls = iter(range(6))

    def backend(image):
        i = next(calls)
        return [] if i == 4 else [_person(m.joints_m[i if i < 2 else i + 1])]

    s = analyse_frames(frames, 10.0, tmp_path, backend)
    recs = read_jsonl(tmp_path / "poses.jsonl")
    assert [r["status"] for r in recs] == ["ok", "ok", "unreadable frame", "ok", "ok", "no person"]
    assert s["no_person_frames"] == 1 and s["scored_poses"] == 4
    expect = score_joints(m.joints_m[[0, 1, 3, 4]]).worse("reba")[0]
    assert [r["reba"]["score"] for r in recs if r.get("reba")] == expect.tolist()
    for f in ("report.html", "poses.csv", "overlay.mp4", "worst_frame.png", "ergo_timeseries.png"):
        assert (tmp_path / f).stat().st_size > 0


def test_quality_gate_reasons():
    j = pose_skeleton({"trunk_flexion_deg": 10.0})
    gate = QualityGate()
    assert gate(_person(j), (480, 640, 3))["ok"]
    q = gate(_person(j, conf=0.2), (480, 640, 3))
    assert not q["ok"] and "low keypoint confidence" in q["reasons"][0]
    assert "too small" in " ".join(gate(_person(j, box=(10, 10, 40, 60)), (480, 640))["reasons"])
    assert "edge" in " ".join(gate(_person(j, box=(0, 10, 200, 300)), (480, 640))["reasons"])
    # seen from the side (shoulder line along the viewing axis +x), left shoulder further: left is occluded
    side = pose_skeleton({"yaw_deg": -90.0})
    q = gate(_person(side), (480, 640, 3))
    assert q["view"] == "side" and q["far_side"] == "left" and q["ok"]
    assert not gate.check_side(q, {"reba": {"side": "left"}, "rula": {"side": "right"}})["ok"]
    assert gate.check_side(q, {"reba": {"side": "right"}, "rula": {"side": "right"}})["ok"]
    assert gate(_person(pose_skeleton({"yaw_deg": 180.0})), (480, 640))["view"] == "front/back"


def test_camera_to_world_level():
    p = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 2.0], [1.0, 0.0, 0.0]])  # up, away, right in camera axes
    np.testing.assert_allclose(camera_to_world_level(p), [[0, 0, 1], [2, 0, 0], [0, -1, 0]], atol=1e-12)
    # a camera pitched 30 deg down sees the vertical tilted; undoing the pitch restores it
    a = np.radians(30)
    up_cam = np.array([0.0, -np.cos(a), -np.sin(a)])  # world up seen by a camera looking 30 deg down
    np.testing.assert_allclose(camera_to_world_level(up_cam, 30.0), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(camera_to_world_level([0.0, 0.0, 1.0], 30.0), [np.cos(a), 0, -np.sin(a)],
                               atol=1e-12)                # its optical axis points below the horizon


def test_camera_to_world_level_makes_a_pole_vertical_for_a_camera_placed_by_look_at():
    """The pitch's sign against the project's own camera placement: a camera 3 m up looking at a point 0.9 m up
    4 m away looks 27.7 deg down; a vertical pole comes out vertical with that pitch (and tilted without it)."""
    from sitepose.core.transforms import look_at

    eye, target = np.array([4.0, 0.0, 3.0]), np.array([0.0, 0.0, 0.9])
    pitch_deg = np.degrees(np.arctan2(eye[2] - target[2], 4.0))
    pole = look_at(eye, target).inverse().apply(np.array([[0.3, 0.2, 0.0], [0.3, 0.2, 1.8]]))
    d = np.diff(camera_to_world_level(pole, pitch_deg), axis=0)[0]
    np.testing.assert_allclose(d, [0.0, 0.0, 1.8], atol=1e-9)
    assert abs(np.diff(camera_to_world_level(pole, 0.0), axis=0)[0][0]) > 0.5


@pytest.fixture(scope="module")
def rendered():
    m = activity_motion("installing_windows", 8, rng=0)
    m.params["yaw_deg"][:] = 160.0
    j = pose_skeleton(m.params)
    return m, j, render_worker_frames(j)


def test_mediapipe_finds_the_rendered_worker_and_scores_it(rendered, tmp_path):
    from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend

    m, j, frames = rendered
    backend = MediaPipeBackend()
    try:
        s = analyse_frames(ListSource(frames, 15.0), 15.0, tmp_path, backend)
    finally:
        backend.close()
    recs = [r for r in read_jsonl(tmp_path / "poses.jsonl") if r.get("reba")]
    assert s["scored_poses"] >= 6 and len({r["person"] for r in recs}) == 1
    idx = [r["frame"] for r in recs]
    pred = np.array([r["xyz_m"] for r in recs])
    truth = truth_angles({k: v[idx] for k, v in m.params.items()}, j[idx])
    from sitepose.ergonomics.joint_angles import measure_angles

    err = np.abs(measure_angles(pred)["trunk_flexion_deg"] - truth["trunk_flexion_deg"])
    assert np.median(err) < 20.0  # measured about 7 deg on this scene


def test_cli_video_with_no_person(tmp_path):
    path = tmp_path / "empty.mp4"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10, (320, 240))
    rng = np.random.default_rng(0)
    for _ in range(6):
        img = np.full((240, 320, 3), (200, 180, 140), np.uint8)
        img[150:] = (110, 120, 130)
        vw.write(np.clip(img + rng.integers(0, 8, img.shape), 0, 255).astype(np.uint8))
    vw.release()
    out = tmp_path / "out"
    res = runner.invoke(app, ["ergo", "video", str(path), "--out", str(out)])
    assert res.exit_code == 0, res.output
    recs = read_jsonl(out / "poses.jsonl")
    assert len(recs) == 6 and all(r["status"] == "no person" for r in recs)
    assert "no person" in (out / "report.html").read_text()
    res = runner.invoke(app, ["ergo", "video", str(tmp_path / "missing.mp4"), "--out", str(out)])
    assert res.exit_code == 2 and "error:" in res.output


@pytest.fixture(scope="module")
def two_workers():
    a = activity_motion("installing_windows", 6, rng=0)
    a.params["yaw_deg"][:] = 160.0
    b = activity_motion("pushing", 6, rng=1)
    b.params["yaw_deg"][:] = 200.0
    ja, jb = pose_skeleton(a.params, root_xy_m=(0.0, 0.9)), pose_skeleton(b.params, root_xy_m=(0.5, -1.0))
    return render_worker_frames(np.stack([ja, jb], 1), eye_m=(5.0, 0.5, 1.4), target_m=(0.0, 0.0, 0.9))


@pytest.mark.parametrize("hog", [True, False], ids=["hog-boxes", "discovery-only"])
def test_two_rendered_workers_get_two_stable_track_ids(two_workers, hog):
    from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend

    # without HOG the people are found by BlazePose's detector on windows with tracked people masked
    backend = MediaPipeBackend(detect_every=3, detect_widths_px=(400, 560) if hog else (), discover=not hog)
    try:
        ids = [sorted(p.track_id for p in backend(f)) for f in two_workers]
    finally:
        backend.close()
    assert sum(i == [0, 1] for i in ids) >= 5, ids


def test_standing_people_in_a_real_photo_measure_an_upright_trunk_with_the_default_3d():
    """Real data: everyone at the bus stands upright. ergo video's default 3D (MediaPipe's world landmarks) measures
    their trunk within 15 deg of vertical (2-5 deg measured); the shipped lifter's activity prior leans them 20 deg
    forward (docs/model-card.md), which is why it is not the default."""
    from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend
    from sitepose.ergonomics.joint_angles import measure_angles

    img = cv2.imread(str(Path(__file__).parent / "data" / "ergo" / "photos" / "bus.jpg"))
    backend = MediaPipeBackend(max_people=6)
    try:
        people = backend(img)
    finally:
        backend.close()
    trunk = [measure_angles(np.asarray(p.joints_m))["trunk_flexion_deg"] for p in people]
    trunk = [t for t in trunk if np.isfinite(t)]
    assert len(trunk) >= 2 and max(abs(t) for t in trunk) < 15.0, trunk
