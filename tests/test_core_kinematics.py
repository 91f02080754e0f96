import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sitepose.core.kinematics import (
    JointAngles,
    JointLimits,
    MachineGeometry,
    absolute_from_relative,
    forward_kinematics,
    inverse_kinematics,
    jacobian,
    pin_inclination_rad,
    relative_from_absolute,
    tip_error,
)
from sitepose.errors import EstimationError, InputError
from sitepose.io.machines import load_machine, preset_names

MID = load_machine("midsize-20t")


def test_presets_load():
    assert set(preset_names()) >= {"midsize-20t", "backhoe", "kuka-kr120"}
    assert (MID.boom_m, MID.stick_m) == (5.6, 2.7)
    assert np.degrees(load_machine("backhoe").boom_marker_offset_rad) == pytest.approx(10.56)


def test_fk_straight_arm_exact():
    g = MachineGeometry("t", 2.0, 1.0, 0.5, boom_foot_x_m=0.3, boom_foot_z_m=1.0)
    kp = forward_kinematics(g, [0, 0, 0, 0])
    np.testing.assert_allclose(kp, [[0.3, 0, 1], [2.3, 0, 1], [3.3, 0, 1], [3.8, 0, 1]], atol=1e-12)
    kp = forward_kinematics(g, [np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2])
    # Swing 90 deg: the arm plane is the y-z plane. Boom straight up, stick horizontal, bucket down.
    np.testing.assert_allclose(kp, [[0, 0.3, 1], [0, 0.3, 3], [0, 1.3, 3], [0, 1.3, 2.5]], atol=1e-12)


def test_fk_batch_shape():
    q = MID.limits.sample(7, rng=1).reshape(7, 1, 4)
    assert forward_kinematics(MID, q).shape == (7, 1, 4, 3)


def test_absolute_relative_roundtrip():
    q = np.array([0.1, 0.5, -1.2, -0.7])
    a = absolute_from_relative(q)
    np.testing.assert_allclose(a, [0.5, -0.7, -1.4])
    np.testing.assert_allclose(relative_from_absolute(a), q[1:])
    assert pin_inclination_rad(0.2, np.radians(10.56)) == pytest.approx(0.2 + np.radians(10.56))


@given(st.integers(0, 10_000))
def test_fk_ik_roundtrip_within_limits(seed):
    for g in (MID, load_machine("backhoe"), load_machine("kuka-kr120")):
        q = g.limits.sample(1, rng=seed)[0]
        kp = forward_kinematics(g, q)
        q_back = inverse_kinematics(g, kp[3], absolute_from_relative(q)[2])
        # The tip and the bucket's inclination are reproduced within the limits (another branch may reach them).
        np.testing.assert_allclose(forward_kinematics(g, q_back)[3], kp[3], atol=1e-8)
        assert absolute_from_relative(q_back)[2] == pytest.approx(absolute_from_relative(q)[2], abs=1e-9)
        assert g.limits.contains(q_back, tol_rad=1e-6)
        if q[1] + q[2] > -np.pi / 2 and kp[2, 0] * np.cos(q[0]) + kp[2, 1] * np.sin(q[0]) > 0:
            # Unambiguous case (arm in front of the swing axis, elbow up): the very same joints come back.
            np.testing.assert_allclose(forward_kinematics(g, q_back), kp, atol=1e-8)


def test_ik_picks_branch_within_limits():
    q = np.radians([20, 30, -80, -40])
    kp = forward_kinematics(MID, q)
    q_back = inverse_kinematics(MID, kp[3], absolute_from_relative(q)[2])
    np.testing.assert_allclose(q_back, q, atol=1e-9)  # stick > 0 branch is outside the limits


def test_ik_unreachable_and_bad_input():
    with pytest.raises(EstimationError, match="out of reach"):
        inverse_kinematics(MID, [30.0, 0, 0], 0.0)
    with pytest.raises(InputError):
        inverse_kinematics(MID, [np.nan, 0, 0], 0.0)


@given(st.integers(0, 10_000))
def test_jacobian_matches_finite_differences(seed):
    q = MID.limits.sample(1, rng=seed)[0]
    for k, point in enumerate(("boom_foot", "boom_stick", "stick_bucket", "bucket_tip")):
        jac = jacobian(MID, q, point)
        h = 1e-6
        num = np.stack([(forward_kinematics(MID, q + h * e)[k] - forward_kinematics(MID, q - h * e)[k]) / (2 * h)
                        for e in np.eye(4)], axis=1)
        np.testing.assert_allclose(jac, num, atol=1e-6)


def test_tip_error_reproduces_marker_study_rule_and_full_chain():
    sigma = np.radians(0.742)
    q = np.radians([0, 30, -60, 0])
    r = tip_error(MID, q, [0, sigma, sigma, 0], rng=0)
    # The study's rule: boom length x angle error = 7.25 cm ("7.2 cm").
    assert r.simple_rule_m == pytest.approx(0.0725, abs=5e-4)
    # Independent absolute errors: the pin error is sqrt(L1^2 + L2^2) sigma = 8.05 cm at every pose.
    assert r.rms_first_order_m == pytest.approx(np.hypot(5.6, 2.7) * sigma, rel=1e-9)
    assert r.rms_monte_carlo_m == pytest.approx(r.rms_first_order_m, rel=0.02)


def test_tip_error_relative_angles_over_the_study_grid():
    sigma = np.radians(0.742)
    vals = [tip_error(MID, np.radians([0, b, s, 0]), [0, sigma, sigma, 0], angles="relative",
                      n_samples=0).rms_first_order_m for b in range(0, 91, 15) for s in range(0, -91, -15)]
    # Relative errors: boom error swings the whole reach. Straight arm: sqrt((L1+L2)^2 + L2^2) sigma.
    assert max(vals) == pytest.approx(np.hypot(8.3, 2.7) * sigma, rel=1e-9)
    assert min(vals) == pytest.approx(np.hypot(np.hypot(5.6, 2.7), 2.7) * sigma, rel=1e-9)  # stick at -90 deg
    assert min(vals) > 0.0725


def test_tip_error_validates():
    with pytest.raises(InputError, match="sigma_rad"):
        tip_error(MID, np.zeros(4), [-1, 0, 0])
    with pytest.raises(InputError, match="point"):
        tip_error(MID, np.zeros(4), [0, 0, 0], point="elbow")


def test_geometry_and_limits_validate():
    with pytest.raises(InputError, match="boom_m"):
        MachineGeometry("x", -1.0, 1.0, 1.0)
    with pytest.raises(InputError, match="limits"):
        JointLimits((0, 0, 0, 1), (0, 0, 0, 0))
    with pytest.raises(InputError, match=r"\(\.\.\., 4\)"):
        forward_kinematics(MID, [0, 0, 0])


def test_joint_angles_degrees():
    a = JointAngles.from_deg(10, 20, -30, -40)
    assert a.as_deg() == pytest.approx({"swing_deg": 10, "boom_deg": 20, "stick_deg": -30, "bucket_deg": -40})
    assert JointAngles.from_array(a.as_array()) == a
