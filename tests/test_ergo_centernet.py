"""CenterNet's person boxes: the decoding on exact heat maps, the letterbox geometry, and the shipped model on real
photographs (tests/data/ergo/photos, sources in tests/data/README.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sitepose.ergonomics.backends.centernet import INPUT_PX, decode_people, letterbox
from sitepose.errors import ModelWeightsError

PHOTOS = Path(__file__).parent / "data" / "ergo" / "photos"


def test_a_box_at_each_local_maximum_at_its_regressed_sides():
    heat = np.zeros((8, 10))
    heat[2, 3], heat[2, 4] = 0.9, 0.5   # a peak and its lower neighbour: one box
    heat[6, 8] = 0.4                    # a second, weaker person
    heat[0, 0] = 0.2                    # below the threshold
    sides = np.zeros((8, 10, 4))
    sides[2, 3] = (5.0, 6.0, 7.0, 8.0)
    sides[6, 8] = (1.0, 2.0, 3.0, 4.0)
    out = decode_people(heat, sides, 0.3, stride_px=4)
    assert out == [(0.9, (12 - 5.0, 8 - 6.0, 12 + 7.0, 8 + 8.0)), (0.4, (32 - 1.0, 24 - 2.0, 32 + 3.0, 24 + 4.0))]


def test_a_plateau_of_equal_scores_gives_a_box_per_cell_and_nothing_below_the_threshold():
    heat = np.full((4, 4), 0.25)
    assert decode_people(heat, np.zeros((4, 4, 4)), 0.3) == []
    assert len(decode_people(heat, np.zeros((4, 4, 4)), 0.2)) == 16


def test_letterbox_keeps_the_aspect_at_the_top_left():
    img = np.zeros((100, 250, 3), np.uint8)
    img[:, :, 1] = 200
    sq, scale = letterbox(img)
    assert sq.shape == (INPUT_PX, INPUT_PX, 3) and scale == pytest.approx(250 / INPUT_PX)
    rows = round(100 / scale)
    assert (sq[: rows - 1, :, 1] == 200).all() and (sq[rows + 1:] == 0).all()


cv2 = pytest.importorskip("cv2")
pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def detector():
    from sitepose.ergonomics.backends.centernet import CenterNetPeopleDetector

    return CenterNetPeopleDetector()


def _centre_inside(box, ref) -> bool:
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    return ref[0] <= cx <= ref[2] and ref[1] <= cy <= ref[3]


def test_the_people_at_the_bus_are_boxed_also_the_one_cut_by_the_border(detector):
    """Real data (not a COCO image): the two men, and the person cut at the right border whose face is outside the
    image (HOG and BlazePose's face-anchored detector miss him); nothing on the bus."""
    found = detector(cv2.imread(str(PHOTOS / "bus.jpg")))
    people = [(45, 315, 195, 710), (178, 320, 272, 680), (525, 300, 640, 700)]
    for ref in people:
        assert any(_centre_inside(b, ref) for _, b in found), ref
    assert all(any(_centre_inside(b, ref) for ref in people) for _, b in found), found
    # a person's box: taller than wide, about the person's height
    for _, (x0, y0, x1, y1) in found:
        assert y1 - y0 > 1.5 * (x1 - x0) and 300 < y1 - y0 < 480


def test_an_empty_scene_has_nobody(detector):
    rng = np.random.default_rng(0)
    noise = rng.integers(90, 160, (480, 640, 3), dtype=np.uint8)
    assert detector(np.full((480, 640, 3), 128, np.uint8)) == []
    assert detector(noise) == []


def test_a_model_file_that_is_not_there_is_one_line(tmp_path):
    from sitepose.ergonomics.backends.centernet import CenterNetPeopleDetector

    with pytest.raises(ModelWeightsError, match=r"missing\.onnx: cannot load the person detector"):
        CenterNetPeopleDetector(model_path=tmp_path / "missing.onnx")
