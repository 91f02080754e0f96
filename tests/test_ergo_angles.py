"""Joint angles on synthetic skeletons posed with known angles; synthetic activities; scoring from joints."""

import numpy as np
import pytest

from sitepose.core.skeleton import JOINTS, mirror
from sitepose.ergonomics.joint_angles import NOT_OBSERVED, ErgoContext, inputs_from_angles, measure_angles
from sitepose.ergonomics.scoring import score_angles, score_joints
from sitepose.errors import InputError
from sitepose.studies.ergonomics_truth import truth_angles
from sitepose.synthetic.workers import ACTIVITIES, PARAMS, activity_motion, pose_skeleton

ANGLES = ("trunk_flexion_deg", "trunk_side_bend_deg", "trunk_twist_deg", "neck_flexion_deg", "neck_side_bend_deg",
          "l_upper_arm_flexion_deg", "r_upper_arm_flexion_deg", "l_upper_arm_abduction_deg",
          "r_upper_arm_abduction_deg", "l_shoulder_elevation_deg", "r_shoulder_elevation_deg",
          "l_lower_arm_flexion_deg", "r_lower_arm_flexion_deg", "l_wrist_flexion_deg", "r_wrist_flexion_deg",
          "l_knee_flexion_deg", "r_knee_flexion_deg")


def random_params(n, rng):
    p = {k: rng.uniform(-30, 30, n) for k in PARAMS}
    p["trunk_flexion_deg"] = rng.uniform(-30, 100, n)
    p["neck_flexion_deg"] = rng.uniform(-45, 60, n)
    p["yaw_deg"] = rng.uniform(-180, 180, n)
    for s in "lr":
        p[f"{s}_upper_arm_flexion_deg"] = rng.uniform(-50, 178, n)
        p[f"{s}_upper_arm_abduction_deg"] = rng.uniform(-20, 70, n)
        p[f"{s}_lower_arm_flexion_deg"] = rng.uniform(0, 150, n)
        p[f"{s}_wrist_flexion_deg"] = rng.uniform(0, 70, n)
        p[f"{s}_hip_flexion_deg"] = rng.uniform(-20, 100, n)
        p[f"{s}_knee_flexion_deg"] = rng.uniform(0, 140, n)
    return p


def test_recovers_posed_angles_exactly_without_noise():
    rng = np.random.default_rng(0)
    p = random_params(2000, rng)
    j = pose_skeleton(p)
    meas, truth = measure_angles(j), truth_angles(p, j)
    for k in ANGLES:
        assert np.max(np.abs(meas[k] - truth[k])) < 1e-6, k  # the bar is 1 deg


def test_angles_invariant_to_position_and_heading():
    rng = np.random.default_rng(1)
    p = random_params(50, rng)
    j = pose_skeleton(p)
    c, s = np.cos(0.7), np.sin(0.7)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    moved = j @ rz.T + np.array([3.0, -2.0, 0.5])
    a, b = measure_angles(j), measure_angles(moved)
    for k in ANGLES:
        np.testing.assert_allclose(a[k], b[k], atol=1e-9)


def test_mirrored_body_swaps_sides():
    rng = np.random.default_rng(2)
    p = random_params(20, rng)
    j = pose_skeleton(p)
    reflected = mirror(j * np.array([1.0, -1.0, 1.0]))  # reflect y, relabel left/right
    a, b = measure_angles(j), measure_angles(reflected)
    for k in ("upper_arm_flexion_deg", "lower_arm_flexion_deg", "knee_flexion_deg", "upper_arm_abduction_deg"):
        np.testing.assert_allclose(a["l_" + k], b["r_" + k], atol=1e-9)
    np.testing.assert_allclose(a["trunk_flexion_deg"], b["trunk_flexion_deg"], atol=1e-9)
    np.testing.assert_allclose(a["trunk_twist_deg"], -b["trunk_twist_deg"], atol=1e-9)


def test_error_under_20mm_noise_is_bounded():
    rng = np.random.default_rng(3)
    p = random_params(500, rng)
    j = pose_skeleton(p)
    noisy = j + rng.normal(0, 0.020, j.shape)
    meas, truth = measure_angles(noisy), truth_angles(p, j)
    err = {k: np.median(np.abs(meas[k] - truth[k])) for k in ANGLES}
    assert err["trunk_flexion_deg"] < 5 and err["l_knee_flexion_deg"] < 8
    assert max(err.values()) < 25  # wrist (8 cm hand segment) is the worst


def test_trunk_flexion_sign_and_reference():
    j = pose_skeleton({"trunk_flexion_deg": np.array([30.0, -20.0])})
    np.testing.assert_allclose(measure_angles(j)["trunk_flexion_deg"], [30.0, -20.0], atol=1e-9)
    j = pose_skeleton({"r_upper_arm_flexion_deg": 90.0, "yaw_deg": 40.0})
    # arm forward horizontal, in the direction the pelvis faces
    fwd = np.array([np.cos(np.radians(40)), np.sin(np.radians(40)), 0])
    arm = j[JOINTS.index("r_elbow")] - j[JOINTS.index("r_shoulder")]
    np.testing.assert_allclose(arm / np.linalg.norm(arm), fwd, atol=1e-9)


def test_missing_joint_is_not_observed_and_falls_back():
    j = pose_skeleton({"r_wrist_flexion_deg": 40.0, "r_upper_arm_flexion_deg": 60.0})[None]
    j[0, JOINTS.index("r_hand")] = np.nan
    inp = inputs_from_angles(measure_angles(j))
    assert not inp["observed"]["r_wrist_flexion_deg"][0]
    assert inp["right"]["reba"]["wrist_flexion_deg"][0] == 0.0
    assert inp["observed"]["r_upper_arm_flexion_deg"][0]
    rec = score_angles(measure_angles(j)).record(0)
    assert "r_wrist_flexion_deg" in rec["angles"]["not_observed"] and "load_kg" in rec["angles"]["not_observed"]


def test_bad_shape_raises():
    with pytest.raises(InputError, match="18, 3"):
        measure_angles(np.zeros((4, 17, 3)))


def test_legs_flags_from_geometry():
    kneel = activity_motion("nailing_one_knee", 5, rng=0)
    inp = inputs_from_angles(measure_angles(kneel.joints_m))
    assert not inp["left"]["reba"]["legs_bilateral"].any()
    ladder = activity_motion("ladder_work", 5, rng=0)
    assert not inputs_from_angles(measure_angles(ladder.joints_m))["left"]["rula"]["legs_supported"].any()
    stand = pose_skeleton({"trunk_flexion_deg": np.zeros(3)})
    assert inputs_from_angles(measure_angles(stand))["left"]["reba"]["legs_bilateral"].all()


@pytest.mark.parametrize("name", sorted(ACTIVITIES))
def test_activity_scores_from_joints_equal_truth(name):
    m = activity_motion(name, 40, rng=5)
    ctx = ErgoContext(**m.context)
    measured = score_joints(m.joints_m, ctx)
    truth = score_angles(truth_angles(m.params, m.joints_m), ctx)
    for method in ("reba", "rula"):
        np.testing.assert_array_equal(measured.worse(method)[0], truth.worse(method)[0])


def test_fourteen_activities_and_context_enters_the_scores():
    assert len(ACTIVITIES) == 14
    m = activity_motion("lifting_both_hands", 10, rng=0)
    with_load = score_joints(m.joints_m, ErgoContext(**m.context)).worse("reba")[0]
    without = score_joints(m.joints_m).worse("reba")[0]
    assert np.all(with_load >= without) and np.any(with_load > without)
    assert {"load_kg", "coupling", "wrist_twist"} <= set(NOT_OBSERVED)
