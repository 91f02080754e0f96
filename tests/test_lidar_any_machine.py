"""Machines of unknown size: the independent box scene builder, the geometry's scaling and stream prior, and the
geometry estimate on simulated machines."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lidar_boxes_scene import build_scene, machine_boxes, random_machine, ray_boxes
from sitepose.lidar.any_machine import GeometryPrior, estimate_any_excavator, scaled_geometry
from sitepose.lidar.excavator import estimate_excavator, keypoints_scan
from sitepose.lidar.ground import voxel_downsample
from sitepose.studies.lidar_scene import LABELS, random_scene, simulate_update, small_excavator


def _box_sdf(p, box):
    c, r, h = box
    q = np.abs((p - c) @ r) - h
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000))
def test_random_machines_span_the_classes_and_keep_their_link_lengths(seed):
    m = random_machine(np.random.default_rng(seed), [10.0, 0.0])
    assert 1.5 <= m.mass_t <= 40 and 2.0 <= m.boom_m <= 7.0 and 1.0 <= m.stick_m <= 3.5
    pins = m.pins()
    if m.tool == "bucket":
        np.testing.assert_allclose(np.linalg.norm(np.diff(pins, axis=0), axis=1), [m.boom_m, m.stick_m, m.tool_m])
    else:
        np.testing.assert_allclose(np.linalg.norm(np.diff(pins[:3], axis=0), axis=1), [m.boom_m, m.stick_m])
        assert np.linalg.norm(pins[3] - pins[2]) == pytest.approx(m.tool_m * np.cos(m.opening_rad / 2))
    assert pins[1:, 2].min() > 0.3                                  # the arm above the ground


def test_ray_cast_points_lie_on_the_boxes_or_the_ground():
    pts, truth = build_scene(3, 2, noise_m=0.0)
    assert len(pts) > 150_000 and len(truth["machines"]) == 2 and len(truth["targets"]) == 2
    rng = np.random.default_rng(0)
    sample = pts[rng.choice(len(pts), 3000, replace=False)]
    m = [random_machine(np.random.default_rng(0), [0, 0])]          # boxes of one more machine: a self-check
    boxes = machine_boxes(m[0])
    d = ray_boxes(np.array([0.0, -20.0, 2.0]), np.array([[0.0, 1.0, 0.0]]), boxes)
    assert np.isfinite(d[0]) and 10 < d[0] < 22                    # a ray through the machine's centre hits it
    assert np.mean(np.abs(sample[:, 2]) < 1e-6) > 0.5                # most points are ground
    on_ground = np.abs(sample[:, 2]) < 1e-6
    assert np.all(sample[~on_ground, 2] > 0)


def test_scaled_geometry_scales_every_length():
    g = small_excavator()
    assert scaled_geometry(g, 1.0).boom_m == g.boom_m
    h = scaled_geometry(g, 2.0, boom_m=5.0)
    assert h.boom_m == 5.0 and h.stick_m == 2 * g.stick_m and h.body.track_length_m == 2 * g.body.track_length_m
    assert h.boom_foot_x_m == 2 * g.boom_foot_x_m and h.body.cab_height_m == 2 * g.body.cab_height_m


def test_geometry_prior_narrows_with_each_update():
    p = GeometryPrior()
    std = [0.2, 0.4, 0.2, 0.2, 0.2, 0.2]
    p.update([1.0, 3.0, 1.5, 0.6, 1.2, 0.5], std)
    p.update([1.2, 3.4, 1.5, 0.6, 1.2, 0.5], std)
    np.testing.assert_allclose(p.mean[:2], [1.1, 3.2])
    np.testing.assert_allclose(np.sqrt(p.var[:2]), np.array([0.2, 0.4]) / np.sqrt(2))
    p.update([2.0, 3.2, 1.5, 0.6, 1.2, 0.5], [2.0, *std[1:]])     # an uncertain update moves it little
    assert 1.1 < p.mean[0] < 1.12 and p.n == 3


def test_geometry_prior_does_not_hold_an_early_wrong_estimate():
    """A fit's covariance knows the noise, not the model's misfit: each std is floored, and the mean's std is at
    least the estimates' scatter over sqrt(n). On streams of the independent builder the overconfident prior held
    later estimates near the first: tool point median 0.56 m over the later updates, 0.44 m now."""
    from sitepose.lidar.any_machine import STD_FLOOR

    p = GeometryPrior()
    p.update([1.0, 6.0, 2.6, 1.0, 1.5, 0.6], np.full(6, 1e-3))
    np.testing.assert_allclose(np.sqrt(p.var), STD_FLOOR)
    for _ in range(4):
        p.update([1.0, 4.0, 2.0, 0.8, 1.5, 0.6], np.full(6, 1e-3))
    booms = np.array([6.0, 4.0, 4.0, 4.0, 4.0])
    assert abs(p.mean[1] - 4.0) < 0.05                  # the plain mean would say 4.4: the first is not held
    assert np.sqrt(p.var[1]) >= booms.std() / np.sqrt(5) - 1e-12
    np.testing.assert_allclose(np.sqrt(p.var[0]), STD_FLOOR[0] / np.sqrt(5))


def test_geometry_estimate_on_the_projects_own_machine():
    u = simulate_update(random_scene(5, n_excavators=2), rng=5, n_slices=3)
    tr = u.truth["excavators"][1]
    pts = voxel_downsample(u.points_m[(u.labels == LABELS["excavator"]) & (u.instance == 1)], 0.1).points_m
    res = estimate_any_excavator(pts, small_excavator(), rng=0)
    assert res is not None and res.estimate
    g = res.geometry_dict()
    assert set(g["std"]) == {"body_scale", "boom_m", "stick_m", "tool_m", "boom_foot_z_m", "boom_foot_x_m"}
    assert all(np.isfinite(v) and v >= 0 for v in g["std"].values())
    assert res.estimate.method == "kinematic fit, geometry estimated"
    err = float(np.linalg.norm(res.estimate.end_effector_m - tr["end_effector_m"]))
    assert err < 1.0, (err, g)


def _issue_machine_points():
    """The machine of issue #17: undercarriage 4.5 x 3.0 x 1.0 m, house 3.2 x 2.6 x 1.5 m, a 5.6 m boom from a foot
    1.0 m ahead of the swing axis at 1.9 m, a 2.7 m stick and a 1 m bucket; boom 31 deg, stick -77 deg."""
    from lidar_boxes_scene import BoxMachine

    m = BoxMachine(20.0, np.array([12.0, 0.0]), np.radians(170), 0.0, np.radians(31), np.radians(-77),
                   np.radians(-60), "bucket", 0.0, 5.6, 2.7, 1.0, 1.0, 1.9, (4.5, 3.0, 1.0), (3.2, 2.6, 1.5), 1.2,
                   0.5)
    origin = np.array([0.0, 0.0, 3.0])
    az, el = np.meshgrid(np.radians(np.arange(-40, 40, 0.15)), np.radians(np.arange(-20, 25, 0.2)))
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
    t = ray_boxes(origin, dirs, machine_boxes(m), 60.0)
    pts = origin + dirs[np.isfinite(t)] * t[np.isfinite(t), None]
    pts = pts[pts[:, 2] > 0.05]                                    # the machine's own points, without the ground
    return m, voxel_downsample(pts, 0.1).points_m


def test_a_machine_file_the_points_contradict_is_reported():
    from sitepose.lidar.any_machine import GEOMETRY_KEYS, AnyMachineResult, _vector, contradiction

    _, pts = _issue_machine_points()
    small = small_excavator()                                      # 2.6 m boom, 1.4 m stick: not this machine
    res = estimate_any_excavator(pts, small, rng=0, base_is_the_machine=True)
    assert res is not None
    msg = contradiction(res, small)
    assert msg.startswith("machine file 'small-excavator' contradicted by the points") and "boom_m" in msg
    assert res.geometry.boom_m > small.boom_m + 1.0               # the fit moved towards the real 5.6 m boom
    same = AnyMachineResult(res.estimate, small, _vector(small, small), np.zeros(len(GEOMETRY_KEYS)))
    assert contradiction(same, small) == ""


def test_the_issues_machine_without_a_machine_file():
    m, pts = _issue_machine_points()
    fixed = estimate_excavator(pts, small_excavator(), rng=0)
    assert fixed.rms_m > 0.5                                       # the shipped machine does not fit it
    res = estimate_any_excavator(pts, small_excavator(), rng=0)
    e = res.estimate
    assert e.rms_m < 0.15 and abs(e.boom_deg - 31.0) < 2 and abs(e.arm_deg + 77.0) < 3
    # The boom foot is hidden in the house: it is found on the boom's line but may slide along it (measured
    # 6.16 m for the 5.6 m boom, the foot 0.01 m off the true boom line); the joints beyond it are pinned.
    assert abs(res.geometry.boom_m - 5.6) < 0.8
    kp, pins = keypoints_scan(e, res.geometry), m.pins()
    along = (kp[1] - kp[0]) / np.linalg.norm(kp[1] - kp[0])
    off = pins[0] - kp[0]
    assert np.linalg.norm(off - (off @ along) * along) < 0.25      # the true foot lies on the fitted boom line
    assert np.linalg.norm(kp[1] - pins[1]) < 0.15                  # elbow: measured 0.01 m
    assert np.linalg.norm(kp[2] - pins[2]) < 0.2                   # wrist: measured 0.01 m
    assert abs(res.geometry.stick_m - 2.7) < 0.2 and abs(res.geometry.bucket_m - 1.0) < 0.2   # 2.70, 1.05 m
    assert np.linalg.norm(e.end_effector_m - m.pins()[3]) < 0.3    # measured 0.05 m (0.71 m before the chain seed)
    assert np.all(res.std > 0)


def test_a_tool_no_point_shows_is_reported_as_unknown():
    """The issue's machine with its bucket's points taken away: the fit cannot measure the bucket, so its length
    keeps the proportions' prior width and its angle the joint limits', and the tool point's reported std grows
    to the size of its error (before, both were the null space's zero: 0.04 m reported, 1.58 m off)."""
    from sitepose.lidar.geometry_kernels import TOOL_OF_BOOM

    m, pts = _issue_machine_points()
    c, r, h = machine_boxes(m)[5]                                  # the bucket's box
    hidden = pts[~(np.abs((pts - c) @ r) <= h + 0.15).all(1)]
    seen, unseen = (estimate_any_excavator(p, small_excavator(), rng=0) for p in (pts, hidden))
    boom = unseen.geometry.boom_m
    assert unseen.std[3] >= 0.8 * TOOL_OF_BOOM[1] * boom            # measured 0.235 m (prior 0.22 m)
    assert seen.std[3] < unseen.std[3]
    err = np.linalg.norm(unseen.estimate.end_effector_m - m.pins()[3])   # measured 1.58 m
    sd = np.linalg.norm(unseen.estimate.end_effector_std_m)              # measured 1.13 m
    assert err > 0.5 and sd >= 0.5 * err
    # the bucket seen: a tight std, and the error within it
    e = seen.estimate
    assert np.linalg.norm(e.end_effector_m - m.pins()[3]) <= 2 * np.linalg.norm(e.end_effector_std_m) < 0.5


def test_the_model_free_line_fit_is_the_fallback_and_says_so():
    from sitepose.lidar.baselines import line_fit_end_effector
    from sitepose.lidar.workspace import _line_fit_fallback

    _, pts = _issue_machine_points()
    res = estimate_any_excavator(pts, small_excavator(), rng=0)
    fb = _line_fit_fallback(res.estimate, pts, res.geometry, (0, 0, 1), 0.0, 0.05)
    assert fb.method.startswith("model-free line fit (kinematic fit did not converge")
    np.testing.assert_allclose(fb.end_effector_m, line_fit_end_effector(pts, res.geometry).end_effector_m)
    d = fb.to_dict()
    assert d["boom_abs_deg"] is None and d["stick_rel_deg"] is None and d["tip_m"] is not None
    np.testing.assert_allclose(fb.base_m, res.estimate.base_m)


def _chain_case(seed):
    """Joint errors (elbow, wrist, tip) and tool-length error of one random chain fitted by fit_arm_chain."""
    from sitepose.lidar.arm_geometry import ArmChain, apex_start, fit_arm_chain

    rng = np.random.default_rng(seed)
    boom = rng.uniform(2, 7)
    truth = ArmChain(rng.uniform(0.1, 1.0), rng.uniform(0.8, 2.0), np.radians(rng.uniform(5, 45)), boom,
                     np.radians(rng.uniform(-120, -50)), boom * rng.uniform(0.42, 0.55),
                     np.radians(rng.uniform(-100, -30)), boom * rng.uniform(0.16, 0.22), 0.0, 0)
    j = truth.joints()
    pts = []
    for k, depth in enumerate((0.12, 0.1, 0.08)):
        a, b = j[k], j[k + 1]
        u = (b - a) / np.linalg.norm(b - a)
        n = np.array([-u[1], u[0]])
        t = rng.uniform(0.15 if k == 0 else 0, 1, 60)[:, None]     # the boom's root hidden, as in the house
        pts.append(a + t * (b - a) + rng.choice([-1, 1], (60, 1)) * depth * n + rng.normal(0, 0.01, (60, 2)))
    sz = np.concatenate(pts)
    u_true = np.array([truth.foot_s_m, truth.foot_z_m, truth.boom_rad, truth.boom_m, truth.stick_rel_rad,
                       truth.stick_m, truth.tool_rel_rad, truth.tool_m])
    start = u_true * np.array([1, 1, 1.15, 0.85, 1.15, 1.15, 1.15, 1.15])
    lo = np.array([-0.5, 0.4, 0.0, 1.6, -2.6, 0.8, -2.0, 0.3])
    hi = np.array([2.5, 4.5, 1.3, 7.5, -0.5, 3.8, 0.5, 2.0])
    fit = fit_arm_chain(sz, [start, apex_start(sz, start[:2])], lo, hi)
    assert fit is not None and fit.n_points == len(sz)
    got = fit.joints()
    return [*np.linalg.norm(got[1:] - j[1:], axis=1), abs(fit.tool_m - truth.tool_m)]


def test_the_arm_chain_recovers_known_chains_from_their_points():
    """40 random chains (boom 2-7 m), points on both surfaces of each link (a 2D strip 0.16-0.24 m deep), the
    boom's root hidden, fitted from a start 15 % off and from the points' apex: the joints come back within a link's
    depth or two on nearly all (measured: 95 % of these 40, 5 of 120 missed; medians 0.06, 0.08, 0.04 m and
    0.06 m; a chain fit is a seed, the joint fit decides after)."""
    err = np.array([_chain_case(seed) for seed in range(40)])           # (40, 4): elbow, wrist, tip, tool length
    ok = (err[:, 0] < 0.3) & (err[:, 1] < 0.4) & (err[:, 2] < 0.4) & (err[:, 3] < 0.25)
    assert ok.mean() >= 0.9, err[~ok]
    assert np.all(np.median(err, 0) < [0.1, 0.15, 0.15, 0.1]), np.median(err, 0)


def test_the_arm_chain_needs_points():
    from sitepose.lidar.arm_geometry import fit_arm_chain

    assert fit_arm_chain(np.zeros((14, 2)), np.ones(8), np.zeros(8), np.full(8, 2.0)) is None


def test_a_target_beside_the_bucket_stays_a_target():
    """Seed 7 of the independent builder: the 8.1 t machine's target box, which the classifier takes for a machine
    piece, stood within arm's reach and joined the machine (its stick fitted 3.5 m for 1.9 m, tool point 2.2 m
    off, target lost). With machines of unknown size a piece standing on the ground stays apart."""
    from sitepose.lidar.workspace import WorkspaceConfig, process_update

    pts, truth = build_scene(7, 2)
    r = process_update(pts, WorkspaceConfig(estimate_geometry=True))
    for m, t in zip(truth["machines"], truth["targets"]):
        near = [e for _, e in r.excavators if np.hypot(*(e.base_m[:2] - m["base_m"][:2])) < 2.0]
        assert len(near) == 1
        assert np.linalg.norm(near[0].end_effector_m - m["tip_m"]) < 0.4       # measured 0.13 and 0.05 m
        assert min(np.linalg.norm(x.centroid_m - t["centroid_m"]) for _, x in r.targets) < 0.15   # 0.04, 0.03 m


def test_the_rms_gate_of_unknown_machines_ignores_a_few_stray_points_and_refuses_a_bad_fit():
    """The gate of machines of unknown size measures the fit by its soft-L1 rms over the cluster's points: a good
    fit of issue #17's machine (tool point 0.05 m off) with 20 stray points 3-4.5 m from its boxes in the cluster
    (0.8 % of its points, as on box scenes 3 and 10) stays a kinematic fit, where the plain rms (the old gate's
    measure, 0.35 m) sent it to the model-free fallback; a fit half a radian off in heading or 1.5 m off in base is
    still refused, and the default path (a machine file) keeps the plain rms."""
    from dataclasses import replace

    from sitepose.lidar.excavator import _residuals
    from sitepose.lidar.workspace import WorkspaceConfig, _machine_gate, soft_l1_rms

    m, pts = _issue_machine_points()
    res = estimate_any_excavator(pts, small_excavator(), rng=0)
    e, g = res.estimate, res.geometry
    assert np.linalg.norm(e.end_effector_m - m.pins()[3]) < 0.3
    rng = np.random.default_rng(1)
    cand = pts.mean(0) + rng.uniform([-9, -9, 0], [9, 9, 6], (4000, 3))
    d = _residuals(e.params, cand, g, e.tool)
    stray = cand[(d > 3) & (d < 4.5)][:20]
    assert len(stray) == 20
    cluster = np.vstack([pts, stray])
    plain = float(np.sqrt(np.mean(_residuals(e.params, cluster, g, e.tool) ** 2)))
    est = replace(e, rms_m=plain)                          # what a fit of the whole cluster reports as its rms
    cfg = WorkspaceConfig(estimate_geometry=True)
    assert plain > cfg.max_fit_rms_estimated_m              # the old gate's measure: 0.35 m
    assert soft_l1_rms(cluster, est, g, (0, 0, 1), 0.0) < 0.15     # 0.10 m
    kept, why = _machine_gate(est, cluster, g, (0, 0, 1), 0.0, cfg)
    assert why == "" and kept.method == "kinematic fit, geometry estimated"
    np.testing.assert_array_equal(kept.end_effector_m, e.end_effector_m)
    for i, delta in ((3, 0.5), (0, 1.5)):                   # heading 0.5 rad off (with the tracks); base 1.5 m off
        x = e.params.copy()
        x[i] += delta
        x[2] += delta if i == 3 else 0.0
        bad = replace(e, params=x, rms_m=float(np.sqrt(np.mean(_residuals(x, cluster, g, e.tool) ** 2))))
        assert soft_l1_rms(cluster, bad, g, (0, 0, 1), 0.0) > cfg.max_fallback_rms_m
        out, why = _machine_gate(bad, cluster, g, (0, 0, 1), 0.0, cfg)
        assert "soft-L1 rms" in why and not out.method.startswith("model-free"), why
    out, why = _machine_gate(est, cluster, g, (0, 0, 1), 0.0, WorkspaceConfig())
    assert why == f"machine model fits at {plain:.2f} m rms > 0.2 m"



def test_the_refit_starts_the_tool_from_the_stick_as_well():
    """Seed 14 of the independent builder: a 15.1 t gripper machine whose load's top joined its cluster; the joint
    fit's tool reached for it (2.0 m, its bound, for 1.09 m) and the arm refit, started at that length only, kept it
    (tool point 1.35 m off). Started at 0.4 of the stick as well: measured 0.27 m."""
    from sitepose.lidar.workspace import WorkspaceConfig, process_update

    pts, truth = build_scene(14, 1)
    r = process_update(pts, WorkspaceConfig(estimate_geometry=True))
    m = truth["machines"][0]
    near = [e for _, e in r.excavators if np.hypot(*(e.base_m[:2] - m["base_m"][:2])) < 2.0]
    assert len(near) == 1
    assert np.linalg.norm(near[0].end_effector_m - m["tip_m"]) < 0.4


def test_the_fallback_band_ends_at_035_m():
    """A fit whose boxes have a machine's shape but whose soft-L1 rms lies above 0.35 m is refused, not given the
    model-free fallback: issue #17's machine with 300 stray points 3-4.5 m from its boxes (0.48 m) went to the
    fallback under the old 0.6 m band, as the real bag's second message did once its flat piece was kept apart
    (0.37 m); no machine of the 40 box scenes falls back (one stream candidate did, at 0.31 m)."""
    from sitepose.lidar.excavator import _residuals
    from sitepose.lidar.workspace import WorkspaceConfig, _machine_gate, _shape_reason, soft_l1_rms

    _, pts = _issue_machine_points()
    res = estimate_any_excavator(pts, small_excavator(), rng=0)
    e, g = res.estimate, res.geometry
    rng = np.random.default_rng(1)
    cand = pts.mean(0) + rng.uniform([-9, -9, 0], [9, 9, 6], (40000, 3))
    d = _residuals(e.params, cand, g, e.tool)
    cluster = np.vstack([pts, cand[(d > 3) & (d < 4.5)][:300]])
    rms = soft_l1_rms(cluster, e, g, (0, 0, 1), 0.0)
    assert 0.4 < rms < 0.55                                 # 0.48 m
    assert _shape_reason(cluster, e, g, (0, 0, 1), 0.0) == ""
    cfg = WorkspaceConfig(estimate_geometry=True)
    out, why = _machine_gate(e, cluster, g, (0, 0, 1), 0.0, cfg)
    assert why == f"machine model fits at {rms:.2f} m soft-L1 rms > 0.3 m" and not out.method.startswith("model-free")
    cut = np.vstack([pts, cand[(d > 3) & (d < 4.5)][:200]])  # 0.357 m: just above the band, refused
    assert _machine_gate(e, cut, g, (0, 0, 1), 0.0, cfg)[1].startswith("machine model fits at 0.36 m")


def test_a_loads_flat_top_metres_from_the_machine_stays_apart():
    """Seed 10 of the independent builder: a 22.8 t machine whose load's top face (its sides in the tool's shadow)
    lay 3.2 m from the rest of the machine and was joined to it by the reach rule; the fit's tool reached for it
    (tool point 0.70 m off). A flat piece (height spread under 0.1 m, top under 1.3 m) more than 2 m from the
    machine's points is kept apart: measured 0.02 m (seed 3's machine 0: 0.28 -> 0.02 m as well)."""
    from sitepose.lidar.workspace import WorkspaceConfig, process_update

    pts, truth = build_scene(10, 1)
    r = process_update(pts, WorkspaceConfig(estimate_geometry=True))
    m = truth["machines"][0]
    near = [e for _, e in r.excavators if np.hypot(*(e.base_m[:2] - m["base_m"][:2])) < 2.0]
    assert len(near) == 1 and near[0].method == "kinematic fit, geometry estimated"
    assert np.linalg.norm(near[0].end_effector_m - m["tip_m"]) < 0.2


def test_an_arm_cut_off_joins_its_body_not_a_load_nearer_it():
    """With machines of unknown size, a piece within arm's reach joins the nearest larger piece that reaches 1.3 m
    (a machine's body) before a lower one (a load classed as a machine): the arm below lies 1.9 m from the load's
    centre and 3 m from the body's. Without a tall piece in reach, the nearest larger piece takes it, as before."""
    from sitepose.lidar.classify import CLASSES
    from sitepose.lidar.workspace import _merge_fragments

    rng = np.random.default_rng(0)

    def block(lo, hi, n):
        return rng.uniform(lo, hi, (n, 3))

    body = block([-1.5, -1.0, 0.1], [1.5, 1.0, 2.5], 600)
    arm = block([2.5, -0.2, 1.5], [3.5, 0.2, 2.5], 80)
    load = block([4.4, -0.5, 0.1], [5.4, 0.5, 1.0], 200)
    pts = np.vstack([body, arm, load])
    labels = np.repeat([0, 1, 2], [len(body), len(arm), len(load)])
    cls = np.full(3, CLASSES.index("excavator"))
    bottom, top = np.array([0.1, 1.5, 0.1]), np.array([2.5, 2.5, 1.0])
    out, c2 = _merge_fragments(pts, labels, cls, bottom, 11.0, ground_pieces_apart=True, top=top)
    assert set(out[labels == 1]) == {0} and set(out[labels == 2]) == {2} and c2[1] == -1
    low_body = np.array([1.2, 2.5, 1.0])                    # no piece reaches 1.3 m: the nearest larger one
    out, _ = _merge_fragments(pts, labels, cls, bottom, 11.0, ground_pieces_apart=True, top=low_body)
    assert set(out[labels == 1]) == {2}


def test_box_scene_15_its_arm_with_its_body_and_no_load_taken_for_a_machine():
    """Seed 15 of the independent builder: machine 0's arm, cut off from its body by a shadow, lay nearer its load
    (classed as a machine) than its body and joined the load: the body was fitted without an arm (tool point 2.88 m
    off). Joined to its body: measured 0.02 m; the load, left alone (1.04 m high), is refused as lower than a
    machine (alone, it fitted with a machine's shape: a phantom)."""
    from sitepose.lidar.workspace import WorkspaceConfig, process_update

    pts, truth = build_scene(15, 2)
    r = process_update(pts, WorkspaceConfig(estimate_geometry=True))
    for m in truth["machines"]:
        near = [e for _, e in r.excavators if np.hypot(*(e.base_m[:2] - m["base_m"][:2])) < 2.0]
        assert len(near) == 1 and np.linalg.norm(near[0].end_effector_m - m["tip_m"]) < 0.3
    assert len(r.excavators) == 2


def test_the_arm_refit_keeps_the_streams_lengths_where_the_points_allow():
    """In a stream the arm is refitted once more with its lengths within one std of the learnt ones, and that fit is
    kept where it costs at most 10 % more: on issue #17's machine (free refit: tool 1.09 m for 1.0), a prior 0.3 m
    longer (std 0.15 m) is kept (measured 1.24 m, its lower end), one 1.0 m longer is refused (the free refit
    stays, to the digit)."""
    from sitepose.lidar.any_machine import _arm_refit

    _, pts = _issue_machine_points()
    small = small_excavator()
    res = estimate_any_excavator(pts, small, rng=0)
    x, gv, tool = res.estimate.params, res.vector, res.estimate.tool
    free = _arm_refit(pts, x, gv, small, tool, np.random.default_rng(0))

    def prior(tool_m):
        p = GeometryPrior()
        p.update(np.r_[gv[:3], tool_m, gv[4:]], np.zeros(6))           # std floored: tool 0.15 m
        return p

    near = _arm_refit(pts, x, gv, small, tool, np.random.default_rng(0), prior(free[1][3] + 0.3))
    assert free[1][3] + 0.15 - 1e-6 <= near[1][3] <= free[1][3] + 0.45 + 1e-6
    far = _arm_refit(pts, x, gv, small, tool, np.random.default_rng(0), prior(free[1][3] + 1.0))
    np.testing.assert_array_equal(far[1], free[1])
    np.testing.assert_array_equal(far[0], free[0])


def test_later_in_a_stream_the_last_estimate_is_the_only_start(monkeypatch):
    """The first update searches the sizes (one pose fit at each of SCALES) and seeds a fit from the arm chain; once
    the prior has learnt from it, the machine's last estimate is the only start and no chain is fitted, and the tool
    point holds (stream 8: a 1-machine stream of the independent builder, within 0.1 m on each update)."""
    import sitepose.lidar.any_machine as am
    from lidar_boxes_scene import build_stream
    from sitepose.lidar.workspace import WorkspaceConfig, WorkspaceTracker

    calls, chains = [], []
    monkeypatch.setattr(am, "estimate_excavator", lambda *a, **k: calls.append(1) or estimate_excavator(*a, **k))
    chain_seed = am._chain_seed
    monkeypatch.setattr(am, "_chain_seed", lambda *a: chains.append(1) or chain_seed(*a))
    tracker = WorkspaceTracker(WorkspaceConfig(estimate_geometry=True))
    for u, (pts, truth) in enumerate(build_stream(8, 1, 3)):
        calls.clear()
        chains.clear()
        r = tracker.step(pts, u, float(u))
        assert len(calls) == (len(am.SCALES) if u == 0 else 0), u
        assert len(chains) == (1 if u == 0 else 0), u
        (_, e), = r.excavators
        assert np.linalg.norm(e.end_effector_m - truth["machines"][0]["tip_m"]) < 0.1, u
