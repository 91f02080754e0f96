"""Excavator fit, targets, gate, the whole update, baselines and the CLI, on simulated truth."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from sitepose.cli.main import app
from sitepose.lidar.baselines import icp_register, line_fit_end_effector
from sitepose.lidar.excavator import estimate_excavator
from sitepose.lidar.gate import SmoothMotionGate, gate_step
from sitepose.lidar.ground import voxel_downsample
from sitepose.lidar.objects import estimate_target
from sitepose.lidar.workspace import WorkspaceTracker, process_update
from sitepose.studies.lidar_scene import LABELS, random_scene, simulate_update, small_excavator

DATA = Path(__file__).parent / "data" / "lidar"


@pytest.fixture(scope="module")
def two_machines():
    scene = random_scene(5, n_excavators=2)
    return simulate_update(scene, rng=5, n_slices=3)


def test_excavator_fit_on_its_true_points(two_machines):
    u = two_machines
    for k, tr in enumerate(u.truth["excavators"]):
        pts = voxel_downsample(u.points_m[(u.labels == LABELS["excavator"]) & (u.instance == k)], 0.1).points_m
        e = estimate_excavator(pts, small_excavator(), rng=0)
        assert e and e.tool == tr["tool"]
        assert np.linalg.norm(e.end_effector_m - tr["end_effector_m"]) < 0.25
        assert np.linalg.norm(e.base_m[:2] - tr["base_m"][:2]) < 0.1
        assert abs(e.boom_deg - tr["boom_deg"]) < 3
        assert np.all(e.end_effector_std_m > 0)
    assert not estimate_excavator(np.zeros((5, 3)), small_excavator())


def test_two_excavators_found_with_their_own_end_effectors(two_machines):
    u = two_machines
    r = process_update(u.points_m, with_segments=True)
    assert len(r.excavators) == 2 and not r.reason
    ees = [e.end_effector_m for _, e in r.excavators]
    for tr in u.truth["excavators"]:
        assert min(np.linalg.norm(ee - tr["end_effector_m"]) for ee in ees) < 0.25
    # distances against the truth of each machine's nearest target
    for tr in u.truth["excavators"]:
        k = int(np.argmin([np.linalg.norm(e.base_m - tr["base_m"]) for _, e in r.excavators]))
        td = min((d for d in u.truth["distances"] if d["excavator"] == tr["id"]), key=lambda d: d["d1_m"])
        ed = min((d for d in r.distances if d["excavator"] == k), key=lambda d: d["d1_m"])
        for key in ("d1_m", "d2_m", "d3_m"):
            assert abs(ed[key] - td[key]) < 0.25
    # segmentation: most true excavator points are labelled excavator (segment 3), ground mostly ground (0)
    assert np.mean(r.point_segments[u.labels == LABELS["excavator"]] == 3) > 0.85
    assert np.mean(r.point_segments[u.labels == LABELS["ground"]] == 0) > 0.95
    d = r.to_dict()
    assert set(d) >= {"update", "ground", "excavators", "targets", "distances"}
    assert set(d["excavators"][0]) >= {"id", "method", "base_m", "swing_deg", "boom_abs_deg", "stick_rel_deg",
                                       "bucket_rel_deg", "tip_m", "gripper_opening_deg", "reason"}
    e0 = d["excavators"][0]
    assert e0["reason"] is None and e0["stick_abs_deg"] == pytest.approx(e0["boom_abs_deg"] + e0["stick_rel_deg"])
    assert set(d["targets"][0]) >= {"id", "centroid_m", "yaw_deg", "size_m"}


def test_target_box_from_the_hull():
    rng = np.random.default_rng(0)
    a = np.radians(30)
    local = rng.uniform([-0.6, -0.4, 0], [0.6, 0.4, 0.9], (3000, 3))
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    pts = local @ rot.T + [5, 2, 0]
    t = estimate_target(pts, pts[:, 2])
    np.testing.assert_allclose(t.centroid_m, [5, 2, 0.45], atol=0.03)
    assert t.yaw_deg == pytest.approx(30, abs=2) and np.allclose(t.size_m, [1.2, 0.8, 0.9], atol=0.05)


def test_gate_drops_jumps_and_reseeds():
    assert gate_step(None, [0, 0, 0], 1.0).accepted
    d = gate_step([0, 0, 0], [3, 0, 0], 1.0, max_speed_m_s=1.0)
    assert not d.accepted and "jump" in d.reason and np.allclose(d.value_m, 0)
    assert not gate_step([0, 0, 0], [np.nan, 0, 0], 1.0).accepted
    g = SmoothMotionGate(max_speed_m_s=1.0, reset_after=2)
    assert g(0, [0, 0, 0], 0.0).accepted
    assert not g(0, [5, 0, 0], 1.0).accepted
    assert g(0, [5, 0, 0], 2.0).accepted                          # re-seeded after repeated consistent jumps


def test_bad_updates_do_not_crash_and_the_stream_goes_on(two_machines):
    assert process_update(np.zeros((0, 3))).reason.startswith("empty")
    assert "empty" in process_update(np.full((10, 3), np.nan)).reason
    wall = np.c_[np.zeros(3000), np.random.default_rng(0).uniform(-5, 5, (3000, 2))]
    assert "ground" in process_update(wall).reason
    noisy = two_machines.points_m.copy()
    noisy[::50] = np.nan
    r = process_update(noisy)
    assert r.n_dropped == len(noisy[::50]) and len(r.excavators) == 2
    tr = WorkspaceTracker()
    out = [tr.step(p, i, 2.4 * i) for i, p in enumerate([two_machines.points_m, np.zeros((0, 3)), np.ones(7),
                                                          two_machines.points_m])]
    assert out[1].reason and isinstance(out[2], dict) and "reason" in out[2]
    assert [i for i, _ in out[0].excavators] == [i for i, _ in out[3].excavators]   # stable ids


def test_line_fit_baseline_and_icp_on_the_real_pair():
    from sitepose.lidar.io import read_points

    s = read_points(DATA / "icp_pair" / "source.ply")[:, :3]
    t = read_points(DATA / "icp_pair" / "target.ply")[:, :3]
    truth = np.loadtxt(DATA / "icp_pair" / "T_target_source.txt")
    r = icp_register(s, t, None, 1.0, 60, point_to_plane=True)
    r = icp_register(s, t, r["transform"], 0.3, 60, point_to_plane=True)
    err = np.linalg.inv(truth) @ r["transform"]
    assert np.linalg.norm(err[:3, 3]) < 0.05                     # the pair is 0.50 m, 0.7 deg apart
    assert np.degrees(np.arccos(np.clip((np.trace(err[:3, :3]) - 1) / 2, -1, 1))) < 0.3
    arm = np.c_[np.linspace(2, 5, 50), np.zeros(50), np.linspace(2.5, 1, 50)]
    body = np.random.default_rng(0).uniform([-1, -1, 0.1], [1, 1, 1.3], (300, 3))
    b = line_fit_end_effector(np.vstack([body, arm]), small_excavator())
    np.testing.assert_allclose(b.end_effector_m, [5, 0, 1], atol=0.05)


def test_cli_synth_scan_process_resolution(tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["synth", "scan", "--out", str(tmp_path / "s"), "--updates", "2", "--seed", "2"])
    assert res.exit_code == 0, res.output
    (tmp_path / "s" / "zz_bad.npy").write_bytes(b"junk")
    out = tmp_path / "ws.json"
    res = runner.invoke(app, ["scan", "process", str(tmp_path / "s"), "--out", str(out), "--ply-dir",
                              str(tmp_path / "ply"), "--snapshot", str(tmp_path / "snap.png"), "--record",
                              str(tmp_path / "rec.mcap")])
    assert res.exit_code == 0, res.output
    import json

    ups = json.loads(out.read_text())["updates"]
    assert len(ups) == 3 and len(ups[0]["excavators"]) == len(ups[1]["excavators"]) == 2 and ups[2]["reason"]
    res = runner.invoke(app, ["scan", "process", str(tmp_path / "s"), "--out", str(tmp_path / "cold.json"),
                              "--no-warm-start"])
    cold = json.loads((tmp_path / "cold.json").read_text())["updates"]
    assert res.exit_code == 0 and len(cold[1]["excavators"]) == 2
    for w, c in zip(ups[1]["excavators"], cold[1]["excavators"], strict=True):     # same machines, same ids
        assert w["id"] == c["id"] and np.linalg.norm(np.subtract(w["base_m"], c["base_m"])) < 0.3
    assert (tmp_path / "ply" / "update_00000.ply").exists() and (tmp_path / "snap.png").stat().st_size > 10000
    from mcap.reader import make_reader

    with open(tmp_path / "rec.mcap", "rb") as f:
        msgs = [(c.topic, s.name, json.loads(m.data)) for s, c, m in make_reader(f).iter_messages()]
    assert [(t, n) for t, n, _ in msgs] == [("/lidar/points", "foxglove.PointCloud"),
                                            ("/lidar/scene", "foxglove.SceneUpdate")] * 2
    assert sum(e["id"].startswith("excavator") for e in msgs[1][2]["entities"]) == 2
    res = runner.invoke(app, ["scan", "process", str(tmp_path / "nope.xyz"), "--out", str(out)])
    assert res.exit_code == 2 and "error:" in res.output
    res = runner.invoke(app, ["scan", "resolution"])
    assert res.exit_code == 0 and "720" in res.output and "2.5" in res.output
    res = runner.invoke(app, ["scan", "evaluate", "--trials", "1", "--out", str(tmp_path / "t2.json")])
    assert res.exit_code == 0, res.output
    t2 = json.loads((tmp_path / "t2.json").read_text())
    assert [r["method"] for r in t2["table2"]] == ["line fitting", "ICP", "kinematic fit (ours)"]
    assert t2["machines_found"] == 2 and t2["methods"]["kinematic_fit"]["d1"]["n"] == 2


@pytest.mark.parametrize("warm_start", [True, False])
def test_real_indoor_scan_has_no_excavator_on_any_message(warm_start):
    from sitepose.lidar.io import _packet_chunks
    from sitepose.lidar.workspace import WorkspaceConfig

    tracker = WorkspaceTracker(WorkspaceConfig(warm_start=warm_start))
    _no_excavator_on_any_message(tracker, _packet_chunks, shape_needed=True)


def test_real_indoor_scan_has_no_excavator_on_any_message_with_estimated_geometry():
    from sitepose.lidar.io import _packet_chunks
    from sitepose.lidar.workspace import WorkspaceConfig

    tracker = WorkspaceTracker(WorkspaceConfig(estimate_geometry=True))
    _no_excavator_on_any_message(tracker, _packet_chunks, shape_needed=False)


def _no_excavator_on_any_message(tracker, _packet_chunks, shape_needed):
    chunks = list(_packet_chunks(DATA / "vlp16_nebula" / "1673400471837873222", None))
    assert len(chunks) == 4 and all(not err for _, _, err in chunks)
    reasons = []
    for i, (name, dec, _) in enumerate(chunks):      # every message: issue #17 found a phantom on the second
        r = tracker.step(dec.xyz_m, i, float(dec.t_s.min()))
        assert r.ground and not r.excavators and r.reason == "no excavator found", name
        reasons += [c["reason"] for c in r.rejected]
    assert reasons and all("rms" in c or "points" in c or c.startswith("shape:") for c in reasons)
    if shape_needed:
        assert any(c.startswith("shape:") for c in reasons)       # the rms alone would have let one through


def test_real_indoor_scan_revolutions_have_no_excavator():
    from sitepose.lidar.io import read_updates

    ups = list(read_updates(DATA / "vlp16_nebula" / "1673400471837873222"))
    assert len(ups) == 4
    for u in ups:
        r = process_update(u.points_m)
        assert r.ground and not r.excavators, u.name


def test_shape_rules_reject_a_body_without_an_arm_and_an_arm_without_a_body(two_machines):
    from sitepose.lidar.excavator import fit_pose
    from sitepose.lidar.machine_model import machine_boxes, signed_distance_boxes
    from sitepose.lidar.shape import machine_shape_reason

    u = two_machines
    tr = u.truth["excavators"][0]
    pts = voxel_downsample(u.points_m[(u.labels == LABELS["excavator"]) & (u.instance == 0)], 0.1).points_m
    e = estimate_excavator(pts, small_excavator(), rng=0)
    base, psi, q = fit_pose(e.params)
    boxes = machine_boxes(small_excavator(), base, psi, q, e.tool, e.params[7] if e.tool == "gripper" else 0.0)
    assert machine_shape_reason(pts, boxes) == ""                  # scene ground at z = 0: ground frame
    names = np.array(boxes.names)
    near = np.abs(signed_distance_boxes(pts, boxes))
    part = names[near.argmin(0)]
    body_only = pts[np.isin(part, ["track", "house", "cab"])]
    assert machine_shape_reason(body_only, boxes).startswith("shape: no arm")
    lifted = pts[~np.isin(part, ["track"])] + [0, 0, 0.6]          # no tracks, nothing near the ground
    assert machine_shape_reason(lifted, boxes).startswith("shape: nothing on the ground")
    assert tr["tool"] == e.tool


def test_nonflat_ground_in_the_pipeline_labels_the_slope(two_machines):
    from sitepose.lidar.workspace import WorkspaceConfig

    u = two_machines
    flat = process_update(u.points_m, with_segments=True)
    slope = process_update(u.points_m, WorkspaceConfig(ground="nonflat"), with_segments=True)
    on_ground = u.labels == LABELS["ground"]
    assert np.mean(slope.point_segments[on_ground] == 0) > 0.99 > np.mean(flat.point_segments[on_ground] == 0)
    assert len(slope.excavators) == 2 and slope.to_dict()["ground"]["method"] == "nonflat"


def _boxes_reference(geometry, base, psi, q, tool, opening):
    """Boxes from core.kinematics' keypoints, one link at a time (the closed form's reference)."""
    from sitepose.core.kinematics import forward_kinematics

    c, s = np.cos(psi), np.sin(psi)
    kp = base + forward_kinematics(geometry, q) @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1.0]])
    heading = psi + q[0]
    v = np.array([-np.sin(heading), np.cos(heading), 0.0])
    links = [(kp[0], kp[1]), (kp[1], kp[2])]
    if tool == "gripper":
        axis = kp[3] - kp[2]
        w = np.cross(axis, v)
        links += [(kp[2], kp[2] + np.cos(a) * axis + np.sin(a) * w) for a in (opening / 2, -opening / 2)]
    else:
        links.append((kp[2], kp[3]))
    out = []
    for p0, p1 in links:
        u = (p1 - p0) / np.linalg.norm(p1 - p0)
        out.append(((p0 + p1) / 2, np.stack([u, v, np.cross(u, v)], 1), np.linalg.norm(p1 - p0) / 2))
    return out


@pytest.mark.parametrize("tool", ["bucket", "gripper"])
def test_closed_form_boxes_follow_the_kinematics(tool):
    from sitepose.lidar.machine_model import machine_boxes_batch

    g = small_excavator()
    rng = np.random.default_rng(2)
    k = 5
    base, psi = rng.normal(0, 3, (k, 3)), rng.uniform(-3, 3, k)
    q = g.limits.sample(k, rng)
    opening = rng.uniform(0.2, 1.5, k)
    c, r, h, names = machine_boxes_batch(g, base, psi, q, tool, opening)
    assert c.shape == (k, len(names), 3) and r.shape == (k, len(names), 3, 3)
    np.testing.assert_allclose(np.einsum("kbji,kbjl->kbil", r, r), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    for i in range(k):
        ref = _boxes_reference(g, base[i], psi[i], q[i], tool, opening[i])
        for j, (cc, rr, half_len) in enumerate(ref):
            np.testing.assert_allclose(c[i, 3 + j], cc, atol=1e-12)
            np.testing.assert_allclose(r[i, 3 + j], rr, atol=1e-12)
            assert abs(h[i, 3 + j, 0] - half_len) < 1e-12


def test_box_distance_and_fit_jacobian_against_direct_formulas():
    from sitepose.lidar import excavator as ex
    from sitepose.lidar.machine_model import machine_boxes, signed_distance_boxes

    g = small_excavator()
    rng = np.random.default_rng(1)
    b = machine_boxes(g, np.zeros(3), 0.3, [0.2, 0.5, -1.2, -0.4])
    p = rng.normal(0, 3, (400, 3))
    local = np.einsum("bnj,bji->bni", p[None] - b.centers_m[:, None], b.rotations)
    d = np.abs(local) - b.half_m[:, None]
    ref = np.linalg.norm(np.maximum(d, 0), axis=-1) + np.minimum(d.max(-1), 0)
    np.testing.assert_allclose(signed_distance_boxes(p, b), ref, atol=1e-12)
    # residuals and the batched forward-difference Jacobian agree with one-at-a-time evaluations
    x = np.array([0.1, -0.2, 0.3, 0.5, 0.6, -1.3, -0.5])
    pts = p[:150] * 0.5
    r0, jac = ex._residuals_and_jacobian(x, pts, g, "bucket")
    np.testing.assert_allclose(r0, ex._residuals(x, pts, g, "bucket"), atol=1e-12)
    fd = np.stack([(ex._residuals(x + 1e-4 * e, pts, g, "bucket") - r0) / 1e-4 for e in np.eye(len(x))], 1)
    agree = np.isclose(jac, fd, atol=1e-6).all(1)
    assert agree.mean() > 0.95            # differs only where a point's nearest box switches within the step


@given(st.lists(st.floats(0.0, 5.0), min_size=1, max_size=50), st.floats(0.01, 1.0))
@settings(max_examples=30, deadline=None)
def test_soft_l1_residuals_square_to_the_loss_and_differentiate(r, scale):
    from sitepose.lidar.excavator import soft_l1_residuals

    r = np.asarray(r)
    rt, d = soft_l1_residuals(r, scale)
    np.testing.assert_allclose(rt**2, 2 * scale**2 * (np.sqrt(1 + (r / scale) ** 2) - 1), rtol=1e-9, atol=1e-15)
    h = 1e-7
    fd = (soft_l1_residuals(r + h, scale)[0] - rt) / h
    np.testing.assert_allclose(d, fd, rtol=1e-4, atol=1e-4)
    assert np.all(d <= 1 + 1e-12) and np.all(d > 0)      # down-weights large distances, never up


def test_fit_recovers_a_known_pose_and_keeps_the_joint_limits():
    from sitepose.lidar import excavator as ex
    from sitepose.lidar.machine_model import machine_boxes_batch

    g = small_excavator()
    truth = np.array([1.0, -2.0, 0.4, 0.9, 0.6, -1.4, -0.6])
    # exact surface points: sample each box's faces
    c, r, h, _ = machine_boxes_batch(g, np.array([[truth[0], truth[1], 0.0]]), truth[2],
                                     np.array([[ex._wrap(truth[3] - truth[2]), *truth[4:]]]))
    rng = np.random.default_rng(0)
    pts = []
    for cc, rr, hh in zip(c[0], r[0], h[0]):
        u = rng.uniform(-1, 1, (80, 3))
        axis = rng.integers(0, 3, 80)
        u[np.arange(80), axis] = np.sign(u[np.arange(80), axis])
        pts.append(cc + (u * hh) @ rr.T)
    pts = np.concatenate(pts)
    start = truth + np.array([0.15, -0.1, 0.05, 0.08, 0.06, -0.08, 0.1])
    res = ex._fit(start, pts, g, "bucket", 60)
    np.testing.assert_allclose(res.x, truth, atol=2e-3)
    assert np.sqrt(np.mean(res.fun**2)) < 1e-3 and res.jac.shape == (len(pts), 7)
    # a start outside the limits is pulled inside and the result stays within them
    far = truth.copy()
    far[5] = g.limits.upper_rad[2] + 1.0
    res = ex._fit(far, pts, g, "bucket", 60)
    lo, hi = np.asarray(g.limits.lower_rad[1:]), np.asarray(g.limits.upper_rad[1:])
    assert np.all(res.x[4:] >= lo - 1e-9) and np.all(res.x[4:] <= hi + 1e-9)


def test_scan_process_keeps_what_it_wrote_when_the_stream_dies(tmp_path, monkeypatch, two_machines):
    import json

    import sitepose.lidar.io as lio

    def dying(path, topic=None, sideways=None, **kw):
        yield lio.CloudUpdate(0, "a", 0.0, two_machines.points_m)
        raise RuntimeError("sensor unplugged")

    monkeypatch.setattr(lio, "read_updates", dying)
    out = tmp_path / "ws.json"
    res = CliRunner().invoke(app, ["scan", "process", str(tmp_path), "--out", str(out)])
    assert res.exit_code != 0
    ups = json.loads(out.read_text())["updates"]
    assert len(ups) == 1 and len(ups[0]["excavators"]) == 2
    out = tmp_path / "ws.jsonl"                                   # a stream: the lines written so far stay
    res = CliRunner().invoke(app, ["scan", "process", str(tmp_path), "--out", str(out)])
    assert res.exit_code != 0
    ups = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(ups) == 1 and len(ups[0]["excavators"]) == 2 and ups[0]["clock"] == "stream"


@pytest.mark.parametrize("tool", ["bucket", "gripper"])
def test_batched_end_effectors_equal_the_single_pose_function(tool):
    from sitepose.lidar import excavator as ex
    from sitepose.lidar.machine_model import end_effector_point

    g = small_excavator()
    rng = np.random.default_rng(3)
    xs = np.c_[rng.normal(0, 5, (6, 2)), rng.uniform(-3, 3, (6, 2)), g.limits.sample(6, rng)[:, 1:],
               rng.uniform(0.2, 1.5, 6)]
    if tool == "bucket":
        xs = xs[:, :7]
    batch = ex._end_effectors(g, xs, tool)
    for x, ee in zip(xs, batch):
        base, psi, q = ex._q(x)
        np.testing.assert_allclose(ee, end_effector_point(g, base, psi, q, tool, x[7] if tool == "gripper" else 0.0),
                                   atol=1e-12)
    grid = ex._tool_grid(xs[0], [0.1, 0.2], [0.3, 0.4, 0.5] if tool == "gripper" else None)
    assert grid.shape == ((6 if tool == "gripper" else 2), 8 if tool == "gripper" else 7)
    np.testing.assert_allclose(grid[:, :6], np.broadcast_to(xs[0, :6], (len(grid), 6)))
    if tool == "gripper":
        np.testing.assert_allclose(grid[:, 6:], [[0.1, 0.3], [0.1, 0.4], [0.1, 0.5], [0.2, 0.3], [0.2, 0.4],
                                                 [0.2, 0.5]])


@pytest.mark.parametrize("tool", ["bucket", "gripper"])
def test_compiled_kernels_equal_the_numpy_distances(tool):
    from sitepose.lidar import excavator as ex
    from sitepose.lidar.kernels import box_distances, machine_residuals, machine_residuals_and_differences
    from sitepose.lidar.machine_model import BoxSet, box_dims, machine_boxes_batch, signed_distance_boxes

    g = small_excavator()
    rng = np.random.default_rng(4)
    k = 6
    xs = np.c_[rng.normal(0, 2, (k, 2)), rng.uniform(-3, 3, (k, 2)), g.limits.sample(k, rng)[:, 1:],
               rng.uniform(0.2, 1.5, k)][:, : 8 if tool == "gripper" else 7]
    q = np.c_[ex._wrap(xs[:, 3] - xs[:, 2]), xs[:, 4:7]]
    c, r, h, _ = machine_boxes_batch(g, np.c_[xs[:, :2], np.zeros(k)], xs[:, 2], q, tool,
                                     xs[:, 7] if tool == "gripper" else 0.0)
    h = np.ascontiguousarray(h)
    pts = rng.normal(0, 3, (300, 3))
    sd = signed_distance_boxes(pts, BoxSet(c.reshape(-1, 3), r.reshape(-1, 3, 3), h.reshape(-1, 3), ()))
    # the direct formula: |R^T (p - c)| - h, its positive part's length plus its largest part where negative
    local = np.einsum("bnj,bji->bni", pts[None] - c.reshape(-1, 3)[:, None], r.reshape(-1, 3, 3))
    d = np.abs(local) - h.reshape(-1, 3)[:, None]
    np.testing.assert_allclose(sd, np.linalg.norm(np.maximum(d, 0), axis=-1) + np.minimum(d.max(-1), 0), atol=1e-12)
    ref = np.abs(sd).reshape(k, c.shape[1], -1)
    np.testing.assert_allclose(box_distances(pts, c, r, h), ref, atol=1e-12)
    dims, halves, _ = box_dims(g, tool)
    np.testing.assert_allclose(machine_residuals(xs, pts, dims, halves, tool == "gripper"), ref.min(1), atol=1e-12)
    # a grid varying the tool alone (the boxes before it reused) equals each vector evaluated alone
    grid = np.repeat(xs[:1], 4, 0)
    grid[:, 6] = np.linspace(-1.5, 0.3, 4)
    alone = np.concatenate([machine_residuals(grid[i:i + 1], pts, dims, halves, tool == "gripper") for i in range(4)])
    np.testing.assert_array_equal(machine_residuals(grid, pts, dims, halves, tool == "gripper"), alone)
    # forward differences against the box nearest at x, each perturbed pose evaluated in full by NumPy
    r0, diff = machine_residuals_and_differences(xs[0], pts, dims, halves, tool == "gripper", 0.5)
    near = ref[0].argmin(0)
    np.testing.assert_allclose(r0, ref[0].min(0), atol=1e-12)
    for j in range(xs.shape[1]):
        xj = xs[0].copy()
        xj[j] += 0.5
        qj = np.r_[ex._wrap(xj[3] - xj[2]), xj[4:7]][None]
        cj, rj, hj, _ = machine_boxes_batch(g, np.r_[xj[:2], 0.0][None], xj[2:3], qj, tool,
                                            xj[7:8] if tool == "gripper" else 0.0)
        dj = np.abs(signed_distance_boxes(pts, BoxSet(cj[0], rj[0], np.ascontiguousarray(hj[0]), ())))
        np.testing.assert_allclose(diff[:, j], (dj[near, np.arange(300)] - r0) / 0.5, atol=1e-12)


@pytest.mark.parametrize("tool", ["bucket", "gripper"])
def test_sine_model_is_the_minpack_fits_numpy_model(tool):
    """The MINPACK fit's compiled model: the sine map, the residuals and differences, and the soft-L1 chain rule,
    equal to the NumPy expressions it replaced, bit for bit."""
    from sitepose.lidar.kernels import machine_residuals_and_differences, sine_model, soft_l1_residuals
    from sitepose.lidar.machine_model import box_dims

    g = small_excavator()
    rng = np.random.default_rng(5)
    n = 8 if tool == "gripper" else 7
    u = np.r_[rng.normal(0, 2, 2), rng.uniform(-3, 3, 2), rng.uniform(-1.5, 1.5, n - 4)]
    lo, half = rng.uniform(-2, 0, n - 4), rng.uniform(0.5, 2, n - 4)
    pts = rng.normal(0, 3, (150, 3))
    dims, halves, _ = box_dims(g, tool)
    x, r, j, rt, jt = sine_model(u, lo, half, pts, dims, halves, tool == "gripper", 0.05)
    want_x = u.copy()
    want_x[4:] = lo + half * (1 + np.sin(u[4:]))
    want_r, want_j = machine_residuals_and_differences(want_x, pts, dims, halves, tool == "gripper", 1e-4)
    want_rt, d = soft_l1_residuals(want_r, 0.05)
    dx = np.ones(n)
    dx[4:] = half * np.cos(u[4:])
    for got, want in ((x, want_x), (r, want_r), (j, want_j), (rt, want_rt), (jt, d[:, None] * want_j * dx)):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("seed", range(4))
def test_compiled_solver_reaches_scipy_minpack_on_the_same_problem(seed, two_machines):
    """The compiled Levenberg-Marquardt against SciPy's MINPACK on the same transformed problem (robust residuals,
    limits by the sine map), from perturbed starts on a simulated machine: no worse a robust cost."""
    from scipy.optimize import least_squares

    from sitepose.lidar import excavator as ex

    g = small_excavator()
    u = two_machines
    k = next(i for i, tr in enumerate(u.truth["excavators"]) if tr["tool"] == "bucket")
    pts = voxel_downsample(u.points_m[(u.labels == LABELS["excavator"]) & (u.instance == k)], 0.1).points_m
    sub = ex._uniform_subsample(pts, 200, np.random.default_rng(seed))
    fit = estimate_excavator(pts, g, tool="bucket", rng=seed)
    rng = np.random.default_rng(seed)
    x0 = fit.params[:7] + rng.normal(0, [0.3, 0.3, 0.1, 0.1, 0.1, 0.15, 0.3])
    ours = ex._fit(x0, sub, g, "bucket", 40)
    lo, hi = np.asarray(g.limits.lower_rad[1:]), np.asarray(g.limits.upper_rad[1:])
    x0c = x0.copy()
    x0c[4:] = np.clip(x0[4:], lo + 0.02 * (hi - lo), hi - 0.02 * (hi - lo))
    u0 = x0c.copy()
    u0[4:] = np.arcsin(2 * (x0c[4:] - lo) / (hi - lo) - 1)

    def to_x(u):
        x = u.copy()
        x[4:] = lo + (hi - lo) / 2 * (1 + np.sin(u[4:]))
        return x

    ref = least_squares(lambda u: ex.soft_l1_residuals(ex._residuals(to_x(u), sub, g, "bucket"), 0.05)[0], u0,
                        method="lm", max_nfev=400, xtol=1e-3, ftol=1e-3, x_scale=ex._X_SCALE[:7])
    robust = [np.sum(ex.soft_l1_residuals(r, 0.05)[0] ** 2) for r in (ours.fun, ex._residuals(to_x(ref.x), sub, g,
                                                                                               "bucket"))]
    assert robust[0] <= robust[1] * 1.02 + 1e-9
    assert np.all(ours.x[4:] >= lo - 1e-9) and np.all(ours.x[4:] <= hi + 1e-9)


@pytest.fixture(scope="module")
def stream():
    """Two consecutive updates of a moving two-machine scene (the joints move on at their rates)."""
    from sitepose.studies.lidar_scene import scene_at

    scene = random_scene(5, n_excavators=2)
    return [simulate_update(scene_at(scene, 2.4 * i), rng=20 + i, n_slices=3) for i in range(2)]


def test_warm_start_from_the_last_update_skips_the_cold_fit_and_agrees_with_it(stream, monkeypatch):
    import sitepose.lidar.excavator as ex
    from sitepose.lidar.workspace import WorkspaceConfig

    first = process_update(stream[0].points_m)
    cold = process_update(stream[1].points_m, WorkspaceConfig(warm_start=False))
    calls = []
    real = ex._cold_fit
    monkeypatch.setattr(ex, "_cold_fit", lambda *a: calls.append(1) or real(*a))
    warm = process_update(stream[1].points_m, previous=[e for _, e in first.excavators])
    assert len(first.excavators) == len(warm.excavators) == len(cold.excavators) == 2
    assert not calls                                   # both machines fitted from their last pose alone
    for tr in stream[1].truth["excavators"]:
        w = min((e for _, e in warm.excavators), key=lambda e: np.linalg.norm(e.base_m - tr["base_m"]))
        c = min((e for _, e in cold.excavators), key=lambda e: np.linalg.norm(e.base_m - tr["base_m"]))
        assert w.tool == c.tool == tr["tool"]
        assert np.linalg.norm(w.end_effector_m - tr["end_effector_m"]) < 0.25
        assert np.linalg.norm(w.end_effector_m - c.end_effector_m) < 0.1


def test_a_stale_warm_start_falls_back_to_the_cold_fit(stream, monkeypatch):
    import sitepose.lidar.excavator as ex
    from sitepose.lidar.workspace import WorkspaceConfig

    cold = process_update(stream[1].points_m, WorkspaceConfig(warm_start=False))
    calls = []
    real = ex._cold_fit
    monkeypatch.setattr(ex, "_cold_fit", lambda *a: calls.append(1) or real(*a))
    # Each machine's last pose turned half round: it fits its points badly, so the cold starts run.
    stale = []
    for _, e in cold.excavators:
        x = e.params.copy()
        x[2:4] += np.pi
        stale.append(replace(e, params=x))
    warm = process_update(stream[1].points_m, previous=stale)
    assert len(calls) == 2
    for (_, w), (_, c) in zip(warm.excavators, cold.excavators, strict=True):
        assert w.tool == c.tool and np.allclose(w.end_effector_m, c.end_effector_m, atol=1e-9)


def test_tracker_warm_starts_each_machine_in_a_stream(stream, monkeypatch):
    import sitepose.lidar.excavator as ex

    tr = WorkspaceTracker()
    out0 = tr.step(stream[0].points_m, 0, 0.0)
    assert len(tr.previous) == 2
    calls = []
    real = ex._cold_fit
    monkeypatch.setattr(ex, "_cold_fit", lambda *a: calls.append(1) or real(*a))
    out1 = tr.step(stream[1].points_m, 1, 2.4)
    assert not calls
    before = dict(out0.excavators)
    assert sorted(before) == sorted(i for i, _ in out1.excavators) == [0, 1]
    assert all(np.linalg.norm(e.base_m - before[i].base_m) < 0.5 for i, e in out1.excavators)   # stable ids
    tr.step(np.zeros((0, 3)), 2, 4.8)                 # a bad update keeps the last machines for the next
    assert len(tr.previous) == 2
