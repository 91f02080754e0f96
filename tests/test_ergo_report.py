"""The demo section and the HTML/CSV report built from scored records."""

import csv

import numpy as np

from sitepose.demo.ergonomics import demo_section
from sitepose.ergonomics.joint_angles import ErgoContext
from sitepose.ergonomics.report import band_times, write_report
from sitepose.ergonomics.scoring import score_joints
from sitepose.synthetic.workers import activity_motion


def test_demo_section_runs_and_reports_differences(tmp_path):
    s = demo_section(tmp_path, np.random.default_rng(0))
    assert s.ok and s.metrics["activities"] == 14
    assert 0 <= s.metrics["rula_abs_diff"] < 2 and 0 <= s.metrics["reba_abs_diff"] < 3
    assert (tmp_path / "ergo_demo_bands.png").stat().st_size > 1000


def _records(n=30):
    m = activity_motion("lifting_both_hands", n, rng=0)
    s = score_joints(m.joints_m, ErgoContext(**m.context))
    recs = [{"frame": i, "t_s": i / 30, "person": 0, **s.record(i), "quality": {"ok": True}} for i in range(n)]
    recs.append({"frame": n, "t_s": n / 30, "status": "no person", "reba": None, "rula": None})
    return recs


def test_band_times_sum_to_all_scored_frames():
    recs = _records()
    rows = band_times(recs, 1 / 30)
    assert sum(r["frames"] for r in rows if r["method"] == "REBA") == 30
    assert abs(sum(r["share_pct"] for r in rows if r["method"] == "RULA") - 100) < 1e-9


def test_report_files_and_worst_frame(tmp_path):
    recs = _records()
    page = write_report(tmp_path, recs, 1 / 30)
    text = page.read_text()
    worst = max(r["reba"]["score"] for r in recs if r.get("reba"))
    assert f"REBA {worst}" in text and "Not observed" in text and "load_kg" in text
    rows = list(csv.DictReader((tmp_path / "scores.csv").read_text().splitlines()))
    assert len(rows) == 31 and rows[-1]["status"] == "no person" and rows[0]["reba"] != ""
    assert (tmp_path / "ergo_timeseries.png").exists() and (tmp_path / "ergo_sides.png").exists()
    pdf = (tmp_path / "report.pdf").read_bytes()
    assert pdf.startswith(b"%PDF") and pdf.count(b"/Type /Page") >= 3
