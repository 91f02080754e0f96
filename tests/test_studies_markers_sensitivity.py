"""The sensitivity study on a reduced grid: files, published numbers beside ours, the methods' ordering."""

from __future__ import annotations

import csv

from typer.testing import CliRunner

from sitepose.cli.main import app
from sitepose.studies.markers_sensitivity import full_grid, quick_grid


def test_full_grid_is_the_studys():
    grid = {t.key: t for t in full_grid()}
    assert list(grid) == ["table1", "table3", "table4", "table5", "table6"]
    assert [c["off_normal_deg"] for c in grid["table3"].cells] == [0, 5, 10, 15, 20, 25, 30]
    assert [c["rate_rad_s"] for c in grid["table6"].cells] == [0.134, 0.268, 0.402, 0.535]
    assert len(grid["table1"].cells) == 40
    assert all(len(t.cells) == 2 for t in quick_grid())


def test_quick_study_through_the_cli(tmp_path):
    res = CliRunner().invoke(app, ["markers", "sensitivity", "--out", str(tmp_path), "--quick", "--frames", "3"])
    assert res.exit_code == 0, res.output
    for key in ("table1", "table3", "table4", "table5", "table6"):
        assert (tmp_path / f"{key}.csv").is_file() and (tmp_path / f"{key}.png").stat().st_size > 1000
    md = (tmp_path / "sensitivity.md").read_text()
    assert "| 30 | 3.24 |" in md and "| 0 | 0.39 |" in md and "5.5 m" in md
    rows = list(csv.DictReader((tmp_path / "table3.csv").read_text().splitlines()))
    normal, oblique = rows
    assert float(normal["detection_rate"]) == 1.0
    assert float(normal["planar_mean_deg"]) < 0.2
    # The study's method loses accuracy off-normal; pnp does not.
    assert float(oblique["planar_mean_deg"]) > 1.0 > 0.5 > float(oblique["pnp_mean_deg"])
