"""Articulated excavator (and the KUKA-arm lab stand-in) as a list of renderable parts, from the shared kinematics.

A machine is described by its geometry (:class:`sitepose.core.kinematics.MachineGeometry`), joint angles ``q`` (rad),
its pose on the site (``world_from_machine``, 4x4) and a :class:`MachineLook` (colours and shape variant). Every
part is a :class:`Part`: a mesh named by a cache key (so a renderer builds each mesh once), a colour and a 4x4
``world_from_mesh`` that may carry a scale. The link frames follow the kinematics exactly, so the keypoints of
:func:`machine_keypoints_world` lie on the pin axes of the rendered links.

Link frames (right-handed): x along the link's pin-to-pin line, y along the pin axis (the machine's left), z the
link's "up" in the arm plane. The machine frame is ROS-like: x forward at zero swing, y left, z up, origin on the
swing axis at ground level.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
import trimesh

from sitepose.core.kinematics import MachineGeometry, absolute_from_relative, forward_kinematics
from sitepose.core.rotations import rot_y, rot_z
from sitepose.core.shapes import cab_size_m
from sitepose.errors import InputError

__all__ = [
    "MachineInstance",
    "MachineLook",
    "Part",
    "box_part",
    "keypoint_tolerance_m",
    "link_frames",
    "machine_keypoints_world",
    "machine_parts",
    "mesh_for_key",
    "sample_look",
    "segment_part",
]

# Palettes (RGB 0-1). Finite on purpose: a renderer caches one mesh per (shape, colour).
BODY_COLOURS = {
    "cat-yellow": (0.93, 0.70, 0.08),
    "komatsu-yellow": (0.95, 0.78, 0.20),
    "hitachi-orange": (0.92, 0.45, 0.08),
    "volvo-grey": (0.62, 0.63, 0.60),
    "kobelco-blue": (0.16, 0.35, 0.65),
    "jcb-yellow": (0.98, 0.75, 0.0),
    "white": (0.85, 0.85, 0.82),
    "kuka-orange": (0.95, 0.38, 0.02),
}
DARK = (0.08, 0.08, 0.08)
STEEL = (0.35, 0.35, 0.36)
GLASS = (0.12, 0.16, 0.20)
CHROME = (0.75, 0.75, 0.75)


@dataclass(frozen=True)
class Part:
    """One mesh to draw: cache key of its shape, RGB colour (0-1), pose (may include scale), owner instance id.

    ``instance`` is the 1-based index of the machine the part belongs to, 0 for the scene (ground, piles), and a
    negative number for workers. ``role`` names the machine part it belongs to (``track``, ``house``, ``cab``,
    ``boom``, ``stick``, ``bucket``: the boxes of :func:`sitepose.core.shapes.body_boxes`; ``ring``, ``pin``,
    ``ram``, ``bracket``: hardware between them), empty for the scene.
    """

    mesh_key: str
    color: tuple[float, float, float]
    world_from_mesh: np.ndarray
    instance: int = 0
    role: str = ""


@dataclass(frozen=True)
class MachineLook:
    """Colours and shape variant of one machine."""

    style: str = "excavator"            # "excavator" | "kuka"
    body_color: str = "cat-yellow"
    boom_shape: str = "bent"            # "straight" | "bent"
    end_effector: str = "bucket"        # "bucket" | "gripper"
    undercarriage: str = "tracks"       # "tracks" | "wheels" | "pedestal"
    bucket_shape: str = "digging"       # "digging" | "wide"
    tint: float = 1.0                   # brightness factor on the body colour (paint, dirt, exposure)
    teeth: bool = True

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class MachineInstance:
    """One machine in a scene: preset name, id, geometry, joint angles (4,) rad, 4x4 world_from_machine, look."""

    preset: str
    machine_id: int
    geometry: MachineGeometry
    q_rad: np.ndarray
    world_from_machine: np.ndarray
    look: MachineLook = field(default_factory=MachineLook)


def sample_look(preset: str, rng, gripper_prob: float = 0.1) -> MachineLook:
    """A random look for a preset: the KUKA preset gets the lab arm, the backhoe wheels, others tracks."""
    rng = np.random.default_rng(rng)
    effector = "gripper" if rng.random() < gripper_prob else "bucket"
    if preset.startswith("kuka"):
        shape = str(rng.choice(["digging", "wide"]))
        return MachineLook("kuka", "kuka-orange", "straight", effector, "pedestal", shape,
                           float(rng.uniform(0.9, 1.05)), bool(rng.random() < 0.5))
    colours = [c for c in BODY_COLOURS if c != "kuka-orange"]
    under = "wheels" if preset == "backhoe" else "tracks"
    return MachineLook("excavator", str(rng.choice(colours)), str(rng.choice(["straight", "bent", "bent"])), effector,
                       under, str(rng.choice(["digging", "digging", "wide"])), float(rng.uniform(0.75, 1.08)),
                       bool(rng.random() < 0.8))


# ----------------------------------------------------------------------------------------------------------- meshes


@lru_cache(maxsize=256)
def mesh_for_key(key: str) -> trimesh.Trimesh:
    """The mesh named by ``key``: unit primitives (``box``, ``cyl``, ``sphere``, ``hemi``) or a parametric
    ``bucket:L:W:shape`` / ``finger:L:W`` in its link frame (m). Shared, do not modify the result."""
    kind, *args = key.split(":")
    if kind == "box":
        return trimesh.creation.box((1.0, 1.0, 1.0))
    if kind == "cyl":  # radius 0.5, height 1 along z, centred
        return trimesh.creation.cylinder(radius=0.5, height=1.0, sections=20)
    if kind == "sphere":
        return trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    if kind == "hemi":  # a pile: upper half of a unit sphere, flat side on z = 0
        s = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
        v = s.vertices.copy()
        v[:, 2] = np.maximum(v[:, 2], 0.0)
        return trimesh.Trimesh(v, s.faces, process=True)
    if kind == "bucket":
        length, width = float(args[0]), float(args[1])
        return _bucket_mesh(length, width, args[2])
    if kind == "finger":
        length, width = float(args[0]), float(args[1])
        return _finger_mesh(length, width)
    raise InputError(f"mesh key: unknown shape {key!r}")


def _bucket_mesh(length_m: float, width_m: float, shape: str) -> trimesh.Trimesh:
    """Convex bucket in its link frame: pin at the origin, tip at (L, 0, 0), back bulging towards +z."""
    L = length_m
    bulge = 0.55 if shape == "digging" else 0.42
    profile = np.array([[-0.08 * L, 0.10 * L], [0.05 * L, 0.32 * L], [0.45 * L, bulge * L], [0.85 * L, 0.30 * L],
                        [L, 0.0], [0.92 * L, -0.06 * L], [0.10 * L, -0.10 * L]])
    half = 0.5 * width_m
    pts = np.concatenate([np.column_stack([profile[:, 0], np.full(len(profile), y), profile[:, 1]])
                          for y in (-half, half)])
    return trimesh.convex.convex_hull(pts)


def _finger_mesh(length_m: float, width_m: float) -> trimesh.Trimesh:
    """One gripper finger (a tapered slab) from the pin towards +x, ending at (L, 0, 0)."""
    L, h = length_m, 0.5 * width_m
    profile = np.array([[0.0, 0.12 * L], [0.0, -0.12 * L], [L, 0.0], [0.9 * L, 0.06 * L]])
    pts = np.concatenate([np.column_stack([profile[:, 0], np.full(4, y), profile[:, 1]]) for y in (-h, h)])
    return trimesh.convex.convex_hull(pts)


# ------------------------------------------------------------------------------------------------------- parts


def _pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rotation
    m[:3, 3] = translation
    return m


def box_part(frame: np.ndarray, centre, size, color, instance: int = 0) -> Part:
    """A box of ``size`` (x, y, z, m) centred at ``centre`` in the 4x4 ``frame``."""
    local = np.diag([*np.asarray(size, float), 1.0])
    local[:3, 3] = centre
    return Part("box", tuple(color), frame @ local, instance)


def _cyl_y(frame, centre, radius, length, color, instance) -> Part:
    """A cylinder along the frame's y axis (a pin, a wheel)."""
    local = _pose(np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), np.asarray(centre, float))
    return Part("cyl", tuple(color), frame @ local @ np.diag([2 * radius, 2 * radius, length, 1.0]), instance)


def segment_part(a, b, radius: float, color, instance: int = 0) -> Part:
    """A cylinder of ``radius`` from point ``a`` to point ``b`` (world, m): hydraulic rams, limbs."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    z = axis / max(length, 1e-9)
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = _pose(np.column_stack([x, y, z]), 0.5 * (a + b))
    return Part("cyl", tuple(color), m @ np.diag([2 * radius, 2 * radius, max(length, 1e-6), 1.0]), instance)


def link_frames(geometry: MachineGeometry, q_rad) -> dict[str, np.ndarray]:
    """4x4 machine_from_link frames of ``house`` (swing), ``boom``, ``stick`` and ``bucket`` for joint angles q."""
    q = np.asarray(q_rad, dtype=float).reshape(4)
    house = _pose(rot_z(q[0]), np.zeros(3))
    kp = forward_kinematics(geometry, q)
    incl = absolute_from_relative(q)
    frames = {"house": house}
    for name, k, a in zip(("boom", "stick", "bucket"), range(3), incl, strict=True):
        # rot_y(-a) turns the link x axis up by inclination a in the arm plane.
        frames[name] = _pose(rot_z(q[0]) @ rot_y(-a), kp[k])
    return frames


def machine_keypoints_world(machine: MachineInstance) -> np.ndarray:
    """The four keypoints (4, 3) in the world frame, m."""
    kp = forward_kinematics(machine.geometry, machine.q_rad)
    w = np.asarray(machine.world_from_machine, float)
    return kp @ w[:3, :3].T + w[:3, 3]


def _link_height(geometry: MachineGeometry, name: str) -> float:
    length = geometry.boom_m if name == "boom" else geometry.stick_m
    return max(0.12 * length, 0.8 * geometry.body.link_width_m)


def keypoint_tolerance_m(geometry: MachineGeometry) -> np.ndarray:
    """Depth-test tolerance (4,) per keypoint, m: how far the machine's own hardware at a pin may lie in front of it.

    A pin sits inside the links that meet there, so the depth buffer at a visible keypoint shows their near
    surface: up to half the diagonal of the widest cross-section meeting there (or the stick's tail beyond the
    boom-stick pin, the bucket's side plates at the bucket pin and tip), times 1.1, plus 3 cm.
    """
    b = geometry.body
    lw = b.link_width_m
    bw = b.bucket_width_m
    boom_h, stick_h = _link_height(geometry, "boom"), _link_height(geometry, "stick")

    def half_diag(w: float, h: float) -> float:
        return 0.5 * float(np.hypot(w, h))

    reach = np.array([
        max(half_diag(lw + 0.3, boom_h), 0.25),                                          # boom foot in its bracket
        max(half_diag(lw, boom_h), half_diag(0.85 * lw, stick_h), 0.18 * geometry.stick_m, 0.5 * lw + 0.06),
        max(half_diag(0.85 * lw, stick_h), half_diag(bw, 0.3 * geometry.bucket_m)),      # bucket pin
        half_diag(bw, 0.1 * geometry.bucket_m),                                          # cutting edge
    ])
    return 1.1 * reach + 0.03


def machine_parts(machine: MachineInstance) -> list[Part]:
    """Every part of one machine in the world frame, the links posed by the kinematics."""
    g, look, inst = machine.geometry, machine.look, machine.machine_id
    w = np.asarray(machine.world_from_machine, float)
    f = {k: w @ v for k, v in link_frames(g, machine.q_rad).items()}
    b = g.body
    body = tuple(float(np.clip(c * look.tint, 0, 1)) for c in BODY_COLOURS.get(look.body_color,
                                                                               BODY_COLOURS["cat-yellow"]))
    link_w = b.link_width_m
    parts: list[Part] = []
    kuka = look.style == "kuka"
    start = 0

    def tag(role: str) -> None:  # the parts appended since the last tag belong to ``role``
        nonlocal start
        parts[start:] = [replace(p, role=role) for p in parts[start:]]
        start = len(parts)

    # Undercarriage (does not swing).
    th, tl, tw = b.track_height_m, b.track_length_m, b.track_width_m
    if look.undercarriage == "pedestal":
        parts.append(Part("cyl", DARK, w @ _pose(np.eye(3), [0, 0, th / 2]) @ np.diag([tw, tw, th, 1.0]), inst))
        parts.append(box_part(w, [0, 0, 0.02], [tl * 1.6, tw * 1.6, 0.04], STEEL, inst))
    elif look.undercarriage == "wheels":
        parts.append(box_part(w, [0, 0, th * 0.85], [tl, tw * 0.8, th * 0.6], body, inst))
        r = 0.5 * th
        for x in (-0.32 * tl, 0.32 * tl):
            for y in (-0.42 * tw, 0.42 * tw):
                parts.append(_cyl_y(w, [x, y, r], r, 0.35 * tw / 2, DARK, inst))
    else:
        shoe = 0.24 * tw
        for y in (-(tw - shoe) / 2, (tw - shoe) / 2):
            parts.append(box_part(w, [0, y, th / 2], [tl - th, shoe, th], DARK, inst))
            for x in (-(tl - th) / 2, (tl - th) / 2):
                parts.append(_cyl_y(w, [x, y, th / 2], th / 2, shoe, DARK, inst))
        parts.append(box_part(w, [0, 0, th * 0.55], [tl * 0.5, tw - 2 * shoe, th * 0.5], STEEL, inst))
    tag("track")

    # Upper structure (swings with the house frame).
    hh, hl, hw = b.house_height_m, b.house_length_m, b.house_width_m
    ring = 0.08 if not kuka else 0.0
    z0 = th + ring
    front = g.boom_foot_x_m - 0.1 * hl
    house_frame = f["house"]
    if kuka:
        parts.append(Part("cyl", body, house_frame @ _pose(np.eye(3), [0.1 * hl, 0, z0 + hh / 2])
                          @ np.diag([0.9 * hw, 0.9 * hw, hh, 1.0]), inst))
        parts.append(box_part(house_frame, [g.boom_foot_x_m * 0.6, 0, (z0 + g.boom_foot_z_m) / 2 + 0.1],
                              [0.5 * hl, 0.7 * link_w, max(g.boom_foot_z_m - z0, 0.1) + 0.2], body, inst))
    else:
        parts.append(Part("cyl", DARK, house_frame @ _pose(np.eye(3), [0, 0, th + ring / 2])
                          @ np.diag([0.7 * tw, 0.7 * tw, ring, 1.0]), inst))
        tag("ring")
        parts.append(box_part(house_frame, [front - hl / 2, 0, z0 + hh / 2], [hl, hw, hh], body, inst))
        parts.append(box_part(house_frame, [front - hl + 0.2 * hl / 2 - 0.05, 0, z0 + hh * 0.55],
                              [0.2 * hl, hw * 0.98, hh * 1.1], body, inst))  # counterweight
        tag("house")
        cab_l, cab_w, cab_h = cab_size_m(g)
        if cab_h > 0:
            cy = hw / 2 - cab_w / 2
            cx = front - cab_l / 2 + 0.05
            parts.append(box_part(house_frame, [cx, cy, z0 + hh + cab_h / 2], [cab_l, cab_w, cab_h], GLASS, inst))
            parts.append(box_part(house_frame, [cx - 0.04 * cab_l, cy, z0 + hh + cab_h * 0.97],
                                  [cab_l * 1.02, cab_w * 1.04, cab_h * 0.08], body, inst))
            parts.append(box_part(house_frame, [cx - cab_l * 0.3, cy, z0 + hh + cab_h * 0.45],
                                  [cab_l * 0.42, cab_w * 1.02, cab_h * 0.9], body, inst))
        tag("cab")
        # Boom-foot bracket.
        parts.append(box_part(house_frame, [g.boom_foot_x_m - 0.1, 0, (z0 + hh + g.boom_foot_z_m) / 2],
                              [0.5, link_w + 0.3, max(g.boom_foot_z_m - z0 - hh, 0.0) + 0.6], body, inst))
    tag("house" if kuka else "bracket")

    # Boom.
    boom_h = _link_height(g, "boom")
    L = g.boom_m
    if look.boom_shape == "bent":
        knee = np.array([0.5 * L, 0.0, 0.16 * L])
        for a, c in (((0.0, 0, 0), knee), (knee, (L, 0, 0))):
            a, c = np.asarray(a, float), np.asarray(c, float)
            seg = c - a
            ang = np.arctan2(seg[2], seg[0])
            m = f["boom"] @ _pose(rot_y(-ang), 0.5 * (a + c))
            parts.append(box_part(m, [0, 0, 0], [np.linalg.norm(seg) + boom_h * 0.7, link_w, boom_h], body, inst))
    else:
        parts.append(box_part(f["boom"], [L / 2, 0, 0], [L + boom_h * 0.6, link_w, boom_h], body, inst))
    tag("boom")
    for k, frame in ((0, f["boom"]), (1, f["stick"])):
        parts.append(_cyl_y(frame, [0, 0, 0], 0.45 * (boom_h if k == 0 else _link_height(g, "stick")),
                            link_w + 0.12, STEEL if not kuka else DARK, inst))
    tag("pin")

    # Stick.
    stick_h = _link_height(g, "stick")
    S = g.stick_m
    tail = 0.18 * S if not kuka else 0.05 * S
    parts.append(box_part(f["stick"], [(S - tail) / 2, 0, 0], [S + tail, 0.85 * link_w, stick_h],
                          body if kuka or look.body_color != "white" else BODY_COLOURS["volvo-grey"], inst))
    tag("stick")
    parts.append(_cyl_y(f["bucket"], [0, 0, 0], 0.4 * stick_h, b.bucket_width_m * 0.9, STEEL, inst))
    tag("pin")

    # Hydraulic rams (excavators only): boom, stick and bucket cylinders.
    if not kuka:
        ram_r = 0.11 * link_w + 0.03
        base = f["house"] @ np.array([g.boom_foot_x_m + 0.35, 0, z0 + 0.35 * hh, 1.0])
        boom_pt = f["boom"] @ np.array([0.42 * L, 0, -0.55 * boom_h, 1.0])
        parts.append(segment_part(base[:3], boom_pt[:3], ram_r, CHROME, inst))
        a = f["boom"] @ np.array([0.55 * L, 0, 0.6 * boom_h + (0.1 * L if look.boom_shape == "bent" else 0), 1.0])
        c = f["stick"] @ np.array([-tail * 0.9, 0, 0.5 * stick_h, 1.0])
        parts.append(segment_part(a[:3], c[:3], ram_r * 0.9, CHROME, inst))
        a = f["stick"] @ np.array([0.15 * S, 0, 0.55 * stick_h, 1.0])
        c = f["bucket"] @ np.array([0.12 * g.bucket_m, 0, 0.35 * g.bucket_m, 1.0])
        parts.append(segment_part(a[:3], c[:3], ram_r * 0.8, CHROME, inst))
        tag("ram")

    # End effector.
    bw = b.bucket_width_m
    if look.end_effector == "gripper":
        L3 = g.bucket_m
        for side in (-1.0, 1.0):
            # Fingers from +-0.15 L at the pin to +-0.03 L at the tip keypoint (L, 0, 0): a closed grab.
            ang = np.arctan2(-side * 0.12, 1.0)
            fm = f["bucket"] @ _pose(rot_y(-ang), [0, 0, side * 0.15 * L3])
            parts.append(Part(f"finger:{L3 * np.hypot(1, 0.12):.3f}:{bw * 0.5:.3f}", DARK, fm, inst))
    else:
        parts.append(Part(f"bucket:{g.bucket_m:.3f}:{bw:.3f}:{look.bucket_shape}", DARK if kuka else STEEL,
                          f["bucket"], inst))
        if look.teeth:  # teeth along the cutting edge, ending at the tip line x = L (the keypoint stays the tip)
            L3 = g.bucket_m
            n_teeth = max(3, round(bw / 0.25))
            for y in np.linspace(-0.42 * bw, 0.42 * bw, n_teeth):
                parts.append(box_part(f["bucket"], [0.93 * L3, y, 0.0], [0.14 * L3, 0.07 * bw, 0.06 * L3], DARK,
                                      inst))
    tag("bucket")
    return parts
