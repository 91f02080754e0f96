import json

import cv2
import numpy as np
import pytest

from sitepose.core.poses import jsonable
from sitepose.errors import InputError
from sitepose.io.results import JsonlWriter, read_jsonl, write_json_atomic
from sitepose.io.video import ImageFolderSource, ListSource, open_source, read_image


def test_jsonable_replaces_nan():
    assert jsonable({"a": np.float64(np.nan), "b": np.arange(2), "c": (np.inf, 1.5)}) == {
        "a": None, "b": [0, 1], "c": [None, 1.5]}


def test_atomic_json_and_jsonl(tmp_path):
    p = write_json_atomic(tmp_path / "sub" / "r.json", {"x": np.nan})
    assert json.loads(p.read_text()) == {"x": None}
    assert [f.name for f in p.parent.iterdir()] == ["r.json"]  # no temporary left behind
    with JsonlWriter(tmp_path / "r.jsonl") as w:
        w.write({"frame": 0})
        w.write({"frame": 1, "v": np.nan})
        # Every record is on disk before the writer is closed (a crash keeps it).
        assert read_jsonl(tmp_path / "r.jsonl") == [{"frame": 0}, {"frame": 1, "v": None}]


def test_read_jsonl_skips_torn_line(tmp_path):
    p = tmp_path / "t.jsonl"
    p.write_text('{"a": 1}\n{"a": 2}\n{"a": ')
    assert read_jsonl(p) == [{"a": 1}, {"a": 2}]


def test_image_folder_goes_on_past_bad_frame(tmp_path):
    img = np.full((8, 8, 3), 100, np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), img)
    (tmp_path / "b.png").write_bytes(b"not an image")
    cv2.imwrite(str(tmp_path / "c.png"), img)
    frames = list(ImageFolderSource(tmp_path))
    assert [f.image is None for f in frames] == [False, True, False]
    assert "b.png" in frames[1].error and "cannot decode" in frames[1].error


def test_sources_errors(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        open_source(tmp_path / "missing.mp4")
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 100)
    with pytest.raises(InputError, match="bad.mp4"):
        open_source(bad)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="holds no images"):
        open_source(tmp_path / "empty")
    with pytest.raises(InputError, match="no such image"):
        read_image(tmp_path / "x.png")


def test_video_roundtrip(tmp_path):
    path = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
    for i in range(5):
        w.write(np.full((24, 32, 3), i * 40, np.uint8))
    w.release()
    frames = list(open_source(path))
    assert len(frames) == 5 and frames[2].t_s == pytest.approx(0.2)
    assert len(list(ListSource([np.zeros((2, 2, 3), np.uint8)] * 3))) == 3
