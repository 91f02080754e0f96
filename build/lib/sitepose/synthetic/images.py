"""Synthetic excavator images with exact truth: scene sampling, annotation (COCO keypoints) and the dataset writer.

Each image ``i`` of a dataset with seed ``s`` draws everything from ``np.random.default_rng([s, i])``, so an image
does not depend on which worker process made it or on how many images came before: same seed, same files.
The annotation format is documented in ``docs/readme/synth.md``.
"""

from __future__ import annotations

import itertools
import multiprocessing
import os
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from sitepose import __version__
from sitepose.core.camera import PinholeCamera
from sitepose.core.kinematics import JOINT_NAMES, KEYPOINT_NAMES, MachineGeometry, forward_kinematics
from sitepose.core.rotations import rot_z
from sitepose.core.transforms import look_at
from sitepose.errors import InputError
from sitepose.io.machines import load_machine
from sitepose.io.results import write_bytes_atomic, write_json_atomic
from sitepose.synthetic.excavator_scene import (
    MachineInstance,
    Part,
    box_part,
    keypoint_tolerance_m,
    machine_keypoints_world,
    machine_parts,
    mesh_for_key,
    sample_look,
    segment_part,
)
from sitepose.synthetic.render import (
    Effects,
    Lighting,
    SceneRenderer,
    apply_effects,
    background_photos,
    keypoint_visibility,
    randomise_appearance,
    sky_image,
)
from sitepose.synthetic.trajectories import dig_cycle, sample_pose

__all__ = [
    "CATEGORY",
    "HARD_CASES",
    "SceneSpec",
    "SynthOptions",
    "annotate",
    "coco_dataset",
    "generate_image",
    "parse_range",
    "parse_size",
    "sample_scene",
    "write_dataset",
]

HARD_CASES = ("occlusion", "truncation", "blur", "noise", "jpeg", "low_sun", "haze")
CATEGORY = {
    "id": 1,
    "name": "excavator",
    "supercategory": "machine",
    "keypoints": list(KEYPOINT_NAMES),
    "skeleton": [[1, 2], [2, 3], [3, 4]],
}
SOIL = ((0.55, 0.45, 0.33), (0.45, 0.36, 0.26), (0.62, 0.55, 0.42), (0.38, 0.33, 0.28), (0.50, 0.48, 0.40),
        (0.66, 0.50, 0.30))
GRAVEL = ((0.55, 0.55, 0.52), (0.45, 0.44, 0.42))
CONCRETE = ((0.62, 0.62, 0.60), (0.55, 0.56, 0.57), (0.70, 0.69, 0.66))
HIVIS = ((1.0, 0.55, 0.0), (0.85, 1.0, 0.1), (1.0, 0.3, 0.05))
HELMET = ((1.0, 1.0, 1.0), (1.0, 0.85, 0.0), (0.1, 0.3, 0.9), (0.9, 0.1, 0.1))
CLOTHES = ((0.15, 0.18, 0.3), (0.25, 0.25, 0.25), (0.3, 0.25, 0.18))
STYLE_DEFAULTS = {
    # presets with weights, camera distance (m), camera height (m)
    "site": ((("midsize-20t", 0.7), ("backhoe", 0.3)), (5.0, 40.0), (1.0, 10.0)),
    "lab": ((("kuka-kr120", 1.0),), (10.0, 10.0), (1.2, 3.0)),
}


def parse_range(text: str, name: str, *, integer: bool = False) -> tuple[float, float]:
    """``"5-40"``, ``"5:40"`` or ``"10"`` to ``(low, high)``; InputError naming ``name`` otherwise."""
    raw = str(text).strip().replace(":", "-")
    try:
        parts = [float(p) for p in raw.split("-")] if raw and not raw.startswith("-") else None
    except ValueError:
        parts = None
    if not parts or len(parts) > 2 or not all(np.isfinite(parts)):
        raise InputError(f"{name}: expected a number or a range LOW-HIGH, got {text!r}")
    lo, hi = parts[0], parts[-1]
    if lo > hi or lo < 0:
        raise InputError(f"{name}: need 0 <= low <= high, got {text!r}")
    if integer and (lo != int(lo) or hi != int(hi)):
        raise InputError(f"{name}: expected whole numbers, got {text!r}")
    return (int(lo), int(hi)) if integer else (lo, hi)


def parse_size(text: str) -> tuple[int, int]:
    """``"256"`` (square) or ``"WxH"`` to ``(width_px, height_px)``."""
    raw = str(text).lower().strip()
    try:
        w, h = (int(raw), int(raw)) if "x" not in raw else tuple(int(v) for v in raw.split("x"))
    except ValueError:
        raise InputError(f"size: expected N or WxH in pixels, got {text!r}") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise InputError(f"size: each side must be 16 to 8192 px, got {text!r}")
    return w, h


@dataclass(frozen=True)
class SynthOptions:
    """What to render. ``None`` ranges take the style's defaults (see ``STYLE_DEFAULTS``).

    ``placement`` of the other machines: ``beside`` the main one within the camera's view, or ``around`` it anywhere
    (the earlier rule; most then fall outside the image). A machine placed as an occluder stands in front either way.

    ``hard`` lists the hard cases that may be applied; each is applied to an image with probability ``hard_prob``.
    ``randomise``: domain randomisation of each finished render (:func:`randomise_appearance`: machine colours and
    textures, real photographs as sky and ground texture, lighting, lens blur, noise, JPEG), drawn from its own
    seed so the scene and its annotations are those of the plain render; off by default.
    ``fill`` is the fraction of the image's short side the main machine spans (the focal length follows from it,
    within ``hfov_deg``, the range of real site-camera lenses and zooms) unless ``fixed_hfov_deg`` is set.
    """

    style: str = "site"
    width_px: int = 256
    height_px: int = 256
    machines: tuple[int, int] = (1, 1)
    distance_m: tuple[float, float] | None = None
    height_m: tuple[float, float] | None = None
    presets: tuple[str, ...] | None = None
    hard: tuple[str, ...] = HARD_CASES
    hard_prob: float = 0.2
    fill: tuple[float, float] = (0.45, 0.9)
    hfov_deg: tuple[float, float] = (8.0, 100.0)
    fixed_hfov_deg: float | None = None
    workers_max: int = 3
    gripper_prob: float = 0.1
    shadow_prob: float = 0.0
    sequence_frames: int = 0
    image_format: str = "png"
    placement: str = "beside"
    randomise: bool = False

    def __post_init__(self) -> None:
        if self.style not in STYLE_DEFAULTS:
            raise InputError(f"style: must be one of {sorted(STYLE_DEFAULTS)}, got {self.style!r}")
        bad = [h for h in self.hard if h not in HARD_CASES]
        if bad:
            raise InputError(f"hard: unknown hard case(s) {bad}; known: {', '.join(HARD_CASES)}")
        if not (0 <= self.machines[0] <= self.machines[1] <= 8):
            raise InputError(f"machines: need 0 <= low <= high <= 8, got {self.machines}")
        for key in ("hard_prob", "shadow_prob", "gripper_prob"):
            if not 0 <= getattr(self, key) <= 1:
                raise InputError(f"{key}: must be within 0 to 1, got {getattr(self, key)}")
        if self.sequence_frames < 0 or self.sequence_frames == 1:
            raise InputError(f"sequence_frames: must be 0 (still images) or >= 2, got {self.sequence_frames}")
        if self.placement not in ("beside", "around"):
            raise InputError(f"placement: must be beside or around, got {self.placement!r}")
        if self.image_format not in ("png", "jpg"):
            raise InputError(f"image_format: must be png or jpg, got {self.image_format!r}")
        d = self.distance_range
        if d[0] < 2.0:
            raise InputError(f"distance_m: the camera must be at least 2 m from the machine, got {d}")
        for p in self.preset_weights:
            _geometry(p[0])

    @property
    def distance_range(self) -> tuple[float, float]:
        return self.distance_m or STYLE_DEFAULTS[self.style][1]

    @property
    def height_range(self) -> tuple[float, float]:
        return self.height_m or STYLE_DEFAULTS[self.style][2]

    @property
    def preset_weights(self) -> tuple[tuple[str, float], ...]:
        if self.presets:
            return tuple((p, 1.0) for p in self.presets)
        return STYLE_DEFAULTS[self.style][0]

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d.update(distance_m=self.distance_range, height_m=self.height_range,
                 presets=[p for p, _ in self.preset_weights])
        return d


@lru_cache(maxsize=32)
def _geometry(name: str) -> MachineGeometry:
    return load_machine(name)


@dataclass(frozen=True)
class SceneSpec:
    """Everything needed to render one image and annotate it."""

    camera: PinholeCamera
    world_from_camera: np.ndarray
    machines: tuple[MachineInstance, ...]
    props: tuple[Part, ...]
    lighting: Lighting
    effects: Effects
    style: str
    hard_cases: tuple[str, ...] = ()
    camera_distance_m: float = 0.0
    sky: bool = True
    extra: dict = field(default_factory=dict)

    def parts(self) -> list[Part]:
        out = list(self.props)
        for m in self.machines:
            out.extend(machine_parts(m))
        return out


# ------------------------------------------------------------------------------------------------ scene sampling


def _machine_points(m: MachineInstance) -> np.ndarray:
    """Keypoints plus the corners of the undercarriage and house roof, world frame (N, 3)."""
    b = m.geometry.body
    tl, tw = b.track_length_m, b.track_width_m
    top = b.track_height_m + b.house_height_m + b.cab_height_m
    corners = np.array([[sx * tl / 2, sy * tw / 2, z] for sx in (-1, 1) for sy in (-1, 1) for z in (0, top)])
    w = np.asarray(m.world_from_machine)
    return np.concatenate([machine_keypoints_world(m), corners @ w[:3, :3].T + w[:3, 3]])


def _footprint_m(g: MachineGeometry) -> float:
    return 0.5 * float(np.hypot(g.body.track_length_m, g.body.track_width_m))


def _reach_m(g: MachineGeometry) -> float:
    return float(g.boom_foot_x_m + g.boom_m + g.stick_m + g.bucket_m)


def _clearance_m(m: MachineInstance, eye) -> float:
    """Distance (m) from ``eye`` to the machine's arm (pin-to-pin segments) and its base footprint."""
    kp = machine_keypoints_world(m)
    d = []
    for a, b in itertools.pairwise(kp):
        t = np.clip(np.dot(eye - a, b - a) / max(np.dot(b - a, b - a), 1e-12), 0, 1)
        d.append(np.linalg.norm(eye - (a + t * (b - a))))
    d.append(np.linalg.norm(eye[:2] - m.world_from_machine[:2, 3]) - _footprint_m(m.geometry))
    return float(min(d))


def _make_machine(preset: str, machine_id: int, xy, yaw: float, opts: SynthOptions, rng) -> MachineInstance:
    g = _geometry(preset)
    min_z = 0.05 if preset.startswith("kuka") else -1.5
    q = sample_pose(g, rng, min_z_m=min_z)
    w = np.eye(4)
    w[:3, :3] = rot_z(yaw)
    w[:2, 3] = xy
    return MachineInstance(preset, machine_id, g, q, w, sample_look(preset, rng, opts.gripper_prob))


def _worker_parts(xy, yaw: float, rng, instance: int) -> list[Part]:
    """A simple box-and-sphere worker, 1.6-1.9 m tall, standing at ``xy`` facing ``yaw``."""
    h = rng.uniform(1.6, 1.9)
    frame = np.eye(4)
    frame[:3, :3] = rot_z(yaw)
    frame[:2, 3] = xy
    vest, helmet, clothes = HIVIS[rng.integers(3)], HELMET[rng.integers(4)], CLOTHES[rng.integers(3)]
    leg, torso = 0.47 * h, 0.3 * h
    parts = [box_part(frame, [0, y, leg / 2], [0.16, 0.14, leg], clothes, instance) for y in (-0.1, 0.1)]
    parts.append(box_part(frame, [0, 0, leg + torso / 2], [0.24, 0.42, torso], vest, instance))
    head_c = frame @ np.array([0, 0, leg + torso + 0.13 * h / 1.1, 1.0])
    m = np.eye(4)
    m[:3, 3] = head_c[:3]
    parts.append(Part("sphere", helmet, m @ np.diag([0.12, 0.12, 0.13, 1.0]), instance))
    swing = rng.uniform(-0.6, 0.6, 2)
    for side, s in zip((-1, 1), swing, strict=True):
        shoulder = frame @ np.array([0, side * 0.26, leg + torso * 0.92, 1.0])
        arm = 0.6 * h / 1.75
        hand = frame @ np.array([0.6 * arm * np.sin(s), side * 0.3, leg + torso * 0.92 - arm * np.cos(s), 1.0])
        parts.append(segment_part(shoulder[:3], hand[:3], 0.05, vest, instance))
    return parts


def _pile_part(xy, radius: float, height: float, color, yaw: float = 0.0, stretch: float = 1.0) -> Part:
    m = np.eye(4)
    m[:3, :3] = rot_z(yaw)
    m[:2, 3] = xy
    return Part("hemi", color, m @ np.diag([radius * stretch, radius, height, 1.0]))


def _flat_part(xy, size_xy, yaw: float, color, z: float = 0.01) -> Part:
    m = np.eye(4)
    m[:3, :3] = rot_z(yaw)
    m[:2, 3] = xy
    return box_part(m, [0, 0, z / 2], [size_xy[0], size_xy[1], z], color)


def _lighting(style: str, low_sun: bool, rng) -> Lighting:
    az = rng.uniform(-np.pi, np.pi)
    if style == "lab":
        elev = np.radians(rng.uniform(55, 85))
        colour, intensity, ambient = (1.0, 0.98, 0.95), rng.uniform(2.0, 3.5), rng.uniform(0.35, 0.5)
        sky = ((0.8, 0.8, 0.8), (0.8, 0.8, 0.8))
    else:
        elev = np.radians(rng.uniform(2, 12) if low_sun else rng.uniform(18, 75))
        warm = 1.0 - np.clip((np.degrees(elev) - 2) / 25, 0, 1)
        colour = (1.0, 0.95 - 0.3 * warm, 0.88 - 0.5 * warm)
        intensity = rng.uniform(2.5, 4.5) * (0.7 if low_sun else 1.0)
        ambient = rng.uniform(0.18, 0.4)
        overcast = rng.random() < 0.3
        sky = (((0.7, 0.72, 0.75), (0.82, 0.83, 0.85)) if overcast else
               ((rng.uniform(0.2, 0.4), rng.uniform(0.4, 0.6), rng.uniform(0.75, 0.95)),
                (0.78 + 0.15 * warm, 0.8, 0.88 - 0.2 * warm)))
        if overcast:
            intensity *= 0.5
            ambient += 0.15
    direction = -np.array([np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az), np.sin(elev)])
    return Lighting(tuple(direction), colour, float(intensity), float(rng.uniform(0.4, 1.0)), (ambient,) * 3,
                    tuple(map(float, sky[0])), tuple(map(float, sky[1])))


def sample_scene(opts: SynthOptions, rng, frame: int = 0) -> SceneSpec:
    """Draw one scene: machines, props, camera, light and effects, from ``rng``.

    With ``opts.sequence_frames`` = L >= 2 the main machine runs one dig-swing-dump-return cycle of L frames and
    ``frame`` picks the moment; everything else (camera, site, other machines, light) is the same in every frame
    drawn from the same ``rng`` seed.
    """
    rng = np.random.default_rng(rng)
    n_frames = opts.sequence_frames
    hard = tuple(h for h in opts.hard if rng.random() < opts.hard_prob)
    names = [p for p, _ in opts.preset_weights]
    weights = np.array([w for _, w in opts.preset_weights], float)
    weights /= weights.sum()
    lab = opts.style == "lab"
    if lab:  # indoors: lamps, no low sun
        hard = tuple(h for h in hard if h != "low_sun")

    # Main machine at the origin; the camera on a circle around it.
    preset = names[rng.choice(len(names), p=weights)]
    yaw = 0.0 if lab else rng.uniform(-np.pi, np.pi)
    dist = rng.uniform(*opts.distance_range)
    cam_h = rng.uniform(*opts.height_range)
    azim = rng.uniform(-np.radians(100), np.radians(100)) if lab else rng.uniform(-np.pi, np.pi)
    eye = np.array([dist * np.cos(azim), dist * np.sin(azim), cam_h])
    for _ in range(30):  # keep the arm clear of the camera: no pose that swings the bucket into the lens
        main = _make_machine(preset, 1, (0.0, 0.0), yaw, opts, rng)
        poses = [main]
        if n_frames >= 2:
            cycle = dig_cycle(main.geometry, n_frames, rng)
            poses = [replace(main, q_rad=q) for q in cycle]
        if min(_clearance_m(m, eye) for m in poses) > 1.5:
            break
    main = poses[min(frame, len(poses) - 1)]
    first = poses[0]
    pts = np.concatenate([_machine_points(m) for m in poses])
    centre = 0.5 * (pts.min(0) + pts.max(0))
    radius = float(np.max(np.linalg.norm(pts - centre, axis=1)))

    machines = [main]
    reach = [_reach_m(main.geometry)]
    props: list[Part] = []
    n_machines = int(rng.integers(opts.machines[0], opts.machines[1] + 1))
    occlusion = "occlusion" in hard
    occluder = str(rng.choice(["machine", "pile", "worker"])) if occlusion else ""
    if occluder == "machine" and n_machines == 0:
        occluder = "worker"
    if occluder == "machine" and n_machines < 2:
        n_machines = 2
    # Other machines stand where the camera, aimed at the main machine, will see them beside it: 0.3 to 0.8 of the
    # half field of view that the middle fill fraction gives off the line of sight (the focal length is drawn below).
    look = centre[:2] - eye[:2]
    half_fov = np.radians(opts.fixed_hfov_deg) / 2 if opts.fixed_hfov_deg else \
        np.arctan(radius / (np.mean(opts.fill) * float(np.linalg.norm(centre - eye))))
    for k in range(2, n_machines + 1):
        preset = names[rng.choice(len(names), p=weights)]
        g = _geometry(preset)
        beside = opts.placement == "beside" and not (k == 2 and occluder == "machine")
        for _ in range(50):
            if k == 2 and occluder == "machine":
                f = rng.uniform(0.35, 0.7)
                side = np.array([-eye[1], eye[0]]) / dist
                xy = eye[:2] * f + side * rng.uniform(-0.5, 0.5) * radius
            else:
                ang = rng.uniform(-np.pi, np.pi)
                xy = rng.uniform(1.0, 2.5) * (reach[0] + _reach_m(g)) * 0.6 * np.array([np.cos(ang), np.sin(ang)])
            ok = all(np.linalg.norm(xy - m.world_from_machine[:2, 3]) > _footprint_m(m.geometry) + _footprint_m(g) + 1.5
                     for m in machines)
            ok &= np.linalg.norm(xy - eye[:2]) > _reach_m(g) + 1.0
            if beside:   # in view beside the main machine, not hidden behind it
                to = xy - eye[:2]
                off = np.arccos(np.clip(np.dot(to, look) / (np.linalg.norm(to) * np.linalg.norm(look)), -1, 1))
                ok &= 0.3 * half_fov < off < 0.8 * half_fov
            if ok:
                machines.append(_make_machine(preset, k, xy, rng.uniform(-np.pi, np.pi), opts, rng))
                reach.append(_reach_m(g))
                break

    if occluder == "machine" and len(machines) < 2:  # no room for a machine in between (camera too close)
        occluder = "worker"

    # Camera: aim at the main machine, focal length from the fill fraction (or fixed), truncation on purpose.
    short = min(opts.width_px, opts.height_px)
    to_target = float(np.linalg.norm(centre - eye))
    if opts.fixed_hfov_deg:
        f_px = 0.5 * opts.width_px / np.tan(np.radians(opts.fixed_hfov_deg) / 2)
    else:
        f_px = rng.uniform(*opts.fill) * short * to_target / (2 * radius)
    f_min = 0.5 * opts.width_px / np.tan(np.radians(opts.hfov_deg[1]) / 2)
    f_max = 0.5 * opts.width_px / np.tan(np.radians(opts.hfov_deg[0]) / 2)
    target = centre + rng.normal(0, 0.08 * radius, 3)
    if "truncation" in hard:
        if not opts.fixed_hfov_deg:
            f_px *= rng.uniform(1.2, 2.0)
        view = (centre - eye) / to_target
        side = np.cross(view, [0, 0, 1.0])
        side /= max(np.linalg.norm(side), 1e-9)
        up = np.cross(side, view)
        shift = rng.normal(0, 1, 2)
        shift = shift / np.linalg.norm(shift) * rng.uniform(0.5, 0.9) * radius
        target = target + shift[0] * side + shift[1] * up
    f_px = float(np.clip(f_px, f_min, f_max))
    camera = PinholeCamera(f_px, f_px, (opts.width_px - 1) / 2, (opts.height_px - 1) / 2, opts.width_px,
                           opts.height_px)
    world_from_camera = look_at(eye, target).as_matrix()

    # Workers, piles, trench, ground.
    worker_id = -1
    n_workers = int(rng.integers(0, opts.workers_max + 1))
    for _ in range(n_workers):
        ang, r = rng.uniform(-np.pi, np.pi), rng.uniform(1.1, 2.0) * reach[0]
        xy = r * np.array([np.cos(ang), np.sin(ang)])
        yaw = rng.uniform(-np.pi, np.pi)
        if np.linalg.norm(xy - eye[:2]) < 2.0 or any(
                np.linalg.norm(xy - m.world_from_machine[:2, 3]) < _footprint_m(m.geometry) + 0.5 for m in machines):
            continue
        props.extend(_worker_parts(xy, yaw, rng, worker_id))
        worker_id -= 1
    if occluder == "worker":
        f = rng.uniform(0.25, 0.75)
        xy = eye[:2] * f + rng.normal(0, 0.15 * radius, 2)
        props.extend(_worker_parts(xy, rng.uniform(-np.pi, np.pi), rng, worker_id))
        worker_id -= 1
    if lab:
        props.extend(_lab_room(rng))
    else:
        props.extend(_site_terrain(rng, first, reach[0], eye, occluder == "pile", radius, machines))

    lighting = _lighting(opts.style, "low_sun" in hard and not lab, rng)
    lighting = replace(lighting, shadows=bool(rng.random() < opts.shadow_prob))
    eff = Effects(
        haze_per_m=float(rng.uniform(0.004, 0.03)) if "haze" in hard else 0.0,
        haze_color=tuple(map(float, rng.choice([(0.8, 0.78, 0.72), (0.75, 0.66, 0.52), (0.82, 0.83, 0.85)]))),
        blur_px=float(rng.uniform(3, 11)) if "blur" in hard else 0.0,
        blur_angle_deg=float(rng.uniform(0, 180)),
        noise_sigma=float(rng.uniform(3, 12)) if "noise" in hard else 0.0,
        jpeg_quality=int(rng.integers(8, 40)) if "jpeg" in hard else 0,
        seed=int(rng.integers(2**31)) + frame,
    )
    horiz = float(np.hypot(eye[0], eye[1]))
    if n_machines == 0:  # an empty site: framed, lit and propped as if the main machine stood there
        machines = []
    return SceneSpec(camera, world_from_camera, tuple(machines), tuple(props), lighting, eff, opts.style, hard,
                     horiz, sky=not lab, extra={"occluder": occluder or None, "hfov_deg": float(
                         np.degrees(2 * np.arctan(0.5 * opts.width_px / f_px)))})


def _site_terrain(rng, main: MachineInstance, reach: float, eye, pile_occluder: bool, radius: float,
                  machines: list[MachineInstance]) -> list[Part]:
    ground = tuple(float(np.clip(c * rng.uniform(0.85, 1.1), 0, 1)) for c in SOIL[rng.integers(len(SOIL))])
    props = [box_part(np.eye(4), [0, 0, -0.5], [1500.0, 1500.0, 1.0], ground)]
    for _ in range(int(rng.integers(2, 7))):  # patches of other soil / gravel
        xy = rng.uniform(-40, 40, 2)
        colour = (SOIL + GRAVEL)[rng.integers(len(SOIL) + len(GRAVEL))]
        props.append(_flat_part(xy, rng.uniform(4, 25, 2), rng.uniform(0, np.pi), colour, z=0.01 + 0.005 * len(props)))
    # A trench in front of the machine along its current swing, with its spoil ridge beside it.
    swing = main.q_rad[0] + np.arctan2(main.world_from_machine[1, 0], main.world_from_machine[0, 0])
    if rng.random() < 0.6:
        along = np.array([np.cos(swing), np.sin(swing)])
        mid = along * reach * rng.uniform(0.55, 0.8)
        length, width = reach * rng.uniform(0.5, 1.0), rng.uniform(1.2, 2.5)
        props.append(_flat_part(mid, (length, width), swing, (0.22, 0.17, 0.12), z=0.06))
        side = np.array([-along[1], along[0]]) * (width + rng.uniform(1.0, 2.0)) * rng.choice([-1, 1])
        props.append(_pile_part(mid + side, 1.5, rng.uniform(0.8, 1.6), SOIL[rng.integers(len(SOIL))], swing,
                                stretch=length / 3))
    for _ in range(int(rng.integers(2, 7))):  # spoil and aggregate piles away from the machines and the camera
        ang = rng.uniform(-np.pi, np.pi)
        xy = rng.uniform(1.3 * reach, 4.0 * reach) * np.array([np.cos(ang), np.sin(ang)])
        r_m, h_m, colour = rng.uniform(2, 7), rng.uniform(1, 4), (SOIL + GRAVEL)[rng.integers(8)]
        yaw, stretch = rng.uniform(0, np.pi), rng.uniform(0.8, 1.8)
        extent = r_m * stretch
        t = np.clip(np.dot(xy - eye[:2], -eye[:2]) / max(np.dot(eye[:2], eye[:2]), 1e-9), 0, 1)
        off_sightline = np.linalg.norm(xy - eye[:2] * (1 - t))  # distance to the camera-to-machine line
        if off_sightline < extent + 1.0 or any(
                np.linalg.norm(xy - m.world_from_machine[:2, 3]) < extent + _footprint_m(m.geometry) + 1.0
                for m in machines):
            continue
        props.append(_pile_part(xy, r_m, h_m, colour, yaw, stretch))
    if pile_occluder:  # a pile between camera and machine, hiding its lower part
        f = rng.uniform(0.5, 0.8)
        xy = eye[:2] * f
        props.append(_pile_part(xy, rng.uniform(0.35, 0.6) * radius, rng.uniform(0.2, 0.45) * radius,
                                SOIL[rng.integers(len(SOIL))], rng.uniform(0, np.pi)))
    return props


def _lab_room(rng) -> list[Part]:
    """Lab hall: concrete floor with yellow safety lines, walls and ceiling 16 m apart, a sand box by the robot."""
    floor = CONCRETE[rng.integers(len(CONCRETE))]
    wall = ((0.82, 0.82, 0.8), (0.7, 0.72, 0.75), (0.6, 0.62, 0.58))[rng.integers(3)]
    eye4 = np.eye(4)
    props = [box_part(eye4, [0, 0, -0.5], [60.0, 60.0, 1.0], floor),
             box_part(eye4, [0, 0, 12.5], [60.0, 60.0, 1.0], (0.9, 0.9, 0.9))]
    for x, y, sx, sy in ((16, 0, 1, 60), (-16, 0, 1, 60), (0, 16, 60, 1), (0, -16, 60, 1)):
        props.append(box_part(eye4, [x, y, 6], [sx, sy, 12], wall))
    for r in (3.5, 4.0):
        for s in (-1, 1):
            props.append(box_part(eye4, [s * r, 0, 0.005], [0.1, 2 * r, 0.01], (0.95, 0.8, 0.05)))
            props.append(box_part(eye4, [0, s * r, 0.005], [2 * r, 0.1, 0.01], (0.95, 0.8, 0.05)))
    props.append(_flat_part((1.8, rng.uniform(-0.8, 0.8)), (1.6, 1.6), 0.0, (0.75, 0.62, 0.42), z=0.12))
    for _ in range(int(rng.integers(0, 4))):  # crates and cabinets
        xy = rng.uniform(-14, 14, 2)
        if np.linalg.norm(xy) < 5:
            continue
        props.append(box_part(eye4, [xy[0], xy[1], 0.6], rng.uniform(0.6, 2.0, 3) * [1, 1, 1.5],
                              ((0.3, 0.4, 0.6), (0.5, 0.5, 0.5), (0.2, 0.5, 0.3))[rng.integers(3)]))
    return props


# -------------------------------------------------------------------------------------------------- annotation


def _part_corners(parts: list[Part]) -> np.ndarray:
    out = []
    for p in parts:
        lo, hi = mesh_for_key(p.mesh_key).bounds
        c = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        out.append((c @ np.asarray(p.world_from_mesh).T)[:, :3])
    return np.concatenate(out)


def _rle(mask: np.ndarray) -> dict:
    from pycocotools import mask as mask_util

    rle = mask_util.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": [int(v) for v in rle["size"]], "counts": rle["counts"].decode("ascii")}


def annotate(scene: SceneSpec, depth_m: np.ndarray, instance: np.ndarray) -> list[dict]:
    """COCO keypoint annotations (without ids) of every machine at least partly in view."""
    cam = scene.camera
    camera_from_world = np.linalg.inv(np.asarray(scene.world_from_camera))
    w, h = cam.width_px, cam.height_px
    anns = []
    for m in scene.machines:
        kp_w = machine_keypoints_world(m)
        kp_c = kp_w @ camera_from_world[:3, :3].T + camera_from_world[:3, 3]
        uv = cam.project(kp_c)
        tol = keypoint_tolerance_m(m.geometry)
        vis = keypoint_visibility(uv, kp_c[:, 2], depth_m, tol)
        mask = instance == m.machine_id
        corners = _part_corners(machine_parts(m))
        cc = corners @ camera_from_world[:3, :3].T + camera_from_world[:3, 3]
        cc = cc[cc[:, 2] > 0.05]
        if not mask.any() and not np.any(vis > 0):
            continue
        if len(cc):
            uvc = cam.project(cc)
            x0, y0 = uvc.min(0) + 0.5
            x1, y1 = uvc.max(0) + 0.5
        else:
            x0 = y0 = x1 = y1 = 0.0
        amodal = [float(x0), float(y0), float(x1 - x0), float(y1 - y0)]
        if mask.any():
            rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
            bbox = [float(cols[0]), float(rows[0]), float(cols[-1] - cols[0] + 1), float(rows[-1] - rows[0] + 1)]
            area = float(mask.sum())
        else:
            cx0, cy0 = np.clip([x0, y0], 0, [w, h])
            cx1, cy1 = np.clip([x1, y1], 0, [w, h])
            bbox = [float(cx0), float(cy0), float(cx1 - cx0), float(cy1 - cy0)]
            area = float(bbox[2] * bbox[3])
        kps = []
        for (u, v), s in zip(uv, vis, strict=True):
            kps.extend([float(u), float(v), int(s)] if s > 0 else [0.0, 0.0, 0])
        q_deg = np.degrees(m.q_rad)
        anns.append({
            "category_id": 1,
            "iscrowd": 0,
            "keypoints": kps,
            "num_keypoints": int(np.sum(vis > 0)),
            "bbox": bbox,
            "area": area,
            "segmentation": _rle(mask),
            "bbox_amodal": amodal,
            "keypoints_px_all": [[float(a), float(b)] if np.isfinite(a) else None for a, b in uv],
            "visibility": [int(v) for v in vis],
            "keypoints_cam_m": kp_c.tolist(),
            "keypoints_world_m": kp_w.tolist(),
            "keypoints_machine_m": forward_kinematics(m.geometry, m.q_rad).tolist(),
            "joint_angles_deg": {n: float(a) for n, a in zip(JOINT_NAMES, q_deg, strict=True)},
            "machine": m.geometry.name,
            "machine_source": m.preset,
            "machine_id": m.machine_id,
            "look": m.look.to_dict(),
            "world_from_machine": np.asarray(m.world_from_machine).tolist(),
            "depth_tolerance_m": tol.tolist(),
            "center_px": [float(x0 + (x1 - x0) / 2 - 0.5), float(y0 + (y1 - y0) / 2 - 0.5)],
            "scale": float(max(x1 - x0, y1 - y0) / 200.0),
        })
    return anns


def generate_image(index: int, seed: int, opts: SynthOptions, renderer: SceneRenderer,
                   ) -> tuple[np.ndarray, dict, list[dict], SceneSpec, np.ndarray]:
    """Render image ``index`` of the dataset with ``seed``: (RGB uint8, image record, annotations, scene, depth)."""
    sequence, frame = divmod(int(index), opts.sequence_frames) if opts.sequence_frames >= 2 else (int(index), 0)
    scene = sample_scene(opts, np.random.default_rng([int(seed), sequence]), frame)
    res = renderer.render(scene.parts(), scene.camera, scene.world_from_camera, scene.lighting)
    sky = sky_image(scene.camera, scene.world_from_camera, scene.lighting) if scene.sky else None
    image = apply_effects(res.color, res.depth_m, sky, scene.effects)
    randomised = None
    if opts.randomise:
        image, randomised = randomise_appearance(image, res.depth_m, res.instance,
                                                 np.random.default_rng([int(seed), sequence, frame, 20]),
                                                 background_photos())
    anns = annotate(scene, res.depth_m, res.instance)
    record = {
        "file_name": f"images/{index:06d}.{opts.image_format}",
        "width": scene.camera.width_px,
        "height": scene.camera.height_px,
        "camera": {**scene.camera.to_dict(), "hfov_deg": scene.extra["hfov_deg"]},
        "world_from_camera": np.asarray(scene.world_from_camera).tolist(),
        "camera_distance_m": scene.camera_distance_m,
        "style": scene.style,
        "hard_cases": list(scene.hard_cases),
        "occluder": scene.extra.get("occluder"),
        "lighting": scene.lighting.to_dict(),
        "effects": scene.effects.to_dict(),
        **({"randomised": randomised} if randomised is not None else {}),
        "seed": [int(seed), sequence],
        "sequence": sequence,
        "frame": frame,
    }
    return image, record, anns, scene, res.depth_m


def encode_image(image: np.ndarray, image_format: str) -> bytes:
    """PNG (lossless) or JPEG (quality 92) bytes of an RGB uint8 image."""
    ext = ".png" if image_format == "png" else ".jpg"
    params = [cv2.IMWRITE_PNG_COMPRESSION, 3] if ext == ".png" else [cv2.IMWRITE_JPEG_QUALITY, 92]
    ok, buf = cv2.imencode(ext, np.ascontiguousarray(image[..., ::-1]), params)
    if not ok:
        raise InputError(f"image_format: OpenCV could not encode {ext}")
    return buf.tobytes()


# -------------------------------------------------------------------------------------------------- dataset


_WORKER: dict = {}


_ONE_THREAD = ("LP_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _init_worker(opts: SynthOptions, seed: int, out: str) -> None:
    _WORKER.update(opts=opts, seed=seed, out=Path(out), renderer=SceneRenderer(opts.width_px, opts.height_px))


def _init_pool_worker(opts: SynthOptions, seed: int, out: str) -> None:
    from sitepose.io.workers import exit_with_parent

    exit_with_parent()  # a killed parent leaves no worker behind
    _init_worker(opts, seed, out)


def _work(index: int) -> tuple[int, dict, list[dict]]:
    opts, out = _WORKER["opts"], _WORKER["out"]
    image, record, anns, _, _ = generate_image(index, _WORKER["seed"], opts, _WORKER["renderer"])
    write_bytes_atomic(out / record["file_name"], encode_image(image, opts.image_format))
    return index, record, anns


def coco_dataset(records: list[dict], anns_per_image: list[list[dict]], opts: SynthOptions, seed: int) -> dict:
    """The COCO dictionary: ids assigned in image order (image id = index + 1, annotation ids from 1)."""
    images, annotations = [], []
    for i, (rec, anns) in enumerate(zip(records, anns_per_image, strict=True)):
        images.append({"id": i + 1, **rec})
        for a in anns:
            annotations.append({"id": len(annotations) + 1, "image_id": i + 1, **a})
    return {
        "info": {"description": "sitepose synthetic excavator keypoints", "version": __version__,
                 "seed": int(seed), "options": opts.to_dict(), "pixel_convention":
                 "keypoints: OpenCV (pixel centres on integers); bbox: COCO (pixel i spans [i, i+1])"},
        "licenses": [],
        "categories": [CATEGORY],
        "images": images,
        "annotations": annotations,
    }


def write_dataset(out: str | Path, n: int, opts: SynthOptions, seed: int = 0, workers: int = 0,
                  on_progress=None, on_result=None) -> Path:
    """Render ``n`` images into ``out/images`` and write ``out/annotations.json``; returns the JSON path.

    ``workers`` processes (0: one per CPU core) each keep their own renderer; ``on_progress(k)`` is called after
    each image with the number done, ``on_result(index, record, anns)`` with each image's annotations as it is
    written (so a caller can keep them incrementally). Workers are spawned (and exit with their parent), so a
    script that calls this with ``workers != 1`` must do so under ``if __name__ == "__main__":``.
    """
    if n < 1:
        raise InputError(f"n: must be >= 1, got {n}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: output must be a folder, found a file")
    (out / "images").mkdir(parents=True, exist_ok=True)
    workers = workers or multiprocessing.cpu_count()
    workers = max(1, min(workers, n))
    results: dict[int, tuple[dict, list[dict]]] = {}
    if workers == 1:
        _init_worker(opts, seed, str(out))
        try:
            for i in range(n):
                idx, rec, anns = _work(i)
                results[idx] = (rec, anns)
                if on_result:
                    on_result(idx, rec, anns)
                if on_progress:
                    on_progress(len(results))
        finally:
            _WORKER.pop("renderer").close()
    else:
        ctx = multiprocessing.get_context("spawn")
        # One BLAS / OpenMP / llvmpipe thread per worker (the processes share the cores): set for the children
        # as they start, then restored here.
        saved = {k: os.environ.get(k) for k in _ONE_THREAD}
        for k in _ONE_THREAD:
            os.environ.setdefault(k, "1")
        try:
            pool = ctx.Pool(workers, initializer=_init_pool_worker, initargs=(opts, seed, str(out)))
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        with pool:
            for idx, rec, anns in pool.imap_unordered(_work, range(n), chunksize=2):
                results[idx] = (rec, anns)
                if on_result:
                    on_result(idx, rec, anns)
                if on_progress:
                    on_progress(len(results))
    order = sorted(results)
    coco = coco_dataset([results[i][0] for i in order], [results[i][1] for i in order], opts, seed)
    return write_json_atomic(out / "annotations.json", coco, indent=None)
