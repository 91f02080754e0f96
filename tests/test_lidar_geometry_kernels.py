"""The compiled objectives of the geometry fits (sitepose.lidar.geometry_kernels) against the NumPy model they
replace, and their forward differences against SciPy's own."""

from itertools import pairwise

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from sitepose.lidar.any_machine import _HI, _LO, _body_vector, scaled_geometry
from sitepose.lidar.arm_fit import arm_boxes
from sitepose.lidar.excavator import _residuals_batch
from sitepose.lidar.geometry_kernels import (
    arm_parts,
    arm_rows,
    chain_distances,
    forward_difference,
    refine_distances,
    refine_rows,
)
from sitepose.lidar.kernels import box_distances, soft_l1_residuals
from sitepose.lidar.machine_model import default_machine


def _random_arm(rng, tool):
    v = [rng.normal(0, 0.2), rng.uniform(-3, 3), rng.uniform(0.5, 2), rng.uniform(-0.5, 1.2), rng.uniform(2, 6),
         rng.uniform(-2.5, -0.5), rng.uniform(1, 3), rng.uniform(-2, 0.5), rng.uniform(0.4, 1.5)]
    return np.array(v + ([rng.uniform(0, 2)] if tool == "gripper" else []))


def _axis_samples(v, base_xy, foot_x, lw, bw, tool, n_links):
    """The links' axis samples (M, 3) and reach (M,), written from the pins: ``count`` samples at the middles of
    equal parts of each link (each finger half the tool's)."""
    b1, b2, b3 = v[3], v[3] + v[5], v[3] + v[5] + v[7]
    p0 = np.array([foot_x, v[2]])
    p1 = p0 + v[4] * np.array([np.cos(b1), np.sin(b1)])
    p2 = p1 + v[6] * np.array([np.cos(b2), np.sin(b2)])
    links = [(p0, b1, v[4], n_links[0], lw / 2), (p1, b2, v[6], n_links[1], lw / 2)]
    if tool == "gripper":
        links += [(p2, b3 + s * v[9] / 2, v[8], n_links[2] // 2, 0.06) for s in (1, -1)]
    else:
        links.append((p2, b3, v[8], n_links[2], min(0.225 * v[8], bw / 2)))
    d, n = np.array([np.cos(v[1]), np.sin(v[1])]), np.array([-np.sin(v[1]), np.cos(v[1])])
    out, reach = [], []
    for start, ang, length, k, r in links:
        for t in (np.arange(k) + 0.5) / k * length:
            s, z = start + t * np.array([np.cos(ang), np.sin(ang)])
            out.append([*(np.asarray(base_xy) + v[0] * n + s * d), z])
            reach.append(r + 0.07)
    return np.array(out).reshape(-1, 3), np.array(reach)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from(["bucket", "gripper"]),
       st.sampled_from([(0, 4, 4), (2, 3, 6), (1, 0, 2)]))
def test_arm_parts_are_the_boxes_distances_and_the_axis_coverage(seed, tool, n_links):
    rng = np.random.default_rng(seed)
    vs = np.array([_random_arm(rng, tool) for _ in range(3)])
    pts = rng.normal(0, 2, (int(rng.integers(15, 200)), 3)) + [1, 1, 2]
    base_xy, foot_x, lw, bw = rng.normal(0, 3, 2), rng.uniform(-0.5, 1.5), rng.uniform(0.2, 0.6), rng.uniform(0.5, 1.5)
    r, cover = arm_parts(vs, pts, base_xy, foot_x, lw, bw, tool == "gripper", np.array(n_links))
    for v, r_k, c_k in zip(vs, r, cover):
        c, rot, h = arm_boxes(v, base_xy, foot_x, lw, bw, tool)
        np.testing.assert_array_equal(r_k, box_distances(pts, c[None], rot[None], h[None], False)[0].min(0))
        samples, reach = _axis_samples(v, base_xy, foot_x, lw, bw, tool, n_links)
        dist, _ = cKDTree(pts).query(samples)
        np.testing.assert_allclose(c_k, np.minimum(np.maximum(dist - reach, 0.0), 0.5), rtol=0, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from(["bucket", "gripper"]))
def test_refine_distances_are_the_scaled_machines(seed, tool):
    """Each row's distances are those of the box model of ``scaled_geometry`` at its geometry (clipped to the
    bounds: the first row's lies outside them)."""
    rng = np.random.default_rng(seed)
    base = default_machine()
    npose = 8 if tool == "gripper" else 7
    pts = rng.normal(0, 3, (120, 3)) + [5, 0, 1.5]
    us = np.array([np.r_[rng.normal(0, 1, 2), rng.uniform(-3, 3, 2), rng.uniform(-1, 1, npose - 4),
                         rng.uniform(_LO - 0.3, _HI + 0.3)] for _ in range(4)])
    got = refine_distances(us, pts, _body_vector(base), npose, tool == "gripper", _LO, _HI)
    for u, row in zip(us, got):
        g = np.clip(u[npose:], _LO, _HI)
        geometry = scaled_geometry(base, g[0], g[1], g[2], g[3], g[4], g[5])
        np.testing.assert_array_equal(row, _residuals_batch(u[None, :npose], pts, geometry, tool)[0])


def test_chain_distances_vanish_on_the_links_and_measure_off_them():
    u = np.array([0.5, 1.5, np.radians(40), 4.0, np.radians(-100), 2.0, np.radians(-60), 1.0])
    b = np.cumsum(u[[2, 4, 6]])
    joints = [u[:2]]
    for a, length in zip(b, u[[3, 5, 7]]):
        joints.append(joints[-1] + length * np.array([np.cos(a), np.sin(a)]))
    on = np.array([j0 + t * (j1 - j0) for j0, j1 in pairwise(joints) for t in (0.1, 0.5, 0.9)])
    np.testing.assert_allclose(chain_distances(u[None], on)[0], 0.0, atol=1e-12)
    # 1 m beyond the tool's tip along it, and 2 m below the boom foot.
    tip_dir = (joints[3] - joints[2]) / np.linalg.norm(joints[3] - joints[2])
    off = np.array([joints[3] + tip_dir, u[:2] - [0.0, 2.0]])
    np.testing.assert_allclose(chain_distances(u[None], off)[0], [1.0, 2.0], atol=1e-12)


@pytest.mark.parametrize("rel_step", [None, "per-parameter"])
def test_forward_difference_follows_scipys_path(rel_step):
    """``least_squares`` with ``jac=forward_difference`` takes SciPy's own 2-point steps, bounds included (the start
    lies within a step of the upper bound, where SciPy steps backwards): the same solution to the last bit."""
    t = np.linspace(0, 3, 40)
    y = 2.0 * np.exp(-1.3 * t) + 0.5 + 0.01 * np.sin(7 * t)

    def rows(ps):
        return ps[:, :1] * np.exp(-ps[:, 1:2] * t) + ps[:, 2:3] - y

    lo, hi = np.array([0.0, 0.0, -1.0]), np.array([5.0, 1.0 + 1e-9, 1.0])
    x0 = np.array([1.0, 1.0, 0.0])
    step = None if rel_step is None else np.array([1e-4, 1e-3, 1e-2])
    kw = dict(bounds=(lo, hi), method="trf", x_scale=np.array([1.0, 0.5, 0.2]), max_nfev=40)
    a = least_squares(lambda p: rows(p[None])[0], x0, diff_step=step, **kw)
    b = least_squares(lambda p: rows(p[None])[0], x0, jac=lambda p: forward_difference(rows, p, lo, hi, step)[1], **kw)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.nfev == b.nfev


def test_refine_rows_are_the_soft_l1_distances_and_the_priors():
    rng = np.random.default_rng(3)
    base, npose, s = default_machine(), 7, 0.05
    pts = rng.normal(0, 3, (80, 3)) + [5, 0, 1.5]
    us = np.array([np.r_[rng.normal(0, 1, 2), rng.uniform(-3, 3, 2), rng.uniform(-1, 1, 3), rng.uniform(_LO, _HI)]
                   for _ in range(3)])
    mean, sd = rng.uniform(_LO, _HI), rng.uniform(0.1, 0.5, 6)
    d = refine_distances(us, pts, _body_vector(base), npose, False, _LO, _HI)
    g = np.clip(us[:, npose:], _LO, _HI)
    want = np.concatenate([soft_l1_residuals(d, s)[0], np.stack([(g[:, 2] / g[:, 1] - 0.48) / 0.08,
                           (g[:, 3] / g[:, 1] - 0.19) / 0.04], 1) * s, (g - mean) / sd * s], 1)
    np.testing.assert_array_equal(refine_rows(us, pts, _body_vector(base), npose, False, _LO, _HI, s, mean, sd), want)
    plain = refine_rows(us, pts, _body_vector(base), npose, False, _LO, _HI, s, np.empty(0), np.empty(0))
    np.testing.assert_array_equal(plain, want[:, :-6])


@pytest.mark.parametrize("k_cov", [0.0, 2.5])
def test_arm_rows_are_the_soft_l1_distances_the_coverage_and_the_priors(k_cov):
    rng = np.random.default_rng(4)
    vs = np.array([_random_arm(rng, "bucket") for _ in range(3)])
    pts = rng.normal(0, 2, (60, 3)) + [1, 1, 2]
    args = (np.array([0.5, -1.0]), 0.4, 0.4, 0.9, False, np.array([0, 4, 4]))
    r, cover = arm_parts(vs, pts, *args)
    pri = np.stack([(vs[:, 0] - 0.1) / 0.15, (vs[:, 1] - 0.2) / 0.1, (vs[:, 6] / vs[:, 4] - 0.48) / 0.08,
                    (vs[:, 8] / vs[:, 4] - 0.19) / 0.04], 1) * 0.05
    want = np.concatenate([soft_l1_residuals(r, 0.05)[0], k_cov * cover if k_cov else cover[:, :0], pri], 1)
    np.testing.assert_array_equal(arm_rows(vs, pts, *args, 0.05, k_cov, 0.1, 0.2, True), want)
    np.testing.assert_array_equal(arm_rows(vs, pts, *args, 0.05, k_cov, 0.1, 0.2, False), want[:, :-2])
