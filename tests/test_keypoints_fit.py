import numpy as np
import pytest

from sitepose.core.camera import PinholeCamera
from sitepose.core.transforms import look_at
from sitepose.errors import InputError
from sitepose.io.machines import load_machine
from sitepose.keypoints.kinematic_fit import fit_excavator, keypoints_world


def _scene(rng, g, distance=10.0):
    q = g.limits.sample(1, rng)[0]
    heading = rng.uniform(-np.pi, np.pi)
    pos = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), 0.0])
    kw = keypoints_world(g, heading, q[1:], pos)
    az = rng.uniform(-np.pi, np.pi)
    wfc = look_at([distance * np.cos(az), distance * np.sin(az), rng.uniform(2, 5)], kw.mean(0))
    cam = PinholeCamera.from_fov(1024, 1024, 60)
    return kw, heading, q, wfc, cam, cam.project(wfc.inverse().apply(kw))


@pytest.mark.parametrize("machine", ["midsize-20t", "kuka-kr120"])
def test_exact_keypoints_give_exact_pose(machine):
    g = load_machine(machine)
    rng = np.random.default_rng(1)
    for _ in range(6):
        kw, _, q, wfc, cam, uv = _scene(rng, g, 10.0 if machine == "midsize-20t" else 4.0)
        f = fit_excavator(uv, cam, wfc, g)
        assert f.success
        np.testing.assert_allclose(f.keypoints_world_m, kw, atol=1e-4)
        np.testing.assert_allclose(f.q_rad[1:], q[1:], atol=1e-4)
        np.testing.assert_allclose(f.keypoints_cam_m, wfc.inverse().apply(kw), atol=1e-4)
        assert f.rms_px < 1e-3


def test_noisy_keypoints_give_small_3d_error_and_outlier_is_downweighted():
    g = load_machine("midsize-20t")
    rng = np.random.default_rng(2)
    errs = []
    for _ in range(8):
        kw, _, _, wfc, cam, uv = _scene(rng, g)
        f = fit_excavator(uv + rng.normal(0, 1.0, uv.shape), cam, wfc, g)
        errs.append(np.linalg.norm(f.keypoints_world_m - kw, axis=1).mean())
    assert np.median(errs) < 0.15
    kw, _, _, wfc, cam, uv = _scene(rng, g)
    bad = uv.copy()
    bad[3] += 60.0
    f_low = fit_excavator(bad, cam, wfc, g, confidences=[1, 1, 1, 0.01])  # below min_confidence: ignored
    assert np.linalg.norm(f_low.keypoints_world_m[:3] - kw[:3], axis=1).max() < 0.05


def test_too_few_keypoints_is_a_result_with_reason():
    g = load_machine("midsize-20t")
    rng = np.random.default_rng(3)
    _, _, _, wfc, cam, uv = _scene(rng, g)
    uv[1:3] = np.nan
    f = fit_excavator(uv, cam, wfc, g)
    assert not f.success and "usable" in f.reason
    d = f.to_dict()
    assert d["boom_abs_deg"] is None and d["stick_rel_deg"] is None and "usable" in d["reason"]
    with pytest.raises(InputError):
        fit_excavator(np.zeros((3, 2)), cam, wfc, g)


@pytest.mark.parametrize("fit_height", [False, True])
def test_reprojection_jacobian_matches_finite_differences(fit_height):
    from sitepose.keypoints.kinematic_fit import _Reprojection

    g = load_machine("midsize-20t")
    rng = np.random.default_rng(5)
    for _ in range(5):
        _, heading, q, wfc, cam, uv = _scene(rng, g)
        use = np.array([True, True, False, True])
        prob = _Reprojection(uv, use, np.sqrt(rng.uniform(0.2, 1, 3)), cam, wfc.inverse(), g, 0.0, fit_height,
                             rng.uniform(-1, 1, 2), 12.0)
        x = np.concatenate([[heading + 0.1], q[1:] + 0.05, rng.uniform(-1, 1, 2)] + ([[0.3]] if fit_height else []))
        h = 1e-6
        num = np.stack([(prob.residual(x + h * e) - prob.residual(x - h * e)) / (2 * h) for e in np.eye(len(x))], 1)
        np.testing.assert_allclose(prob.jacobian(x), num, rtol=1e-5, atol=1e-4)


def test_analytic_and_finite_difference_jacobians_reach_the_same_pose():
    g = load_machine("midsize-20t")
    rng = np.random.default_rng(6)
    for _ in range(4):
        _, _, _, wfc, cam, uv = _scene(rng, g)
        uv = uv + rng.normal(0, 1.5, uv.shape)
        conf = rng.uniform(0.3, 1.0, 4)
        a = fit_excavator(uv, cam, wfc, g, conf)
        b = fit_excavator(uv, cam, wfc, g, conf, jac="3-point")
        np.testing.assert_allclose(a.keypoints_world_m, b.keypoints_world_m, atol=1e-3)
    with pytest.raises(InputError, match="jac"):
        fit_excavator(uv, cam, wfc, g, jac="exact")


def test_position_prior_pulls_an_underdetermined_fit_to_the_truth():
    g = load_machine("midsize-20t")
    rng = np.random.default_rng(8)
    conf = np.array([1, 1, 1, 0.0])                     # the bucket tip unusable: three points for six unknowns
    free, held = [], []
    for _ in range(6):
        kw, heading, _, wfc, cam, uv = _scene(rng, g)
        uv = uv + rng.normal(0, 1.0, uv.shape)
        # The machine origin lies boom_foot_x behind the boom foot along the heading.
        origin = kw[0, :2] - g.boom_foot_x_m * np.array([np.cos(heading), np.sin(heading)])
        f = fit_excavator(uv, cam, wfc, g, conf)
        fp = fit_excavator(uv, cam, wfc, g, conf, position_prior_m=origin, position_sigma_m=0.05)
        free.append(np.linalg.norm(f.keypoints_world_m[:3] - kw[:3], axis=1).mean())
        held.append(np.linalg.norm(fp.keypoints_world_m[:3] - kw[:3], axis=1).mean())
        np.testing.assert_allclose(fp.position_m[:2], origin, atol=0.05)    # measured within 0.017 m
    assert np.mean(held) < 0.7 * np.mean(free)                              # measured 0.47
    with pytest.raises(InputError, match="position_prior_m"):
        fit_excavator(uv, cam, wfc, g, position_prior_m=[np.nan, 0.0])
