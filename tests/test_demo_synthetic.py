"""The contact sheet: markers drawn where the annotation says, kept exact through the palette PNG."""

import numpy as np
from PIL import Image

from sitepose.demo.synthetic import _OCCLUDED, _VISIBLE, contact_sheet, draw_annotations, save_png


def test_markers_drawn_at_keypoints_and_kept_exact(tmp_path):
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (64, 80, 3), dtype=np.uint8)  # many colours: quantising must not eat the marks
    ann = {"bbox": [10, 10, 40, 30], "keypoints": [20.0, 20.0, 2, 40.0, 30.0, 1, 0.0, 0.0, 0, 60.0, 50.0, 2]}
    drawn = draw_annotations(image, [ann])
    assert tuple(drawn[20, 20]) == _VISIBLE and tuple(drawn[50, 60]) == _VISIBLE
    assert tuple(drawn[30, 43]) == _OCCLUDED and tuple(drawn[30, 40]) != _OCCLUDED  # a ring, not a dot
    sheet = contact_sheet([drawn, image, drawn], cols=2, tile_px=80)
    assert sheet.shape == (2 * (64 + 2) + 2, 2 * (80 + 2) + 2, 3)
    path = save_png(tmp_path / "sheet.png", sheet, colours=64)
    back = np.array(Image.open(path).convert("RGB"))
    assert back.shape == sheet.shape
    assert tuple(back[2 + 20, 2 + 20]) == _VISIBLE and tuple(back[2 + 30, 2 + 43]) == _OCCLUDED
