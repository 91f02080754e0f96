"""Safety alerts on scripted scenes with known geometry; the scene generator here is independent of the code
(closed-form planar arm, a worker as a vertical pole of joints), and the truth is computed from it directly."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from sitepose.cli.main import app
from sitepose.cli.safety import geometry_lookup
from sitepose.errors import InputError
from sitepose.io.machines import load_machine
from sitepose.safety.records import V1Warner, read_records
from sitepose.safety.site import SiteFile, load_site
from sitepose.safety.stream import alert_stream

MID = load_machine("midsize-20t")
GEOM = geometry_lookup("midsize-20t")
HZ = 2.0  # LiDAR-like machine updates


def pole(x, y, z0=0.1, z1=1.7):
    """A worker as 18 joints on one vertical line at (x, y): every joint's horizontal distance is exact."""
    return np.stack([np.full(18, x), np.full(18, y), np.linspace(z0, z1, 18)], 1)


def lidar_update(t, swing_deg=0.0, boom=0.0, stick_rel=0.0, bucket_rel=0.0, v1=True, base=(0.0, 0.0, 0.0)):
    names = ("boom_deg", "arm_deg", "bucket_deg") if v1 else ("boom_abs_deg", "stick_rel_deg", "bucket_rel_deg")
    e = {"id": 0, "base_m": list(base), "track_yaw_deg": 0.0, "swing_deg": swing_deg,
         names[0]: boom, names[1]: stick_rel, names[2]: bucket_rel, "reason": None}
    return {"update": int(t * HZ + 0.5), "t_s": t, "clock": "stream", "excavators": [e]}


def worker_rec(t, joints, person=0):
    return {"frame": int(t * 30 + 0.5), "t_s": t, "clock": "stream", "person": person, "status": "ok",
            "xyz_m": joints.tolist()}


def run(mrec, wrec, site: SiteFile):
    warnings = []
    alerts = list(alert_stream(mrec, wrec, site, GEOM, V1Warner("m.jsonl", warnings)))
    return alerts, warnings


def active_updates(alerts, kind):
    """Update times at which an alert of ``kind`` was active (start or continue)."""
    return sorted({a["t_s"] for a in alerts if a["alert"] == kind and a["event"] in ("start", "continue")})


def test_worker_walking_through_the_swing_radius():
    # Arm straight out along +x (all angles 0): reach = foot x + boom + stick + bucket, plus half the link width.
    reach = 0.15 + 5.6 + 2.7 + 1.45 + MID.body.link_width_m / 2
    margin = 0.5
    site = SiteFile.model_validate({"thresholds": {"swing_margin_m": margin, "clearance_m": 0.01,
                                                   "danger_m": 0.0}})
    ts = np.arange(0, 40, 1 / HZ)
    mrec = [lidar_update(t) for t in ts]
    # the worker walks along y = 3 m at 1 m/s from x = -20 m, sampled at 30 Hz
    tw = np.arange(0, 40, 1 / 30)
    wrec = [worker_rec(t, pole(-20 + t, 3.0)) for t in tw]
    alerts, warnings = run(mrec, wrec, site)
    truth = [t for t in ts if np.hypot(-20 + t, 3.0) < reach + margin]
    got = active_updates(alerts, "swing_radius")
    assert truth and got
    # every update of the truth alerted; no alert more than one update outside it
    assert set(truth) <= set(got)
    assert min(got) >= min(truth) - 1 / HZ and max(got) <= max(truth) + 1 / HZ
    assert [a["event"] for a in alerts if a["alert"] == "swing_radius"].count("start") == 1
    end = [a for a in alerts if a["alert"] == "swing_radius" and a["event"] == "end"]
    assert len(end) == 1 and end[0]["t_s"] == pytest.approx(max(got) + 1 / HZ)
    a0 = next(a for a in alerts if a["event"] == "start")
    assert a0["machine_record"]["source"] == "lidar" and a0["worker_record"]["person"] == 0
    assert a0["swing_radius_m"] == pytest.approx(reach, abs=1e-3)
    # v1 names read with one warning each
    assert len(warnings) == 3 and all("v1 name" in w for w in warnings)


def test_clearance_to_the_house_is_exact_and_banded():
    # Arm raised straight up (boom 90 deg, stick and bucket straight): the nearest part to a worker beside the
    # machine on -y is the house (or the tracks, both boxes), so the clearance is a box distance.
    site = SiteFile.model_validate({"thresholds": {"clearance_m": 3.0, "danger_m": 1.0, "swing_margin_m": 0.0}})
    b = MID.body
    ys = np.array([-7.0, -5.0, -3.0, -2.0])
    mrec = [lidar_update(i / HZ, boom=90.0, v1=False) for i in range(len(ys))]
    wrec = [worker_rec(i / HZ, pole(0.0, y, 0.1, 1.5)) for i, y in enumerate(ys)]
    alerts, _ = run(mrec, wrec, site)
    expected = np.abs(ys) - max(b.house_width_m, b.track_width_m) / 2
    got = {a["t_s"]: a for a in alerts if a["alert"] == "clearance" and a["event"] != "end"}
    for i, d in enumerate(expected):
        t = i / HZ
        if d < 3.0:
            assert got[t]["distance_m"] == pytest.approx(d, abs=1e-4)
            assert got[t]["severity"] == ("danger" if d < 1.0 else "warning")
            assert got[t]["part"] in ("house", "tracks")
        else:
            assert t not in got


def test_bucket_crossing_dig_depth():
    site = SiteFile.model_validate({"thresholds": {"dig_depth_m": 1.5, "grade_z_m": 0.0}})
    ts = np.arange(0, 20, 1 / HZ)
    boom = 10 - 3.0 * ts  # boom lowers from +10 deg to -47 deg; stick hangs at -80 deg abs, bucket at -100 deg abs
    mrec = [lidar_update(t, boom=b, stick_rel=-80 - b, bucket_rel=-20) for t, b in zip(ts, boom)]
    alerts, _ = run(mrec, [], site)
    a1, a2, a3 = np.radians(boom), np.radians(-80.0), np.radians(-100.0)
    tip_z = 1.95 + 5.6 * np.sin(a1) + 2.7 * np.sin(a2) + 1.45 * np.sin(a3)
    truth = ts[-tip_z > 1.5]
    got = active_updates(alerts, "dig_depth")
    assert len(truth) and got == pytest.approx(list(truth))
    d = {a["t_s"]: a["distance_m"] for a in alerts if a["alert"] == "dig_depth" and a["event"] != "end"}
    for t, z in zip(ts, tip_z):
        if t in d:
            assert d[t] == pytest.approx(-z, abs=1e-4)


def test_bucket_near_a_utility_line_and_a_box():
    site = SiteFile.model_validate({"utilities": [
        {"name": "gas", "line_m": [[-50, 0, -1.0], [50, 0, -1.0]], "radius_m": 0.1, "clearance_m": 1.0},
        {"name": "vault", "box_min_m": [-1, 20, -3], "box_max_m": [1, 22, 0]}]})
    # machine at y = -6 with the bucket hanging straight down at reach ~ 4.5 m; it slides in +y toward the pipe
    ys = np.arange(-6.0, 6.0, 0.5)
    mrec = [lidar_update(i / HZ, boom=-20.0, stick_rel=-50.0, bucket_rel=-20.0, base=(-4.5, y, 0.0))
            for i, y in enumerate(ys)]
    alerts, _ = run(mrec, [], site)
    # bucket segment (stick-bucket pin to tip) in world, closed form; its distance to the pipe axis (y=0, z=-1)
    a = np.radians([-20.0, -70.0, -90.0])
    x2 = -4.5 + 0.15 + 5.6 * np.cos(a[0]) + 2.7 * np.cos(a[1])
    z2 = 1.95 + 5.6 * np.sin(a[0]) + 2.7 * np.sin(a[1])
    z3 = z2 - 1.45
    assert abs(x2) < 5  # the bucket is over the pipe's line somewhere
    # vertical bucket segment at (x2, y) from z3 to z2: nearest z to -1
    zc = np.clip(-1.0, z3, z2)
    dist = np.hypot(ys, zc + 1.0) - 0.1 - MID.body.bucket_width_m / 2
    truth = [i / HZ for i, d in enumerate(dist) if d < 1.0]
    assert truth
    assert active_updates(alerts, "utility") == pytest.approx(truth)
    assert {a["utility"] for a in alerts} == {"gas"}


@settings(max_examples=40, deadline=None)
@given(st.floats(-15, 15), st.floats(-15, 15), st.floats(-180, 180))
def test_swing_alert_iff_inside_the_reach(x, y, swing):
    reach = 0.15 + 5.6 + 2.7 + 1.45 + MID.body.link_width_m / 2
    site = SiteFile.model_validate({"thresholds": {"swing_margin_m": 0.0}})
    alerts, _ = run([lidar_update(0.0, swing_deg=swing)], [worker_rec(0.0, pole(x, y))], site)
    r = np.hypot(x, y)
    if abs(r - reach) > 1e-6:
        assert any(a["alert"] == "swing_radius" for a in alerts) == (r < reach)


def test_markers_stream_uses_the_site_placement():
    site = SiteFile.model_validate({"machines": [{"id": "ex1", "base_m": [10, 0, 0], "heading_deg": 90,
                                                  "swing_radius_m": 6.0}],
                                    "thresholds": {"swing_margin_m": 0.0, "clearance_m": 0.1, "danger_m": 0.0}})
    m = [{"frame": 0, "t_s": 0.0, "clock": "stream", "boom_abs_deg": 0.0, "stick_abs_deg": 0.0,
          "bucket_abs_deg": 0.0}]
    alerts, _ = run(m, [worker_rec(0.0, pole(4.5, 0))], site)  # behind the machine, 5.5 m from its axis
    assert [a["alert"] for a in alerts] == ["swing_radius"] and alerts[0]["machine"] == "ex1"
    alerts, _ = run(m, [worker_rec(0.0, pole(3.5, 0))], site)
    assert alerts == []
    # heading 90 deg: the straight arm lies along +y from the base, so a worker on that line touches the boom
    alerts, _ = run(m, [worker_rec(0.0, pole(10, 4.0, 0.1, 2.5))], site)
    c = [a for a in alerts if a["alert"] == "clearance"]
    assert len(c) == 1 and c[0]["part"] == "boom" and c[0]["severity"] == "danger"


def test_join_tolerance_drops_far_workers():
    site = SiteFile.model_validate({"thresholds": {"join_tolerance_s": 0.1}})
    alerts, _ = run([lidar_update(0.0)], [worker_rec(0.5, pole(2, 0))], site)
    assert alerts == []


@pytest.mark.parametrize("body, match", [
    ("thresholds: {danger_m: 4, clearance_m: 3}", "danger_m .* must not exceed clearance_m"),
    ("thresholds: {clearance_m: -1}", "thresholds.clearance_m"),
    ("thresholds: {clerance_m: 1}", "thresholds.clerance_m"),
    ("utilities: [{name: a, line_m: [[0, 0, 0]]}]", "at least two points"),
    ("utilities: [{name: a, box_min_m: [0, 0, 0], box_max_m: [1, -1, 1]}]", "box_min_m must be below"),
    ("utilities: [{name: a}]", "either line_m or box"),
    ("sources: [{name: a, out: x}, {name: a, out: y}]", "unique"),
])
def test_site_file_validation(tmp_path, body, match):
    p = tmp_path / "site.yaml"
    p.write_text(body)
    with pytest.raises(InputError, match=match):
        load_site(p)


def test_cli_writes_alerts_and_rejects_bad_input(tmp_path):
    m = tmp_path / "scan.jsonl"
    w = tmp_path / "poses.jsonl"
    m.write_text("".join(json.dumps(lidar_update(t)) + "\n" for t in (0.0, 0.5, 1.0)))
    w.write_text("".join(json.dumps(worker_rec(t, pole(4.0 + 10 * t, 0.5))) + "\n" for t in (0.0, 0.5, 1.0)))
    site = tmp_path / "site.yaml"
    site.write_text("thresholds: {clearance_m: 2.0, danger_m: 0.5}\n")
    out = tmp_path / "alerts.jsonl"
    r = CliRunner().invoke(app, ["safety", str(m), str(w), "--site", str(site), "--out", str(out)])
    assert r.exit_code == 0, r.output
    recs = read_records(out)
    assert {a["alert"] for a in recs} >= {"swing_radius", "clearance"}
    assert recs[0]["event"] == "start" and recs[-1]["event"] == "end"
    site.write_text("thresholds: {dig_depth_m: -1}\n")
    r = CliRunner().invoke(app, ["safety", str(m), str(w), "--site", str(site), "--out", str(out)])
    assert r.exit_code == 2 and "error:" in r.output and "thresholds.dig_depth_m" in r.output
    r = CliRunner().invoke(app, ["safety", str(w), "--out", str(out)])
    assert r.exit_code == 2 and "not a machine stream" in r.output
