"""The ergo and keypoints readers on bad content, and the gap records of a damaged stream (issue 16)."""

import json

import numpy as np
import pytest

from sitepose.ergonomics.mocap import load_coco3d, read_marker_csv
from sitepose.ergonomics.posefile import load_context_yaml, load_poses
from sitepose.ergonomics.video import MIN_POSE_SIDE_PX, analyse_frames
from sitepose.errors import InputError
from sitepose.io.results import read_jsonl
from sitepose.io.video import Frame
from sitepose.keypoints.dataset import load_coco


def _poses(tmp_path, frame):
    p = tmp_path / "poses.json"
    p.write_text(json.dumps({"poses": [{"frame": frame, "person": 0, "xyz_m": [[0.0, 0.0, 1.0]] * 18}]}))
    return p


@pytest.mark.parametrize("frame", ["zero", None, 1.5, True])
def test_pose_frame_must_be_an_integer(tmp_path, frame):
    with pytest.raises(InputError, match=r"poses\.json: pose 0 .*: frame: expected an integer"):
        load_poses(_poses(tmp_path, frame))


def test_integer_frame_still_reads(tmp_path):
    assert load_poses(_poses(tmp_path, 7)).frames.tolist() == [7]


def test_context_binary_and_deep(tmp_path):
    b = tmp_path / "ctx.yaml"
    b.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(InputError, match=r"ctx\.yaml: .*not a text file"):
        load_context_yaml(b)
    d = tmp_path / "deep.yaml"
    d.write_text("a: " + "[" * 10000 + "]" * 10000 + "\n")
    with pytest.raises(InputError, match=r"deep\.yaml: "):
        load_context_yaml(d)


def test_mocap_csv_and_coco3d_binary(tmp_path):
    b = tmp_path / "m.csv"
    b.write_bytes(b"\xff\xfe\x00\x81" * 100)
    with pytest.raises(InputError, match=r"m\.csv: .*not a text file"):
        read_marker_csv(b)
    with pytest.raises(InputError, match=r"m\.csv: .*not a text file"):
        load_coco3d(b)


def test_coco3d_bad_annotation_names_the_key(tmp_path):
    p = tmp_path / "c.json"
    p.write_text(json.dumps({"images": [{"id": 0, "cam_param": {"focal": [1, 1], "princpt": [0, 0]}}],
                             "annotations": [{"id": 0, "image_id": 0, "keypoints_cam": [[1, 2, 3]] * 17}]}))
    with pytest.raises(InputError, match=r"c\.json: annotations\[0\]: keypoints_cam: must be 18 x 3"):
        load_coco3d(p)


def test_coco_keypoints_short_list_and_string_bbox(tmp_path):
    p = tmp_path / "annotations.json"
    doc = {"images": [{"id": 0, "file_name": "a.png", "width": 8, "height": 8}],
           "annotations": [{"id": 0, "image_id": 0, "bbox": [0, 0, 4, 4], "keypoints": [1, 2, 2]}]}
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"annotations\.json: annotations\[0\]: keypoints: expected 4 x"):
        load_coco(tmp_path)
    doc["annotations"][0].update(keypoints=[1, 2, 2] * 4, bbox="wide")
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"annotations\[0\]: bbox: "):
        load_coco(tmp_path)


def test_ergo_video_writes_gaps_and_skips_small_frames(tmp_path):
    seen = []

    def backend(image):
        seen.append(image.shape)
        return []

    big = np.zeros((MIN_POSE_SIDE_PX, MIN_POSE_SIDE_PX, 3), np.uint8)
    frames = [Frame(0, 0.0, big), Frame(1, 0.1, None, error="frames 1..3 lost: undecodable data", gap=(1, 3)),
              Frame(4, 0.4, np.zeros((1, 8000, 3), np.uint8)), Frame(5, 0.5, big)]
    s = analyse_frames(frames, 10.0, tmp_path, backend, overlay=False)
    assert seen == [big.shape, big.shape]
    assert s["lost"]["frames_lost"] == 3 and s["lost"]["gaps"] == 1 and s["skipped_frames"] == 1
    recs = read_jsonl(tmp_path / "poses.jsonl")
    assert {"gap": {"first_frame": 1, "last_frame": 3, "reason": "frames 1..3 lost: undecodable data"},
            "t_s": 0.1, "clock": "stream"} in recs
    skipped = [r for r in recs if r.get("status") == "skipped"]
    assert len(skipped) == 1 and "smaller than the pose backend" in skipped[0]["reason"]
