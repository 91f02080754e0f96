"""The synthetic marker scene: tag bitmaps read back, exact corners, determinism, motion blur."""

from __future__ import annotations

import numpy as np
import pytest

from sitepose.errors import InputError
from sitepose.markers.detect import DetectorConfig, TagDetector
from sitepose.synthetic.marker_scene import (
    MarkerLayout,
    make_marker_scene,
    render_marker_frame,
    scene_rig_dict,
    tag_bitmap,
)


@pytest.mark.parametrize("tag_id", [0, 1, 17, 300, 586])
def test_bitmaps_read_back_with_their_ids(tag_id):
    bmp = (tag_bitmap(tag_id, 12) * 255).astype(np.uint8)
    canvas = np.full((200, 200), 255, np.uint8)
    canvas[40:160, 40:160] = bmp
    (d,) = TagDetector(DetectorConfig(quad_decimate=1.0, refine_edges=False)).detect(canvas)
    assert d.tag_id == tag_id
    # Upright: corner 0 bottom left, 1 bottom right (the detector's order for an upright tag).
    assert d.corners_px[0, 0] < d.corners_px[1, 0] and d.corners_px[0, 1] > d.corners_px[3, 1]
    with pytest.raises(InputError, match="tag_id"):
        tag_bitmap(587)


def test_rendered_corners_match_truth_and_ids():
    scene = make_marker_scene(rng=1, layout=MarkerLayout(bucket_ids=(4, 5)), aim_inclinations_deg=(20, -50, -80))
    frame = render_marker_frame(scene, (20, -50, -80), rng=2)
    assert frame.image.shape == (720, 1280, 3) and frame.image.dtype == np.uint8
    dets = TagDetector(DetectorConfig(quad_decimate=1.0)).detect(frame.image)
    assert sorted(d.tag_id for d in dets) == sorted(frame.visible)
    assert set(frame.visible) >= {0, 1, 2, 3}
    for d in dets:
        assert np.abs(d.corners_px - frame.corners_px[d.tag_id]).max() < 0.25
    np.testing.assert_allclose(frame.inclinations_deg, [20, -50, -80])


def test_same_seed_same_frame_and_motion_blur_spreads_edges():
    scene = make_marker_scene(rng=0, width_px=640, height_px=360, distance_m=4.0)
    a = render_marker_frame(scene, (30, -60, -90), rng=5).image
    b = render_marker_frame(scene, (30, -60, -90), rng=5).image
    assert np.array_equal(a, b)
    still = make_marker_scene(rng=0, width_px=640, height_px=360, distance_m=4.0, noise_sigma=0.0)
    sharp = render_marker_frame(still, (30, -60, -90)).image[..., 0].astype(float)
    blurred = render_marker_frame(still, (30, -60, -90), rates_deg_s=(40, 0, 0), exposure_s=0.05).image[..., 0]
    grad = lambda im: np.abs(np.diff(im.astype(float), axis=1)).sum()  # noqa: E731
    assert grad(blurred) < 0.9 * grad(sharp)


def test_rig_dict_describes_scene():
    scene = make_marker_scene(rng=0, layout=MarkerLayout(reference_id=9))
    rig = scene_rig_dict(scene)
    assert rig["links"] == {"boom": {"tags": [0, 1]}, "stick": {"tags": [2, 3]}}
    assert rig["reference"] == {"tag": 9} and rig["camera"]["fx_px"] == pytest.approx(scene.camera.fx)
    with pytest.raises(InputError, match="spacing_m"):
        MarkerLayout(spacing_m=0.1)
