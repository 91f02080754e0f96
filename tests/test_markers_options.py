"""Option validation: every rig and detector option range-checked with one error line; images the C library
cannot take (1x1, 1x8000 px, smaller than the decimation) never reach it (they used to end in a segfault)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from sitepose.cli.main import app
from sitepose.errors import InputError
from sitepose.io.video import Frame
from sitepose.markers.detect import DetectorConfig, TagDetector
from sitepose.markers.rig import rig_from_dict
from sitepose.markers.track import MarkerTracker

runner = CliRunner()
RIG = {"tag_size_m": 0.15, "links": {"boom": {"tags": [0, 1]}}}


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"quad_decimate": 1e9}, "quad_decimate"), ({"quad_decimate": 0.5}, "quad_decimate"),
    ({"nthreads": 100000}, "nthreads"), ({"quad_sigma": 1e6}, "quad_sigma_px"),
    ({"max_hamming": 9, "backend": "pupil"}, "max_hamming"), ({"min_decision_margin": float("nan")}, "margin"),
])
def test_detector_config_ranges(kwargs, match):
    with pytest.raises(InputError, match=match):
        DetectorConfig(**kwargs)


@pytest.mark.parametrize(("change", "match"), [
    ({"detector": {"quad_decimate": 100000}}, "quad_decimate"), ({"detector": {"nthreads": 0}}, "nthreads"),
    ({"detector": {"full_scan_every_frames": 0}}, "full_scan_every_frames"), ({"tag_size_m": 1e9}, "tag_size_m"),
    ({"camera": {"fx_px": 1e12, "fy_px": 1, "cx_px": 0, "cy_px": 0}}, "fx_px"),
    ({"camera": "nope.yaml"}, "no such camera file"), ({"filter": {"kind": "median"}}, "filter.kind"),
])
def test_rig_ranges(change, match):
    with pytest.raises(InputError, match=match):
        rig_from_dict({**RIG, **change})


def test_v1_rig_names_read_with_one_warning(capsys):
    rig = rig_from_dict({**RIG, "camera": {"fx": 900, "fy": 900, "cx": 320, "cy": 240},
                         "detector": {"full_scan_every": 5}}, "old.yaml")
    assert rig.camera.fx == 900 and rig.spec.detector.full_scan_every_frames == 5
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning: old.yaml: 'camera.fx'") and "full_scan_every_frames" in err[0]


@pytest.mark.parametrize("shape", [(1, 1), (1, 8000), (8000, 1), (3, 3), (16, 16)])
def test_tiny_and_thin_images_never_reach_the_library(shape):
    det = TagDetector(DetectorConfig(quad_decimate=8.0))
    assert det.image_problem(shape) is not None
    assert det.detect(np.full(shape, 128, np.uint8)) == []
    with pytest.raises(InputError, match="too small"):
        det.detect_raw(np.full(shape, 128, np.uint8))


def test_tracker_records_a_tiny_frame_and_goes_on():
    tracker = MarkerTracker(rig_from_dict(RIG))
    rec = tracker.process(Frame(0, 0.0, np.zeros((1, 8000, 3), np.uint8)))
    assert rec["boom_abs_deg"] is None and rec["boom_status"] == "lost" and "too small" in rec["reason"]
    rec = tracker.process(Frame(1, 0.1, np.full((480, 640, 3), 128, np.uint8)))
    assert rec["boom_status"] == "lost" and rec["reason"].startswith("boom:")


def test_tiny_images_in_a_fresh_process_exit_cleanly():
    # In a child process, so that a regression (a segfault in the C library) fails this test, not the run.
    code = ("import numpy as np\nfrom sitepose.markers.detect import TagDetector, DetectorConfig\n"
            "for b in ('apriltag', 'pupil'):\n"
            "    d = TagDetector(DetectorConfig(backend=b))\n"
            "    for s in ((1, 1), (1, 8000), (8000, 1), (2, 2)):\n"
            "        assert d.detect(np.zeros(s, np.uint8)) == []\n"
            "print('ok')\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr


def test_cli_bad_options_one_line(tmp_path):
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump({**RIG, "detector": {"quad_decimate": 1e6}}))
    res = runner.invoke(app, ["markers", "track", str(tmp_path), "--rig", str(rig), "--out", str(tmp_path / "o.jsonl")])
    assert res.exit_code == 2 and res.output.count("\n") == 1 and "quad_decimate" in res.output
    res = runner.invoke(app, ["markers", "board", "--out", str(tmp_path / "b.png"), "--dpi", "5"])
    assert res.exit_code == 2 and "dpi" in res.output
    res = runner.invoke(app, ["markers", "board", "--out", str(tmp_path / "b.svg")])
    assert res.exit_code == 2 and ".png or .pdf" in res.output
