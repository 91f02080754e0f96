"""Domain randomisation of the renders (``SynthOptions(randomise=True)``, ``sitepose synth images --randomise``):
the same scenes and annotations as the plain renders, other pixels, real photographs behind the machines."""

import json

import numpy as np
import pytest

from sitepose.errors import InputError
from sitepose.synthetic.images import SynthOptions, generate_image
from sitepose.synthetic.render import SceneRenderer, _photo, background_photos, randomise_appearance


@pytest.fixture(scope="module")
def renderer():
    r = SceneRenderer(128, 128)
    yield r
    r.close()


def test_the_photographs_ship_with_installed_packages():
    names = {p.name for p in background_photos()}
    assert {"china.jpg", "flower.jpg"} <= names


def test_randomised_renders_keep_the_scene_and_annotations_and_change_the_pixels(renderer):
    plain = generate_image(3, 40, SynthOptions("site", width_px=128, height_px=128), renderer)
    rand = generate_image(3, 40, SynthOptions("site", width_px=128, height_px=128, randomise=True), renderer)
    again = generate_image(3, 40, SynthOptions("site", width_px=128, height_px=128, randomise=True), renderer)
    assert json.dumps(plain[2]) == json.dumps(rand[2])                      # annotations identical
    np.testing.assert_array_equal(rand[0], again[0])                          # deterministic for a seed
    assert np.abs(rand[0].astype(int) - plain[0]).mean() > 5
    assert "randomised" in rand[1] and "randomised" not in plain[1]


def test_sky_pixels_come_from_the_photograph():
    # A flat grey render whose upper half is sky: after randomisation the sky's texture is the photograph's.
    h = w = 96
    rgb = np.full((h, w, 3), 128, np.uint8)
    depth = np.full((h, w), 10.0)
    depth[: h // 2] = np.inf
    inst = np.zeros((h, w), int)
    photo = [p for p in background_photos() if p.name == "china.jpg"]
    out, info = randomise_appearance(rgb, depth, inst, np.random.default_rng(1), photo)
    assert info["sky_photo"] == "china.jpg"
    sky, ground = out[: h // 2].astype(float), out[h // 2:].astype(float)
    assert sky.std() > 3 * max(ground.std(), 1.0) or sky.std() > 20           # photo detail against flat ground
    assert _photo(photo[0]).shape[2] == 3


def test_an_unreadable_photograph_is_one_error(tmp_path):
    bad = tmp_path / "x.jpg"
    bad.write_bytes(b"no")
    with pytest.raises(InputError, match="x.jpg: cannot read"):
        _photo(bad)
