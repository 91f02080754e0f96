"""A second, independent image generator for the keypoint stage: the box excavators of :mod:`lidar_boxes_scene`
(random 1.5-40 t geometry and layout, bucket or gripper) seen by a pinhole camera, ray-cast per pixel (the
builder's slab test, :func:`lidar_boxes_scene.cast`),
Lambert-shaded under a sun, on a textured ground plane under a sky gradient.

Written apart from ``sitepose.synthetic.images`` (pyrender meshes of the shipped presets, the renderer the keypoint
networks were trained on): other machine shapes and proportions, another rasteriser, other colours, lighting and
camera placement. The truth: each machine's four keypoints (boom foot, boom-stick pin, stick-tool pin, tool point:
the pins of :meth:`lidar_boxes_scene.BoxMachine.pins`) in px, whether each is seen, and the machine's box in px.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from lidar_boxes_scene import BoxMachine, cast, machine_boxes, random_machine

# BGR colours: undercarriage and tool dark steel, house, cab and links machine yellow, the cab a little darker
_STEEL, _YELLOW, _CAB = np.array([70, 70, 75.0]), np.array([20, 170, 235.0]), np.array([30, 140, 200.0])


def _box_colours(m: BoxMachine) -> list[np.ndarray]:
    n = len(machine_boxes(m))
    return [_STEEL, _YELLOW, _CAB, _YELLOW, _YELLOW] + [_STEEL] * (n - 5)


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World-from-camera rotation (columns: camera x right, y down, z forward) of a camera at ``eye`` aimed at
    ``target``, level (no roll)."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def render(machines: list[BoxMachine], eye: np.ndarray, rot: np.ndarray, f_px: float, size_px: int,
           sun: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """BGR uint8 image (size_px, size_px, 3) of the machines from a camera at ``eye`` (world-from-camera ``rot``,
    focal length ``f_px``, principal point at the centre), one ray through each pixel's centre."""
    c = (size_px - 1) / 2
    v, u = np.mgrid[0:size_px, 0:size_px].astype(float)
    rays = np.stack([(u - c) / f_px, (v - c) / f_px, np.ones_like(u)], -1).reshape(-1, 3)
    dirs = rays @ rot.T
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    boxes = [b for m in machines for b in machine_boxes(m)]
    colours = np.array([c for m in machines for c in _box_colours(m)])
    t, idx, normal = cast(eye, dirs, boxes)
    shade = 0.35 + 0.65 * np.clip(normal @ sun, 0.0, None)
    img = np.empty((len(dirs), 3))
    sky = ~np.isfinite(t)
    elev = np.clip(dirs[:, 2], 0.0, 1.0)[:, None]
    img[sky] = (1 - elev[sky]) * np.array([235.0, 215, 190]) + elev[sky] * np.array([210.0, 150, 90])
    on_ground = np.isfinite(t) & (idx < 0)
    p = eye + dirs[on_ground] * t[on_ground, None]
    # soil: two browns in irregular patches (a sum of sines) and fine grain
    patch = np.sin(1.3 * p[:, 0] + 0.4) * np.sin(1.1 * p[:, 1] - 0.7) + 0.5 * np.sin(3.1 * p[:, 0] + 2.3 * p[:, 1])
    soil = np.where((patch > 0)[:, None], [70.0, 105, 135], [85.0, 120, 150])
    img[on_ground] = soil * shade[on_ground, None] * rng.uniform(0.9, 1.1, (on_ground.sum(), 1))
    body = idx >= 0
    img[body] = colours[idx[body]] * shade[body, None]
    img += rng.normal(0.0, 3.0, img.shape)                      # sensor noise
    return np.clip(img, 0, 255).reshape(size_px, size_px, 3).astype(np.uint8)


def project(points_w: np.ndarray, eye: np.ndarray, rot: np.ndarray, f_px: float, size_px: int) -> np.ndarray:
    """Pixels (N, 2) of world points (N, 3), OpenCV's convention (pixel centres on integers, as the keypoint
    stage's annotations)."""
    pc = (points_w - eye) @ rot
    return f_px * pc[:, :2] / pc[:, 2:] + (size_px - 1) / 2


def _corners(m: BoxMachine) -> np.ndarray:
    signs = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], float)
    return np.concatenate([c + (signs * h) @ r.T for c, r, h in machine_boxes(m)])


def build_image(seed: int, size_px: int = 256, distance_m: tuple[float, float] = (8.0, 16.0),
                fill: tuple[float, float] = (0.5, 0.8),
                azimuth_deg: tuple[float, float] = (60.0, 120.0),
                height_m: tuple[float, float] = (1.5, 3.0)) -> tuple[np.ndarray, dict]:
    """One machine of random geometry, seen from ``azimuth_deg`` off the arm's heading (either side; the default
    is a side view, as the marker-less study's camera), from ``distance_m``, the camera ``height_m`` up; the focal
    length makes the machine span ``fill`` of the image. Returns the BGR image and its truth: ``keypoints_px``
    (4, 2), ``visible`` (4,) (the first hit on the ray to the point lies within 1.2 link widths of it, and it is
    inside the image), ``box_px`` (x, y, w, h; COCO: pixel i spans [i, i + 1]), ``keypoints_cam_m`` (4, 3) in the
    camera frame, ``mass_t``, ``tool``, the machine's ``lengths_m`` (boom, stick, pin to tool point) and
    ``boom_foot_m`` (ahead of the swing axis, above the ground), and the camera (``eye_m``, ``rot``: world from
    camera, ``f_px``; the world's ground is z = 0)."""
    rng = np.random.default_rng(seed)
    m = random_machine(rng, np.zeros(2))
    # the boom foot on the house's front face, as on real machines (the LiDAR builder puts it anywhere inside the
    # house, where a camera cannot see it)
    m = replace(m, foot_x_m=0.4 * m.house[0])
    pins = m.pins()
    heading = m.yaw_rad + m.swing_rad
    side = rng.choice([-1.0, 1.0]) * np.radians(rng.uniform(*azimuth_deg))
    world = _corners(m)
    centre = (world.min(axis=0) + world.max(axis=0)) / 2
    d = rng.uniform(*distance_m)
    eye = centre + np.array([d * np.cos(heading + side), d * np.sin(heading + side), 0.0])
    eye[2] = rng.uniform(*height_m)
    rot = look_at(eye, centre)
    corners = project(world, eye, rot, 1.0, 0)
    extent = float(np.ptp(corners, axis=0).max())
    f_px = rng.uniform(*fill) * size_px / extent
    sun = np.array([np.cos(rng.uniform(0, 2 * np.pi)), np.sin(rng.uniform(0, 2 * np.pi)), rng.uniform(0.6, 1.5)])
    sun /= np.linalg.norm(sun)
    img = render([m], eye, rot, f_px, size_px, sun, rng)
    kp = project(pins, eye, rot, f_px, size_px)
    to_pin = pins - eye
    rng_m = np.linalg.norm(to_pin, axis=1)
    t, _, _ = cast(eye, to_pin / rng_m[:, None], machine_boxes(m))
    inside = ((kp >= -0.5) & (kp <= size_px - 0.5)).all(axis=1)
    visible = (t >= rng_m - 1.2 * m.link_w_m) & inside
    c = project(world, eye, rot, f_px, size_px)
    lo, hi = np.clip(c.min(axis=0) + 0.5, 0, size_px), np.clip(c.max(axis=0) + 0.5, 0, size_px)
    reach = m.tool_m * (np.cos(m.opening_rad / 2) if m.tool == "gripper" else 1.0)
    return img, {"keypoints_px": kp, "visible": visible, "box_px": np.r_[lo, hi - lo], "mass_t": m.mass_t,
                 "tool": m.tool, "keypoints_cam_m": (pins - eye) @ rot, "eye_m": eye, "rot": rot, "f_px": f_px,
                 "lengths_m": (m.boom_m, m.stick_m, reach), "boom_foot_m": (m.foot_x_m, m.foot_z_m)}


def truth_inputs(t: dict, size_px: int = 256) -> tuple:
    """The project's camera, camera pose on the ground and machine geometry of one image's truth (``build_image``),
    as :meth:`sitepose.keypoints.predict.Predictor.predict` and ``fit_excavator`` take them."""
    from sitepose.core.camera import PinholeCamera
    from sitepose.core.kinematics import MachineGeometry
    from sitepose.core.transforms import RigidTransform

    c = (size_px - 1) / 2
    return (PinholeCamera(t["f_px"], t["f_px"], c, c, size_px, size_px),
            RigidTransform(t["rot"], t["eye_m"], "world", "camera"),
            MachineGeometry("box", *t["lengths_m"], *t["boom_foot_m"]))
