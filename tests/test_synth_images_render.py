"""Renderer truth: pixel convention, metric depth, and the depth-test visibility against an occluding wall."""

import numpy as np
import open3d as o3d
import pytest

from sitepose.core.camera import PinholeCamera
from sitepose.core.transforms import look_at
from sitepose.io.machines import load_machine
from sitepose.synthetic.excavator_scene import (
    MachineInstance,
    MachineLook,
    Part,
    box_part,
    keypoint_tolerance_m,
    machine_keypoints_world,
    machine_parts,
    mesh_for_key,
)
from sitepose.synthetic.render import Effects, Lighting, SceneRenderer, apply_effects, keypoint_visibility


@pytest.fixture(scope="module")
def renderer():
    r = SceneRenderer(200, 150)
    yield r
    r.close()


def _sphere(centre, radius, instance=1):
    m = np.eye(4)
    m[:3, 3] = centre
    return Part("sphere", (0.9, 0.2, 0.1), m @ np.diag([radius, radius, radius, 1.0]), instance)


@pytest.mark.parametrize("centre", [(0.0, 0.0, 10.0), (1.3, -0.7, 8.0), (-2.0, 1.1, 12.0)])
def test_rendered_sphere_lands_on_projection_opencv_convention(renderer, centre):
    cam = PinholeCamera(310.0, 305.0, 91.3, 80.6, 200, 150)  # off-centre principal point, fx != fy
    res = renderer.render([_sphere(centre, 0.25)], cam, np.eye(4), Lighting())
    mask = res.instance == 1
    rows, cols = np.nonzero(mask)
    assert mask.sum() > 100
    uv = cam.project(np.array(centre))
    # Truth: cast a ray through every OpenCV pixel centre at the same mesh. A 0.5 px convention slip would show.
    mesh = mesh_for_key("sphere").copy()
    mesh.apply_scale(0.25)
    mesh.apply_translation(centre)
    u, v = np.meshgrid(np.arange(200.0), np.arange(150.0))
    rays = cam.unproject(np.stack([u, v], -1)).reshape(-1, 3)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.uint32))
    t_hit = scene.cast_rays(np.hstack([np.zeros_like(rays), rays]).astype(np.float32))["t_hit"].numpy()
    hit = np.isfinite(t_hit).reshape(150, 200)
    depth_true = (t_hit * rays[:, 2]).reshape(150, 200)  # rays have z = 1: t is the depth along the axis
    r_true, c_true = np.nonzero(hit)
    assert abs(cols.mean() - c_true.mean()) < 0.05
    assert abs(rows.mean() - r_true.mean()) < 0.05
    assert np.sum(hit != mask) <= 0.02 * mask.sum()
    # Metric depth along the optical axis matches the ray-cast depth inside the disc (the renderer's 4x MSAA
    # samples off the pixel centre, which matters only on the silhouette where depth changes fast).
    radius_px = np.sqrt(hit.sum() / np.pi)
    both = hit & mask & (np.hypot(u - uv[0], v - uv[1]) < 0.7 * radius_px)
    assert np.max(np.abs(res.depth_m[both] - depth_true[both])) < 0.02
    z_c = centre[2] * (1 - 0.25 / np.linalg.norm(centre))  # the sphere's nearest point on the ray to its centre
    assert res.depth_m[round(uv[1]), round(uv[0])] == pytest.approx(z_c, abs=0.02)
    assert np.isinf(res.depth_m[0, 0])  # nothing drawn there


@pytest.mark.parametrize("z", [5.0, 17.0, 40.0])
def test_depth_of_a_wall_is_its_distance_along_the_axis(renderer, z):
    cam = PinholeCamera(310.0, 305.0, 91.3, 80.6, 200, 150)
    wall = box_part(np.eye(4), [0.0, 0.0, z + 0.5], [80.0, 80.0, 1.0], (0.5, 0.5, 0.5))
    res = renderer.render([wall], cam, np.eye(4), Lighting())
    assert np.allclose(res.depth_m, z, rtol=1e-4)  # z along the optical axis everywhere, not the ray length


def _side_view(machine, dist=22.0):
    kp = machine_keypoints_world(machine)
    centre = kp.mean(0)
    eye = centre + np.array([0.0, -dist, 0.5])  # on the machine's right side, where the cab does not hide the boom
    cam = PinholeCamera.from_fov(200, 150, 40.0)
    return cam, look_at(eye, centre).as_matrix(), eye, centre


def _machine(q_deg=(0, 30, -90, -60)):
    g = load_machine("midsize-20t")
    return MachineInstance("midsize-20t", 1, g, np.radians(q_deg), np.eye(4), MachineLook(boom_shape="straight"))


def _visibility(renderer, machine, extra_parts, cam, wfc):
    res = renderer.render(machine_parts(machine) + extra_parts, cam, wfc, Lighting())
    cfw = np.linalg.inv(wfc)
    kp_c = machine_keypoints_world(machine) @ cfw[:3, :3].T + cfw[:3, 3]
    return keypoint_visibility(cam.project(kp_c), kp_c[:, 2], res.depth_m, keypoint_tolerance_m(machine.geometry))


def test_side_view_all_visible_then_wall_hides_all(renderer):
    m = _machine()
    cam, wfc, eye, centre = _side_view(m)
    assert _visibility(renderer, m, [], cam, wfc).tolist() == [2, 2, 2, 2]
    mid = 0.5 * (eye + centre)
    wall = box_part(np.eye(4), mid, [30.0, 0.2, 30.0], (0.5, 0.5, 0.5))  # between camera and machine
    assert _visibility(renderer, m, [wall], cam, wfc).tolist() == [1, 1, 1, 1]
    behind = box_part(np.eye(4), centre + np.array([0, 8.0, 0]), [30.0, 0.2, 30.0], (0.5, 0.5, 0.5))
    assert _visibility(renderer, m, [behind], cam, wfc).tolist() == [2, 2, 2, 2]


def test_house_hides_boom_foot_seen_from_behind(renderer):
    m = _machine((0, 40, -60, -40))
    kp = machine_keypoints_world(m)
    eye = np.array([-25.0, 0.0, 2.0])  # straight behind the counterweight, at boom-foot height
    wfc = look_at(eye, kp[0]).as_matrix()
    vis = _visibility(renderer, m, [], PinholeCamera.from_fov(200, 150, 30.0), wfc)
    assert vis[0] == 1


def test_keypoint_visibility_rules():
    depth = np.full((10, 20), np.inf)
    depth[5, 5] = 3.0
    uv = np.array([[5.2, 4.8], [5.0, 5.0], [19.4, 9.4], [19.6, 0.0], [-0.6, 3.0], [2.0, 2.0]])
    z = np.array([3.1, 5.0, 1.0, 1.0, 1.0, -1.0])
    vis = keypoint_visibility(uv, z, depth, 0.2)
    assert vis.tolist() == [2, 1, 2, 0, 0, 0]


def test_effects_are_deterministic_and_change_the_image():
    rng = np.random.default_rng(0)
    color = rng.integers(0, 255, (40, 50, 3), dtype=np.uint8)
    depth = np.full((40, 50), 20.0)
    eff = Effects(haze_per_m=0.05, blur_px=5, blur_angle_deg=30, noise_sigma=5, jpeg_quality=20, seed=3)
    a, b = apply_effects(color, depth, None, eff), apply_effects(color, depth, None, eff)
    assert np.array_equal(a, b) and a.dtype == np.uint8 and a.shape == color.shape
    assert not np.array_equal(a, apply_effects(color, depth, None, Effects()))
    # Haze pulls every pixel towards the haze colour: exp(-0.05 * 20) of the signal is left.
    hazy = apply_effects(np.zeros_like(color), depth, None, Effects(haze_per_m=0.05, haze_color=(1.0, 1.0, 1.0)))
    assert np.allclose(hazy, 255 * (1 - np.exp(-1.0)), atol=1)
