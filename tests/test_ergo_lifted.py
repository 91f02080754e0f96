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
