import json
import re

from sitepose.cli.demo import run_demo
from sitepose.demo import STAGES


def test_demo_writes_report_with_kinematics_stage(tmp_path):
    index, sections = run_demo(tmp_path, stages=STAGES[:1])
    html = index.read_text()
    assert index.name == "index.html" and "Excavator model" in html
    assert all(s.ok for s in sections)
    assert (tmp_path / "kinematics_tip_error.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "summary.json").read_text())["Excavator model"]["ok"] is True


def test_demo_shows_a_failed_stage(tmp_path):
    def no_such_section(out, rng):
        raise RuntimeError("no_such_section: this stage is broken")

    index, sections = run_demo(tmp_path, stages=(("Broken", no_such_section),))
    assert not sections[0].ok and "no_such_section: this stage is broken" in index.read_text()


def test_full_demo_every_stage_ok(tmp_path):
    from typer.testing import CliRunner

    from sitepose.cli.main import app

    r = CliRunner().invoke(app, ["demo", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert list(summary) == [title for title, _ in STAGES]
    assert all(v["ok"] for v in summary.values())
    # The page a person reads: no raw Python values, no exponents, every figure and video it names beside it.
    html = (tmp_path / "index.html").read_text()
    assert not re.search(r"\{'|\['|e\+0\d|e-0\d|np\.float|\bNone\b|\bnan\b", html)
    for name in re.findall(r'(?:src|poster)=["\']([^"\']+)["\']', html):
        assert (tmp_path / name).stat().st_size > 1000, name
    assert '<video' in html and (tmp_path / "markers_overlay.mp4").read_bytes()[4:8] == b"ftyp"
