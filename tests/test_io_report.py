"""The report a person reads: numbers with their units and sensible precision, no raw Python values, videos."""

import re

import numpy as np
import pytest

from sitepose.io.report import Section, format_number, label_for, metrics_table, render_report, table_html, video_html


@pytest.mark.parametrize(("value", "text"), [
    (5712.4, "5,712"), (123.456, "123"), (12.345, "12.3"), (1.2345, "1.23"), (0.012345, "0.012"), (0.0, "0.00"),
    (-0.5, "-0.5"), (float("nan"), "n/a"), (3e-7, "3.0e-07")])
def test_numbers_read_without_exponents(value, text):
    assert format_number(value) == text


@pytest.mark.parametrize(("key", "label"), [
    ("lab10_3d_median_mm", "lab10 3d median (mm)"), ("tip_error_m", "tip error (m)"),
    ("boom_err_deg", "boom err (deg)"),
    ("share_pct", "share (%)"), ("update_ms", "update (ms)"), ("machines", "machines")])
def test_metric_names_become_labels_with_units(key, label):
    assert label_for(key) == label


def test_tables_show_no_python_reprs():
    html = table_html([{"stage": "fit", "time (ms)": np.float64(5712.4), "ok": True, "per link": {"boom": 0.25},
                        "ids": [1, 2], "none": None}])
    assert "5,712" in html and "yes" in html and "boom: 0.25" in html and "1, 2" in html
    assert not re.search(r"\{'|\['|e\+0|np\.float|None", html)
    assert table_html([{"x": 1.23456}], {"x": "{:.1f}"}).count("1.2<") == 1
    assert "(mm)" in metrics_table({"err_mm": 5700.0}) and "5,700" in metrics_table({"err_mm": 5700.0})


def test_report_embeds_a_video_beside_it(tmp_path):
    page = render_report(tmp_path / "index.html", "t", [Section("s", video_html("a b.mp4", "cap", poster="p.png"))])
    html = page.read_text()
    assert '<video controls muted loop playsinline preload="metadata" poster="p.png" src="a b.mp4">' in html
    assert '<a href="a b.mp4">' in html and "<figcaption>cap</figcaption>" in html
