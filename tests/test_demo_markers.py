"""The marker demo section and ROI tracking."""

from __future__ import annotations

import numpy as np

from sitepose.demo import STAGES
from sitepose.demo.markers import demo_section
from sitepose.markers.detect import TagDetector, to_gray
from sitepose.markers.track import RoiDetector
from sitepose.synthetic.marker_scene import make_marker_scene, render_marker_frame, sweep_inclinations_deg


def test_demo_section(tmp_path):
    assert ("Marker arm monitoring", demo_section) in STAGES
    s = demo_section(tmp_path, np.random.default_rng(0))
    assert s.ok, s.body_html[:500]
    assert (tmp_path / "markers_overlay.png").stat().st_size > 10_000
    assert (tmp_path / "markers_traces.png").stat().st_size > 10_000
    assert s.metrics["pnp_boom_err_deg"] < 0.5 and s.metrics["planar_boom_err_deg"] > 1.0
    assert s.metrics["timelapse_boom_measured_pct"] == 100.0 and s.metrics["timelapse_boom_err_deg"] < 0.5


def test_roi_detection_matches_full_frame():
    scene = make_marker_scene(rng=0, width_px=960, height_px=540, distance_m=4.5)
    truth, _ = sweep_inclinations_deg(12)
    det = TagDetector()
    roi = RoiDetector(det, {0, 1, 2, 3}, full_scan_every=100)
    for i, a in enumerate(truth):
        gray = to_gray(render_marker_frame(scene, a, rng=i).image)
        if i == 6:
            gray[:, :] = 128  # no tags: the ROI misses and falls back to a full scan
        full, fast = det.detect(gray), roi.detect(gray)
        assert [d.tag_id for d in fast] == [d.tag_id for d in full]
        for f, r in zip(full, fast, strict=True):
            assert np.abs(f.corners_px - r.corners_px).max() < 0.3
    assert roi.full_scans == 3  # the first frame, the blank frame, the frame after it
