"""The lifted backend: MediaPipe's 2D of every joint through the 2D-to-3D lifter; joints not seen stay NaN."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("torch")

from sitepose.core.skeleton import JOINTS
from sitepose.ergonomics.backends.base import PersonPose3D, camera_to_world_level
from sitepose.ergonomics.backends.lifted import LiftedBackend
from sitepose.ergonomics.backends.torch import LifterConfig, lift, save_lifter, train_lifter
from sitepose.ergonomics.mocap import load_coco3d
from sitepose.studies.ergonomics_truth import synthetic_coco3d


def _data(tmp_path, n, seed):
    path = tmp_path / "coco.json"
    path.write_text(json.dumps(synthetic_coco3d(n, rng=seed)))
    return load_coco3d(path)


def test_lifted_backend_replaces_3d_and_keeps_unseen_joints_unseen(tmp_path, monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    data = _data(tmp_path, 64, 0)
    model, _ = train_lifter(data, LifterConfig(hidden=32, blocks=1), steps=30, rng=0)
    path = save_lifter(model, tmp_path / "l.pt")
    kp = data.keypoints_img_px[3]
    seen = np.ones(18, bool)
    seen[JOINTS.index("l_knee")] = False
    mp_joints = np.where(seen[:, None], 0.5, np.nan)

    def inner(image):
        return [PersonPose3D(mp_joints, np.where(seen[:, None], kp, np.nan), np.full(18, 0.9), (0, 0, 10, 10), 2,
                             kp)]

    inner.close = lambda: None
    b = LiftedBackend(path, backend=inner, focal_px=float(data.K[3, 0, 0]))
    (p,) = b(np.zeros((480, 640, 3), np.uint8))
    K = np.array([[data.K[3, 0, 0], 0, 320.0], [0, data.K[3, 0, 0], 240.0], [0, 0, 1]])
    expect = camera_to_world_level(lift(b.model, kp[None], K[None])[0])
    assert np.isnan(p.joints_m[JOINTS.index("l_knee")]).all()
    np.testing.assert_allclose(p.joints_m[seen], expect[seen], atol=1e-6)
    assert p.track_id == 2
    b.close()


def test_lifted_backend_passes_the_landmarks_to_a_lifter_reading_them(tmp_path, monkeypatch):
    pytest.importorskip("mediapipe")
    from sitepose.ergonomics.backends.mediapipe import BlazePosePerson
    from sitepose.ergonomics.backends.torch import INPUTS_LANDMARKS

    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    data = _data(tmp_path, 64, 0)
    lm = np.random.default_rng(1).uniform(100.0, 500.0, (64, 33, 2))
    model, _ = train_lifter(data, LifterConfig(hidden=16, blocks=1, inputs=INPUTS_LANDMARKS), steps=5, rng=0,
                            landmarks_px=lm)
    kp, f = data.keypoints_img_px[3], float(data.K[3, 0, 0])
    joints = np.full((18, 3), 0.5)
    people = [BlazePosePerson(joints, kp, np.full(18, 0.9), (0, 0, 10, 10), 1, kp, lm[3]),
              PersonPose3D(joints, kp, np.full(18, 0.9), (0, 0, 10, 10), 2, kp)]   # no landmarks: left as it was

    def inner(image):
        return people

    inner.close = lambda: None
    b = LiftedBackend(save_lifter(model, tmp_path / "lm.pt"), backend=inner, focal_px=f)
    p1, p2 = b(np.zeros((480, 640, 3), np.uint8))
    K = np.array([[f, 0, 320.0], [0, f, 240.0], [0, 0, 1]])
    np.testing.assert_allclose(p1.joints_m, camera_to_world_level(lift(b.model, kp[None], K[None], lm[3:4])[0]),
                               atol=1e-6)
    assert b.reads_landmarks and p2 is people[1]


def test_lifter_file_states_its_inputs_and_other_inputs_are_refused_in_one_line(tmp_path):
    import torch

    from sitepose.ergonomics.backends.torch import INPUTS, PoseLifter, load_lifter
    from sitepose.errors import ModelWeightsError

    model = PoseLifter(LifterConfig(hidden=16, blocks=1))
    path = save_lifter(model, tmp_path / "new.pt")
    assert torch.load(path, weights_only=True)["inputs"] == INPUTS == "joints18"
    d = torch.load(path, weights_only=True)
    del d["inputs"]                       # a file of the first format: no entry, the same inputs
    torch.save(d, tmp_path / "old.pt")
    x = np.random.default_rng(0).normal(size=(3, 36))
    with torch.no_grad():
        np.testing.assert_allclose(load_lifter(tmp_path / "old.pt")(torch.as_tensor(x, dtype=torch.float32)),
                                   model.eval()(torch.as_tensor(x, dtype=torch.float32)), atol=1e-6)
    d["inputs"] = "blazepose33+world"
    torch.save(d, tmp_path / "other.pt")
    with pytest.raises(ModelWeightsError) as exc:
        load_lifter(tmp_path / "other.pt")
    msg = str(exc.value)
    assert "\n" not in msg and "'blazepose33+world'" in msg and "'joints18'" in msg


def test_mediapipe_person_keeps_the_33_landmarks_as_given():
    pytest.importorskip("mediapipe")
    from sitepose.ergonomics.backends.mediapipe import BlazePosePerson, MediaPipeBackend

    rng = np.random.default_rng(0)
    world, img = rng.normal(0.0, 0.3, (33, 3)), rng.uniform(50.0, 400.0, (33, 2))
    vis = rng.uniform(0.0, 1.0, 33)
    b = MediaPipeBackend(max_people=1)
    try:
        p, _ = b._person(1, world, img, vis, shape=(480, 640, 3))
    finally:
        b.close()
    assert isinstance(p, BlazePosePerson)
    np.testing.assert_array_equal(p.landmarks_px, img)
    np.testing.assert_array_equal(p.landmarks_world_m, world)
    np.testing.assert_array_equal(p.landmarks_visibility, vis)
    unseen = ~np.isfinite(p.joints_m).all(axis=1)       # the 18 joints as before: low visibility is not seen
    assert unseen.any() and np.isfinite(p.keypoints_pred_px).all()


def test_an_ensemble_lifts_the_mean_of_its_members_and_round_trips(tmp_path):
    import torch

    from sitepose.ergonomics.backends.torch import LifterEnsemble, PoseLifter, load_lifter
    from sitepose.errors import InputError

    torch.manual_seed(0)
    members = [PoseLifter(LifterConfig(hidden=16, blocks=1)).eval() for _ in range(3)]
    path = save_lifter(members, tmp_path / "ens.pt", info={"recipe": "test", "seeds": [0, 1, 2]})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ens.pt"]          # written through a temporary file
    d = torch.load(path, weights_only=True)
    assert len(d["members"]) == 3 and d["info"] == {"recipe": "test", "seeds": [0, 1, 2]}
    again = load_lifter(path)
    assert isinstance(again, LifterEnsemble) and len(again.members) == 3
    kp = np.random.default_rng(1).uniform(200.0, 400.0, (4, 18, 2))
    K = np.broadcast_to(np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]), (4, 3, 3))
    np.testing.assert_allclose(lift(again, kp, K), np.mean([lift(m, kp, K) for m in members], axis=0), atol=1e-6)
    with pytest.raises(InputError, match="differ in configuration"):
        save_lifter([members[0], PoseLifter(LifterConfig(hidden=8, blocks=1))], tmp_path / "bad.pt")


def test_a_landmarks_lifter_reads_the_33_landmarks_round_trips_and_wants_them(tmp_path):
    import torch

    from sitepose.ergonomics.backends.torch import INPUTS_LANDMARKS, load_lifter, normalise_2d
    from sitepose.errors import InputError

    data = _data(tmp_path, 64, 0)
    lm = np.random.default_rng(0).uniform(100.0, 500.0, (64, 33, 2))
    cfg = LifterConfig(hidden=16, blocks=1, inputs=INPUTS_LANDMARKS)
    model, _ = train_lifter(data, cfg, steps=5, rng=0, landmarks_px=lm)
    path = save_lifter(model, tmp_path / "lm.pt")
    assert torch.load(path, weights_only=True)["inputs"] == INPUTS_LANDMARKS
    again = load_lifter(path)
    assert again.config == cfg
    kp, K = data.keypoints_img_px[:4], data.K[:4]
    np.testing.assert_allclose(lift(again, kp, K, lm[:4]), lift(model, kp, K, lm[:4]), atol=1e-6)
    moved = lm[:4].copy()
    moved[:, 31] += 40.0                               # a foot's landmark moved: the 3D moves
    assert np.abs(lift(again, kp, K, moved) - lift(again, kp, K, lm[:4])).max() > 1e-4
    with pytest.raises(InputError) as exc:
        lift(again, kp, K)
    assert "\n" not in str(exc.value) and "33 landmarks" in str(exc.value)
    x = normalise_2d(kp, K, lm[:4])                    # the landmarks on the joints' scale, after them
    assert x.shape == (4, 51, 2)
    np.testing.assert_allclose(x[:, :18], normalise_2d(kp, K), atol=1e-12)


def test_the_shipped_lifter_is_the_recipe_ensemble_and_lifts_mediapipe_on_held_out_views(tmp_path):
    """The shipped file says how it was made, and lifts MediaPipe's 2D and landmarks of workers rendered from views
    left out of its training (three clips the benchmark also measures) far closer than MediaPipe's own 3D."""
    pytest.importorskip("mediapipe")
    import torch

    from sitepose.ergonomics.backends.torch import BUILTIN_LIFTER, INPUTS_LANDMARKS, LifterEnsemble, load_lifter
    from sitepose.ergonomics.metrics import mpjpe_mm
    from sitepose.studies.lifter_training import K, frames_of, render_clip

    d = torch.load(BUILTIN_LIFTER, weights_only=True)
    info = d["info"]
    assert d["inputs"] == info["inputs"] == INPUTS_LANDMARKS
    assert info["recipe"] == "renders" and info["views"] == 64 and info["seeds"] == [0, 1, 2]
    model = load_lifter(BUILTIN_LIFTER)
    assert isinstance(model, LifterEnsemble)
    clips = [render_clip(name, az, 4.5, 1.3, 8, 30.0, 3.0, seed, tmp_path) for name, az, seed in
             (("shoveling", 45.0, 11), ("pushing", 135.0, 12), ("carrying_overhead", 315.0, 13))]
    f = frames_of(clips)
    assert len(f["cam_m"]) >= 20
    pred = lift(model, f["mp_kp18_px"], np.broadcast_to(K, (len(f["cam_m"]), 3, 3)), f["mp_lm_px"])
    truth = f["cam_m"] - f["cam_m"][:, JOINTS.index("pelvis"):JOINTS.index("pelvis") + 1]
    w = f["mp_joints_m"]
    world = np.stack([-w[..., 1], -w[..., 2], w[..., 0]], -1)          # MediaPipe's 3D in camera axes
    err, err_world = mpjpe_mm(pred, truth), mpjpe_mm(np.where(np.isfinite(world), world, 0.0), truth)
    assert err.mean() < 120.0 and err.mean() < 0.6 * err_world.mean(), (err.mean(), err_world.mean())
    assert mpjpe_mm(np.broadcast_to(truth.mean(0), truth.shape), truth).mean() > 1.5 * err.mean()  # beats the mean


def _rot(axis, a):
    c, s = np.cos(a), np.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def _world_from_camera(pitch_down_rad, roll_rad, heading_rad):
    """Camera axes (x right, y down, z forward) in a z-up world: level camera looking along world x, then pitched
    down, rolled about its optical axis and turned by ``heading_rad``."""
    level = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])   # columns: cam x, y, z in world
    return _rot(2, heading_rad) @ level @ _rot(0, -pitch_down_rad) @ _rot(2, roll_rad)


from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@given(st.floats(-40, 60), st.floats(-180, 180), st.integers(0, 2**31 - 1))
def test_a_measured_rotation_without_roll_gives_the_level_frame_of_the_pitch(pitch_deg, heading_deg, seed):
    from sitepose.ergonomics.backends.base import camera_to_world_rotated

    p = np.random.default_rng(seed).normal(0, 1, (18, 3))
    R = _world_from_camera(np.radians(pitch_deg), 0.0, np.radians(heading_deg))
    np.testing.assert_allclose(camera_to_world_rotated(p, R), camera_to_world_level(p, pitch_deg), atol=1e-9)


@given(st.floats(-30, 50), st.floats(-25, 25), st.floats(-180, 180))
def test_a_rolled_camera_sees_a_plumb_line_vertical_again(pitch_deg, roll_deg, heading_deg):
    """A vertical pole in front of a pitched and rolled camera: camera_to_world_rotated makes it vertical, which
    the pitch alone does not once the camera rolls."""
    from sitepose.ergonomics.backends.base import camera_to_world_rotated

    R = _world_from_camera(np.radians(pitch_deg), np.radians(roll_deg), np.radians(heading_deg))
    fwd = R[:, 2] * [1, 1, 0]
    base = fwd / np.linalg.norm(fwd) * 4.0 + [0, 0, -1.3]
    pole_world = np.array([base, base + [0, 0, 1.8]])
    pole_cam = pole_world @ R                       # world -> camera: R^T x
    w = camera_to_world_rotated(pole_cam, R)
    np.testing.assert_allclose(w[1] - w[0], [0.0, 0.0, 1.8], atol=1e-9)
    assert w[0, 0] > 0                             # in front, x away from the camera


def test_a_calibrated_camera_scales_to_the_frames_and_undistorts_the_2d(tmp_path):
    import cv2

    from sitepose.errors import InputError

    model, _ = train_lifter(_data(tmp_path, 32, 0), LifterConfig(hidden=16, blocks=1), steps=5, rng=0)
    path = save_lifter(model, tmp_path / "l.pt")
    K = np.array([[1000.0, 0, 650], [0, 1010.0, 355], [0, 0, 1]])
    dist = (-0.2, 0.05, 0.001, -0.001, 0.0)
    b = LiftedBackend(path, backend=lambda image: [], camera_K=K, camera_size_px=(1280, 720), dist=dist)
    np.testing.assert_allclose(b.intrinsics((360, 640)), [[500.0, 0, 325], [0, 505.0, 177.5], [0, 0, 1]])
    with pytest.raises(InputError, match="calibrated at 1280x720 px, the frames are 640x480 px"):
        b.intrinsics((480, 640))
    kp = np.random.default_rng(0).uniform(100, 600, (2, 18, 2))
    Ks = b.intrinsics((360, 640))
    und = cv2.undistortPoints(kp.reshape(-1, 1, 2), Ks, np.array(dist), P=Ks).reshape(kp.shape)
    assert np.abs(und - kp).max() > 1.0                                    # the distortion matters here
    np.testing.assert_allclose(b.lift_camera(kp, (360, 640)), lift(b.model, und, np.broadcast_to(Ks, (2, 3, 3))),
                               atol=1e-6)


def test_the_lifters_input_does_not_depend_on_the_focal_length_or_principal_point():
    """normalise_2d makes the 2D root-relative at unit spread: the pinhole's focal length (fx = fy) and principal
    point cancel (the docs say so: --focal-px does not change the shipped lifter's 3D)."""
    from sitepose.ergonomics.backends.torch import normalise_2d

    kp = np.random.default_rng(3).uniform(100, 500, (4, 18, 2))
    K1 = np.broadcast_to(np.array([[550.0, 0, 320], [0, 550.0, 240], [0, 0, 1]]), (4, 3, 3))
    K2 = np.broadcast_to(np.array([[1400.0, 0, 300], [0, 1400.0, 260], [0, 0, 1]]), (4, 3, 3))
    np.testing.assert_allclose(normalise_2d(kp, K1), normalise_2d(kp, K2), atol=1e-12)
    K3 = np.broadcast_to(np.array([[550.0, 0, 320], [0, 700.0, 240], [0, 0, 1]]), (4, 3, 3))
    assert np.abs(normalise_2d(kp, K1) - normalise_2d(kp, K3)).max() > 1e-3   # the pixels' aspect does enter


def test_to_level_world_takes_the_measured_rotation_over_the_pitch():
    from sitepose.ergonomics.backends.base import camera_to_world_rotated, to_level_world

    p = np.random.default_rng(5).normal(0, 1, (18, 3))
    R = _world_from_camera(np.radians(12.0), np.radians(9.0), 0.4)
    np.testing.assert_allclose(to_level_world(p, 30.0, R), camera_to_world_rotated(p, R))
    np.testing.assert_allclose(to_level_world(p, 30.0), camera_to_world_level(p, 30.0))
