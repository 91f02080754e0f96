import numpy as np

from sitepose.core.kinematics import forward_kinematics
from sitepose.imu.fuse import fuse_imus
from sitepose.imu.simulate import ImuNoise, link_rotations, simulate_imus, waypoint_trajectory
from sitepose.io.machines import load_machine
from sitepose.studies.imu_compare import compare_trajectory, study_points

QUIET = ImuNoise(gyro_noise_deg_s=0, gyro_bias_deg_s=0, gyro_bias_walk_deg_s2=0, accel_noise_m_s2=0,
                 accel_bias_m_s2=0, mag_noise=0, mag_hard_iron=0, mag_disturbance=0, dropout_rate_hz=0)


def test_link_rotations_are_rotations_and_level_house():
    q = np.radians([[30, 20, -60, -40], [-10, 5, -90, 0]])
    r = link_rotations(q)
    np.testing.assert_allclose(np.einsum("knji,knjl->knil", r, r), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    np.testing.assert_allclose(r[0, :, 2], [[0, 0, 1]] * 2, atol=1e-12)
    # The boom's x axis points along the boom-foot -> boom-stick line.
    g = load_machine("midsize-20t")
    kp = forward_kinematics(g, q)
    d = kp[:, 1] - kp[:, 0]
    np.testing.assert_allclose(r[1, :, :, 0], d / np.linalg.norm(d, axis=1, keepdims=True), atol=1e-12)


def test_noiseless_imus_recover_the_joint_angles():
    g = load_machine("kuka-kr120")
    t, q, marks = waypoint_trajectory(study_points(g)[:4], repeats=1)
    data = simulate_imus(t, q, g, QUIET, rng=0)
    fused = fuse_imus(data, g, initial_q_rad=q[0])
    err = np.degrees(np.abs(fused.q_rad - q)[marks])
    assert err.max() < 0.5  # dwell points: the tilt filter has settled


def test_magnetic_disturbance_drifts_heading_and_dropouts_hold():
    g = load_machine("midsize-20t")
    t, q, marks = waypoint_trajectory(study_points(g), repeats=2)
    quiet = fuse_imus(simulate_imus(t, q, g, QUIET, rng=1), g, initial_q_rad=q[0])
    disturbed = fuse_imus(simulate_imus(t, q, g, ImuNoise(mag_disturbance=0.4), rng=1), g, initial_q_rad=q[0])
    e_quiet = np.abs(quiet.q_rad[marks, 0] - q[marks, 0]).mean()
    e_dist = np.abs(disturbed.q_rad[marks, 0] - q[marks, 0]).mean()
    assert e_dist > 3 * e_quiet
    d = simulate_imus(t, q, g, ImuNoise(dropout_rate_hz=0.2), rng=2)
    assert (~d.valid).any() and d.valid.any()


def test_trajectory_comparison_shapes_and_csv(tmp_path):
    g = load_machine("kuka-kr120")
    res = compare_trajectory(g, repeats=1, rng=0)
    assert res.truth_m.shape == (16, 3) and res.imu_m.shape == (16, 3)
    s = res.summary()
    assert 0 < s["mean_tip_err_vision_fit_mm"] < 1000 and 0 < s["mean_tip_err_imu_mm"] < 2000
    path = res.write_csv(tmp_path / "t.csv")
    lines = path.read_text().splitlines()
    assert len(lines) == 17 and lines[0].startswith("repeat,point,truth_x_m")
