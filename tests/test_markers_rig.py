"""Rig files: validation with one clear line naming the file and key."""

from __future__ import annotations

import numpy as np
import pytest

from sitepose.errors import InputError
from sitepose.markers.rig import load_rig, rig_from_dict

GOOD = {"family": "tag36h11", "tag_size_m": 0.1524, "camera": {"fx": 1100, "fy": 1100, "cx": 640, "cy": 360},
        "links": {"boom": {"tags": [0, 1], "offset_deg": 10.56}, "stick": {"tags": [2, 3]}},
        "machine": "backhoe"}


def test_good_rig(tmp_path):
    p = tmp_path / "rig.yaml"
    p.write_text("family: tag36h11\ntag_size_m: 0.1524\ncamera: {fx: 1100, fy: 1100, cx: 640, cy: 360}\n"
                 "links:\n  boom: {tags: [0, 1], offset_deg: 10.56}\n  stick: {tags: [2, 3]}\nmachine: backhoe\n")
    rig = load_rig(p)
    assert rig.links == {"boom": (0, 1), "stick": (2, 3)}
    assert rig.tag_ids == {0: "boom", 1: "boom", 2: "stick", 3: "stick"}
    assert np.isclose(rig.offset_rad("boom"), np.radians(10.56))
    assert rig.offset_rad("stick") == rig.machine.stick_marker_offset_rad
    assert rig.camera.fx == 1100 and rig.detector.quad_decimate == 0.0  # automatic
    assert rig.detector.backend == "apriltag"


def test_rig_picks_the_backend():
    rig = rig_from_dict({**GOOD, "detector": {"backend": "pupil", "decode_sharpening": 0.5}}, "rig.yaml")
    assert rig.detector.backend == "pupil" and rig.detector.decode_sharpening == 0.5


@pytest.mark.parametrize(("change", "match"), [
    ({"tag_sise_m": 0.1}, "tag_sise_m"),
    ({"links": {"boom": {"tags": [0, 0]}}}, "links.boom.tags"),
    ({"links": {"boom": {"tags": [0, 1]}, "stick": {"tags": [1, 2]}}}, "used twice"),
    ({"forward": "up"}, "forward"),
    ({"camera": {"fx_px": -1, "fy_px": 1, "cx_px": 0, "cy_px": 0}}, "camera.fx_px"),
    ({"detector": {"quad_decimate": 0.5}}, "quad_decimate"),
    ({"machine": "no-such-machine"}, "no-such-machine"),
    ({"family": "tag99h1"}, "family"),
    ({"detector": {"backend": "opencv"}}, "detector.backend"),
    ({"detector": {"decode_sharpening": 0.5}}, "decode_sharpening"),
])
def test_bad_rigs_name_the_key(change, match):
    with pytest.raises(InputError, match=match) as exc:
        rig_from_dict({**GOOD, **change}, "rig.yaml")
    assert "\n" not in str(exc.value) and str(exc.value).startswith("rig.yaml")


def test_unreadable_rig_files(tmp_path):
    with pytest.raises(InputError, match="no such rig file"):
        load_rig(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("links: [unclosed\n")
    with pytest.raises(InputError, match="not valid YAML"):
        load_rig(bad)
    lst = tmp_path / "list.yaml"
    lst.write_text("- 1\n- 2\n")
    with pytest.raises(InputError, match="mapping"):
        load_rig(lst)
