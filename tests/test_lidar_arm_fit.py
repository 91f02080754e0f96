"""The arm refitted apart from the body (sitepose.lidar.arm_fit): exact geometry of its boxes and tool point, and the
refit recovering arms of the independent box builder from their ray-cast points."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lidar_boxes_scene import machine_boxes, random_machine, ray_boxes
from sitepose.lidar.arm_fit import arm_boxes, arm_cost, arm_tool_point, fit_arm, refit_arm
from sitepose.lidar.kernels import box_distances


def _arm_vector(m):
    """The arm vector of a builder machine (lateral offset 0: its arm plane holds the swing axis)."""
    v = [0.0, m.yaw_rad + m.swing_rad, m.foot_z_m, m.boom_rad, m.boom_m, m.stick_rel_rad, m.stick_m,
         m.tool_rel_rad, m.tool_m]
    return np.array(v + ([m.opening_rad] if m.tool == "gripper" else []))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000))
def test_the_tool_point_is_the_builders(seed):
    m = random_machine(np.random.default_rng(seed), [8.0, -3.0])
    tip = arm_tool_point(_arm_vector(m), m.base_xy, m.foot_x_m, m.tool)
    np.testing.assert_allclose(tip, m.pins()[3], atol=1e-9)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000))
def test_the_arm_boxes_follow_the_links(seed):
    """Each box runs from its pin to the next along the link: its centre midway, its first axis along the link."""
    m = random_machine(np.random.default_rng(seed), [0.0, 5.0])
    c, r, h = arm_boxes(_arm_vector(m), m.base_xy, m.foot_x_m, 0.3, 0.6, m.tool)
    pins = m.pins()
    assert len(c) == (4 if m.tool == "gripper" else 3)
    for k in range(2):
        np.testing.assert_allclose(c[k], (pins[k] + pins[k + 1]) / 2, atol=1e-9)
        np.testing.assert_allclose(r[k][:, 0], (pins[k + 1] - pins[k]) / np.linalg.norm(pins[k + 1] - pins[k]))
        assert 2 * h[k][0] == pytest.approx(np.linalg.norm(pins[k + 1] - pins[k]))
    np.testing.assert_allclose(np.einsum("bij,bik->bjk", r, r), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)


def _arm_scan(m):
    """Ray-cast points (N, 3) of the arm boxes alone of builder machine ``m``, from a scanner 3 m up at the origin
    (+-45 deg about the machine: the whole arm in view)."""
    boxes = machine_boxes(m)[3:]
    origin = np.array([0.0, 0.0, 3.0])
    h0 = np.arctan2(m.base_xy[1], m.base_xy[0])
    az, el = np.meshgrid(h0 + np.radians(np.arange(-45, 45, 0.2)), np.radians(np.arange(-25, 30, 0.25)))
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
    t = ray_boxes(origin, dirs, boxes, 60.0)
    hit = np.isfinite(t)
    pts = origin + dirs[hit] * t[hit, None]
    return pts[pts[:, 2] > 0.05]


def _machine(tool):
    from lidar_boxes_scene import BoxMachine

    return BoxMachine(12.0, np.array([11.0, 2.0]), np.radians(100), 0.2, np.radians(30), np.radians(-80),
                      np.radians(-60), tool, np.radians(50) if tool == "gripper" else 0.0, 4.8, 2.3, 0.9, 0.8,
                      1.7, (3.8, 2.5, 0.85), (2.7, 2.2, 1.3), 1.0, 0.42)


def test_points_on_the_arm_cost_nothing_at_the_truth():
    m = _machine("bucket")
    pts = _arm_scan(m)
    v = _arm_vector(m)
    # The builder's sections differ a little from the box model's (boom 1.2 x its width deep, not 1.3; bucket 2.2 x
    # the link wide): the points lie within a few cm of the model's boxes at the true pose.
    c, r, h = arm_boxes(v, m.base_xy, m.foot_x_m, 0.42, 0.92, "bucket")
    d = box_distances(np.ascontiguousarray(pts), c[None], r[None], h[None], False)[0].min(0)
    assert np.median(d) < 0.02 and np.quantile(d, 0.9) < 0.06
    assert arm_cost(pts, v, m.base_xy, m.foot_x_m, 0.42, 0.92, "bucket", coverage=0.0) < 0.04
    folded = v.copy()
    folded[6], folded[7] = 1.3 * v[6], np.radians(-150)               # the stick over the tool, the tool folded
    assert arm_cost(pts, folded, m.base_xy, m.foot_x_m, 0.42, 0.92, "bucket") > arm_cost(
        pts, v, m.base_xy, m.foot_x_m, 0.42, 0.92, "bucket") + 0.02


@pytest.mark.parametrize("tool", ["bucket", "gripper"])
def test_the_refit_recovers_the_arm_from_a_start_with_the_stick_over_the_tool(tool):
    """The joint fit's typical miss: the stick laid 30 % too long over the tool's points, the tool folded back where
    no points are. The refit's starts (both tools, the stick shortened, the tool's angle over its range) bring the
    tool point back (measured 0.08 and 0.12 m)."""
    m = _machine(tool)
    pts = _arm_scan(m)
    truth = _arm_vector(m)
    v0 = truth[:9].copy()
    # The arm plane's heading a little off, its sideways offset the joint fit's (any_machine starts the refit there:
    # from a start 0.15 m off sideways this side view slides the boxes a link's width towards the scanner, the
    # points on their back faces, tool point 0.4-0.7 m off).
    v0[1] = truth[1] + 0.03
    v0[6] *= 1.3
    v0[7] = np.radians(-150)
    lower = [-0.4, truth[1] - 0.5, 0.4, -0.5, 1.6, -2.6, 0.8, -2.6, 0.3]
    upper = [0.4, truth[1] + 0.5, 4.5, 1.0, 7.5, -0.5, 3.8, 0.5, 2.0]
    fit = refit_arm(pts, v0, m.base_xy, m.foot_x_m, 0.42, 0.92, "bucket", lower, upper)
    assert fit is not None and fit.tool == tool
    tip = arm_tool_point(fit.v, m.base_xy, m.foot_x_m, fit.tool)
    assert np.linalg.norm(tip - m.pins()[3]) < 0.15
    # From that start alone, the fit keeps the folded tool.
    alone = fit_arm(pts, v0, m.base_xy, m.foot_x_m, 0.42, 0.92, "bucket", lower, upper)
    assert alone.cost_m > fit.cost_m


def test_the_refit_needs_points():
    assert refit_arm(np.zeros((14, 3)), np.ones(9), [0, 0], 0.5, 0.3, 0.6, "bucket", np.zeros(9),
                     np.full(9, 2.0)) is None
