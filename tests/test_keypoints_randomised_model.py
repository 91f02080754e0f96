"""The shipped ``randomised`` model (the wide networks fine-tuned on randomised renders as well): on randomised
renders it finds more keypoints and fewer false machines than ``wide``, the default trained on plain renders."""

import numpy as np
import pytest

from sitepose.keypoints.evaluate import match_machines
from sitepose.keypoints.modelfile import load_model
from sitepose.keypoints.predict import Predictor
from sitepose.synthetic.images import SynthOptions, generate_image
from sitepose.synthetic.render import SceneRenderer


@pytest.fixture(scope="module")
def renders():
    r = SceneRenderer(256, 256)
    opts = SynthOptions("site", distance_m=(10.0, 10.0), randomise=True)
    out = [generate_image(i, 100, opts, r) for i in range(16)]
    r.close()
    return out


def _pck_and_false(name: str, renders) -> tuple[float, int]:
    """PCK@0.1 of the box side over the labelled keypoints, and the detections matched to no machine."""
    predictor = Predictor(load_model(name))
    hits = total = false = 0
    for rgb, _, anns, _, _ in renders:
        out = predictor.predict(np.ascontiguousarray(rgb[:, :, ::-1]))
        gt = np.array([np.reshape(a["keypoints"], (4, 3)) for a in anns])
        side = np.array([max(a["bbox"][2:]) for a in anns])
        pairs = match_machines(np.array([p.keypoints_px for p in out]).reshape(-1, 4, 2), gt[:, :, :2], gt[:, :, 2],
                               side)
        labelled = gt[:, :, 2] > 0
        total += int(labelled.sum())
        for i, j in pairs:
            err = np.linalg.norm(out[i].keypoints_px - gt[j, :, :2], axis=1)
            hits += int(((err < 0.1 * side[j]) & labelled[j]).sum())
        false += len(out) - len(pairs)
    return hits / total, false


def test_the_randomised_model_is_shipped_with_its_training_record():
    m = load_model("randomised")
    assert m.keypoints.config.name == "wide" and m.detector is not None and m.lifting is not None
    run = m.meta["train"]["randomised_finetune"]
    assert run["keypoints"]["steps"] > 5000 and run["detector"]["steps"] == 3000


def test_on_randomised_looks_it_beats_the_plain_model(renders):
    """16 randomised site renders at 10 m (measured: PCK@0.1 90.4 % against 76.9 %, 6 false machines against 19;
    on 200 such images 84.0 % against 65.3 %, docs/keypoints.md)."""
    pck_r, false_r = _pck_and_false("randomised", renders)
    pck_w, false_w = _pck_and_false("wide", renders)
    assert pck_r >= 0.8 and pck_r >= pck_w + 0.05
    assert false_r < false_w
