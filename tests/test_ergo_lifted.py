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
