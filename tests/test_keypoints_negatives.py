"""Images with no machine: empty synthetic sites, random-noise negatives for the detector, false detections."""

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from sitepose.errors import InputError
from sitepose.keypoints.dataset import DetectorSampler, load_coco, noise_image
from sitepose.keypoints.evaluate import evaluate
from sitepose.keypoints.predict import MachinePrediction
from sitepose.synthetic.images import SynthOptions, write_dataset

DATA = Path(__file__).parent / "data" / "keypoints"


@pytest.fixture(scope="module")
def empty_sites(tmp_path_factory):
    out = tmp_path_factory.mktemp("empty")
    write_dataset(out / "site", 3, SynthOptions(machines=(0, 0), hard=()), seed=3, workers=1)
    write_dataset(out / "lab", 2, SynthOptions(style="lab", machines=(0, 0), hard=()), seed=4, workers=1)
    return out


def test_empty_sites_are_rendered_without_annotations(empty_sites):
    for style, n in (("site", 3), ("lab", 2)):
        coco = json.loads((empty_sites / style / "annotations.json").read_text())
        assert len(coco["images"]) == n and coco["annotations"] == []
        assert all(im["style"] == style for im in coco["images"])
    with pytest.raises(InputError, match="0 <= low <= high <= 8"):
        SynthOptions(machines=(2, 1))


def test_empty_sites_and_noise_images_are_detector_negatives(empty_sites):
    recs = load_coco(DATA / "site") + load_coco(empty_sites / "site")
    s = DetectorSampler(recs, 64, augment=True, pose=True, seed=1)
    assert len(s) == len(recs)
    for i, r in enumerate(recs):
        _, target, mask = s[i]
        assert target.shape == (11, 16, 16) and mask.shape == (5, 16, 16)
        if not r.annotations:
            assert not target.any() and not mask.any()
        else:
            assert target[0].max() > 0.5 and mask[0].any()
    noisy = DetectorSampler(recs, 64, augment=True, pose=True, seed=1, noise_prob=0.5)
    zero = 0
    for epoch in range(8):
        noisy.epoch = epoch
        zero += sum(not noisy[i][1].any() for i in range(len(recs)))
    empty = sum(not r.annotations for r in recs)
    assert empty * 8 < zero < len(recs) * 8       # the empty sites, and about half of the others
    with pytest.raises(InputError, match="noise_prob"):
        DetectorSampler(recs, 64, noise_prob=1.0)
    with pytest.raises(InputError, match="no image with an annotated machine"):
        DetectorSampler(load_coco(empty_sites / "lab"), 64)


def test_noise_images_cover_the_three_kinds():
    rng = np.random.default_rng(0)
    imgs = [noise_image(32, rng) for _ in range(30)]
    assert all(im.shape == (32, 32, 3) and im.dtype == np.uint8 for im in imgs)
    rough = [np.abs(np.diff(im.astype(float), axis=1)).mean() for im in imgs]
    assert min(rough) < 10 < max(rough)           # smooth blobs and per-pixel noise both drawn


def test_evaluate_counts_false_detections(empty_sites):
    records = load_coco(DATA / "site") + load_coco(empty_sites / "site")
    queue = iter(records)

    def truth_and_a_ghost(image, fit=False):  # every true machine, plus one far from any of them
        r = next(queue)
        ghost = MachinePrediction(np.array([0.0, 0.0, 5.0, 5.0]), 0.5, np.full((4, 2), 2.0), np.ones(4))
        return [MachinePrediction(np.asarray(a.bbox_px), 1.0, a.keypoints[:, :2].copy(), np.ones(4))
                for a in r.annotations] + [ghost]

    oracle = SimpleNamespace(predict=truth_and_a_ghost, model=SimpleNamespace(lifting=None))
    s = evaluate(records, oracle, three_d=False).summary
    assert s["false_detections_per_image"] == 1.0 and s["images_with_false_detection_rate"] == 1.0
    assert s["found_rate"] == 1.0
    none = SimpleNamespace(predict=lambda image, fit=False: [], model=SimpleNamespace(lifting=None))
    s = evaluate(load_coco(empty_sites / "site"), none, three_d=False).summary
    assert s["false_detections_per_image"] == 0.0 and s["machines"] == 0


def test_cli_trains_the_detector_on_negatives_and_records_them(empty_sites, tmp_path):
    from typer.testing import CliRunner

    from sitepose.cli.main import app
    from sitepose.keypoints.modelfile import load_model

    res = CliRunner().invoke(app, ["keypoints", "train", "--data", str(DATA / "site"), "--data",
                                   str(empty_sites / "site"), "--out", str(tmp_path / "m.pt"), "--config", "tiny",
                                   "--parts", "keypoints,detector", "--steps", "1", "--detector-steps", "2",
                                   "--detector-config", "small", "--detector-noise-images", "0.3", "--batch", "2",
                                   "--threads", "1"])
    assert res.exit_code == 0, res.output
    det = load_model(tmp_path / "m.pt").meta["train"]["detector"]
    assert det["noise_images"] == 0.3 and det["n_empty_images"] == 3 and det["steps"] == 2
