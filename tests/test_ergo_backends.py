"""ONNX backend with a tiny model exported from torch; the PyTorch lifter trained on a small synthetic set."""

import json

import numpy as np
import pytest
import torch

from sitepose.ergonomics.backends.detect import IouTracker, iou
from sitepose.ergonomics.backends.onnx import OnnxPoseBackend
from sitepose.ergonomics.backends.torch import (
    LifterConfig,
    evaluate_lifter,
    lift,
    load_lifter,
    save_lifter,
    train_lifter,
)
from sitepose.ergonomics.mocap import load_coco3d
from sitepose.errors import ModelWeightsError
from sitepose.studies.ergonomics_truth import synthetic_coco3d


class TinyPoseNet(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 8, 5, stride=4)
        self.joints = torch.nn.Linear(8, 54)
        self.conf = torch.nn.Linear(8, 18)

    def forward(self, x):
        f = torch.relu(self.conv(x)).mean((2, 3))
        return self.joints(f).view(-1, 18, 3), torch.sigmoid(self.conf(f))


def test_onnx_backend_matches_torch(tmp_path):
    torch.manual_seed(0)
    net = TinyPoseNet().eval()
    path = tmp_path / "tiny.onnx"
    torch.onnx.export(net, torch.zeros(1, 3, 64, 48), str(path), input_names=["image"],
                      output_names=["joints", "confidence"], dynamo=False)
    backend = OnnxPoseBackend(path)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    people = backend(image)  # HOG finds nothing in noise: the whole frame is one crop
    assert len(people) == 1 and people[0].box_px == (0.0, 0.0, 160.0, 120.0)
    import cv2

    x = cv2.resize(image, (48, 64))[..., ::-1].astype(np.float32) / 255.0
    with torch.no_grad():
        j, c = net(torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)[None])))
    raw = backend.predict_crop(image)
    np.testing.assert_allclose(raw["joints"], j.numpy(), atol=1e-5)
    np.testing.assert_allclose(people[0].confidence, c.numpy()[0], atol=1e-5)
    # camera axes -> z-up world: the model's -y (up) becomes +z
    np.testing.assert_allclose(people[0].joints_m[:, 2], -j.numpy()[0, :, 1], atol=1e-5)
    assert people[0].track_id == backend(image)[0].track_id  # same box, same id


def test_cli_video_with_an_onnx_model(tmp_path):
    import cv2
    from typer.testing import CliRunner

    from sitepose.cli.main import app
    from sitepose.io.results import read_jsonl

    torch.manual_seed(1)
    model = tmp_path / "tiny.onnx"
    torch.onnx.export(TinyPoseNet().eval(), torch.zeros(1, 3, 64, 48), str(model), input_names=["image"],
                      output_names=["joints", "confidence"], dynamo=False)
    video = tmp_path / "v.mp4"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10, (160, 120))
    for i in range(4):
        vw.write(np.full((120, 160, 3), 40 * i, np.uint8))
    vw.release()
    res = CliRunner().invoke(app, ["ergo", "video", str(video), "--out", str(tmp_path / "o"), "--model", str(model)])
    assert res.exit_code == 0, res.output
    recs = read_jsonl(tmp_path / "o" / "poses.jsonl")
    assert len(recs) == 4 and all(r["status"] == "ok" and 1 <= r["reba"]["score"] <= 15 for r in recs)
    res = CliRunner().invoke(app, ["ergo", "video", str(video), "--out", str(tmp_path / "o"), "--model",
                                   str(tmp_path / "missing.onnx")])
    assert res.exit_code == 2 and "no such ONNX model" in res.output


def test_onnx_backend_bad_files(tmp_path):
    with pytest.raises(ModelWeightsError, match="no such"):
        OnnxPoseBackend(tmp_path / "none.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(ModelWeightsError, match="not a loadable"):
        OnnxPoseBackend(bad)


def test_iou_tracker_keeps_ids():
    t = IouTracker()
    assert t([(0, 0, 10, 10), (50, 50, 60, 60)]) == [0, 1]
    assert t([(51, 50, 61, 60), (1, 0, 11, 10)]) == [1, 0]
    assert t([(200, 200, 210, 210)]) == [2]
    assert iou((0, 0, 10, 10), (5, 0, 15, 10)) == pytest.approx(1 / 3)


@pytest.fixture(scope="module")
def coco_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("coco")
    train, test = d / "train.json", d / "test.json"
    train.write_text(json.dumps(synthetic_coco3d(600, rng=0)))
    test.write_text(json.dumps(synthetic_coco3d(150, rng=1)))
    return load_coco3d(train), load_coco3d(test)


@pytest.fixture
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)  # a tiny net: threads only add contention
    yield
    torch.set_num_threads(n)


def test_lifter_trains_and_beats_the_mean_pose(coco_files, tmp_path, one_thread):
    train, test = coco_files
    model, hist = train_lifter(train, LifterConfig(hidden=128, blocks=1), steps=250, rng=0)
    assert np.mean(hist[-20:]) < 0.5 * np.mean(hist[:20])
    ev = evaluate_lifter(model, test)
    assert ev["mpjpe_mm"] < 0.6 * ev["mean_pose_mpjpe_mm"]
    path = save_lifter(model, tmp_path / "lifter.pt")
    again = load_lifter(path)
    np.testing.assert_allclose(lift(again, test.keypoints_img_px[:5], test.K[:5]),
                               lift(model, test.keypoints_img_px[:5], test.K[:5]), atol=1e-6)
    (tmp_path / "junk.pt").write_bytes(b"junk")
    with pytest.raises(ModelWeightsError):
        load_lifter(tmp_path / "junk.pt")
