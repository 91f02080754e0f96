"""Synthetic marker scenes: AprilTags on a planar excavator arm seen by a pinhole camera, with exact truth.

Each tag bitmap (tag36h11 from OpenCV's aruco module, turned to the AprilTag library's upright orientation) is
warped with ``cv2.warpPerspective`` into a small supersampled window around its image, composited on a textured
background with the arm drawn behind it, then lit, blurred, motion-blurred (the exposure is integrated over
sub-steps of the arm's motion) and given sensor noise. A 1280x720 frame takes a few milliseconds.

Tag mounting (the convention :mod:`sitepose.markers` assumes): every tag lies on the side face of its link that
faces the camera, upright as printed, its bottom edge (AprilTag corners 0 to 1) along the link, pointing from the
link's first tag towards its second. The link's two tags are ``spacing_m`` apart, centre to centre, on the pin line,
so the marker line is the pin line (no kinematic-equivalency offset) unless ``marker_tilt_deg`` tilts it.

Machine frame as in :mod:`sitepose.core.kinematics` (x forward, y left, z up, arm in the x-z plane at zero swing);
the camera stands on the machine's right (y < 0) looking at the arm, so the machine's forward is image right.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from sitepose.core.camera import PinholeCamera
from sitepose.core.kinematics import MachineGeometry, forward_kinematics, relative_from_absolute
from sitepose.core.transforms import RigidTransform, look_at
from sitepose.errors import InputError
from sitepose.io.machines import load_machine

__all__ = [
    "LINKS",
    "MarkerFrame",
    "MarkerLayout",
    "MarkerScene",
    "make_marker_scene",
    "project_tags",
    "render_marker_frame",
    "scene_rig_dict",
    "sweep_inclinations_deg",
    "tag_bitmap",
    "tag_corners_world",
]

LINKS = ("boom", "stick", "bucket")
_BORDER_CELLS = 1  # white quiet zone around the 8-cell black square (tag36h11: 6 data cells + black border)
_CELLS = 8


@lru_cache(maxsize=256)
def tag_bitmap(tag_id: int, px_per_cell: int = 8) -> np.ndarray:
    """A tag36h11 image (float32, 0 black to 1 white) with a one-cell white border, upright for AprilTag.

    OpenCV's aruco bitmap is the AprilTag image turned by 180 deg; turning it back puts the detector's corner 0 at
    the bottom left. Shape ``(10 k, 10 k)`` for ``k = px_per_cell``.
    """
    if not (0 <= tag_id < 587):
        raise InputError(f"tag_id: tag36h11 has ids 0..586, got {tag_id}")
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    img = cv2.rotate(cv2.aruco.generateImageMarker(d, int(tag_id), _CELLS), cv2.ROTATE_180)
    img = np.pad(img, _BORDER_CELLS, constant_values=255)
    img = cv2.resize(img, None, fx=px_per_cell, fy=px_per_cell, interpolation=cv2.INTER_NEAREST)
    out = img.astype(np.float32) / 255.0
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class MarkerLayout:
    """Where the tags sit: ids per link, tag size, centre-to-centre spacing, pair centre along each link (m).

    ``*_center_m`` is measured along the link from its proximal pin; ``face_y_m`` is the lateral position of the
    tag faces (negative: the machine's right side, where the camera then stands; positive: its left side, where
    the machine's forward points image left). ``reference_id`` puts an upright tag on the house at
    ``reference_xz_m``; ``bucket_ids`` adds a pair on the bucket.
    """

    tag_size_m: float = 0.1524
    spacing_m: float = 1.0
    boom_ids: tuple[int, int] = (0, 1)
    stick_ids: tuple[int, int] = (2, 3)
    bucket_ids: tuple[int, int] | None = None
    boom_center_m: float = 4.0
    stick_center_m: float = 1.1
    bucket_center_m: float = 0.7
    bucket_spacing_m: float = 0.5
    marker_tilt_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    face_y_m: float = -0.3
    reference_id: int | None = None
    reference_xz_m: tuple[float, float] = (0.9, 2.4)
    reference_face_y_m: float = -1.3

    def __post_init__(self) -> None:
        if not (self.tag_size_m > 0 and self.spacing_m > self.tag_size_m):
            raise InputError(f"spacing_m: must exceed tag_size_m > 0, got {self.spacing_m} and {self.tag_size_m}")

    @property
    def face_normal(self) -> np.ndarray:
        """The tags' z axis (into the tag, away from the camera) in the machine frame."""
        return np.array([0.0, 1.0 if self.face_y_m < 0 else -1.0, 0.0])

    def link_ids(self) -> dict[str, tuple[int, int]]:
        out = {"boom": self.boom_ids, "stick": self.stick_ids}
        if self.bucket_ids is not None:
            out["bucket"] = self.bucket_ids
        return out


def tag_corners_world(center_m, x_axis, tag_size_m: float, face_normal=(0.0, 1.0, 0.0), border: float = 0.0):
    """Corners (4, 3) in the detector's order for a tag at ``center_m`` with its x axis ``x_axis``.

    The tag frame is x right, y down, z into the tag (``face_normal``, pointing away from the viewer); corner k
    is ``(-h, h), (h, h), (h, -h), (-h, -h)`` with ``h = tag_size_m / 2 * (1 + border)``.
    """
    c = np.asarray(center_m, float)
    x = np.asarray(x_axis, float) / np.linalg.norm(x_axis)
    z = np.asarray(face_normal, float) / np.linalg.norm(face_normal)
    y = np.cross(z, x)
    h = 0.5 * tag_size_m * (1.0 + border)
    uv = np.array([[-h, h], [h, h], [h, -h], [-h, -h]])
    return c + uv[:, :1] * x + uv[:, 1:] * y


@dataclass(frozen=True)
class MarkerScene:
    """A camera, its pose and a static background for rendering marker frames of one machine."""

    camera: PinholeCamera
    world_from_camera: RigidTransform
    geometry: MachineGeometry
    layout: MarkerLayout
    background: np.ndarray = field(repr=False)
    noise_sigma: float = 2.0
    blur_sigma_px: float = 0.0
    light_gain: float = 1.0
    light_gradient: float = 0.15
    supersample: int = 3

    @property
    def camera_from_world(self) -> RigidTransform:
        return self.world_from_camera.inverse()


@dataclass(frozen=True)
class MarkerFrame:
    """A rendered frame and its truth.

    ``inclinations_deg``: absolute (boom, stick, bucket) pin-line inclinations (deg) at mid-exposure;
    ``corners_px``: tag id to (4, 2) projected corners (OpenCV convention, detector order) at mid-exposure, for
    tags inside the image; ``visible`` the ids whose corners all lie in the image.
    """

    image: np.ndarray
    inclinations_deg: np.ndarray
    corners_px: dict
    visible: tuple[int, ...]


def _background(width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    """A smooth textured grey background (sky above, ground below), float32 in 0..1."""
    coarse = rng.uniform(0.0, 1.0, (max(2, height // 40), max(2, width // 40))).astype(np.float32)
    tex = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    rows = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None]
    sky = 0.75 - 0.1 * rows
    ground = 0.45 + 0.05 * rows
    horizon = rng.uniform(0.55, 0.7)
    base = np.where(rows < horizon, sky, ground)
    return np.clip(base + 0.12 * (tex - 0.5), 0.05, 0.95).astype(np.float32)


def make_marker_scene(
    *,
    width_px: int = 1280,
    height_px: int = 720,
    hfov_deg: float = 60.0,
    distance_m: float = 6.0,
    off_normal_deg: float = 0.0,
    pitch_deg: float = 0.0,
    roll_deg: float = 0.0,
    layout: MarkerLayout | None = None,
    machine: str | MachineGeometry = "midsize-20t",
    aim_inclinations_deg=(30.0, -60.0, -90.0),
    noise_sigma: float = 2.0,
    blur_sigma_px: float = 0.0,
    light_gain: float = 1.0,
    dist=(),
    rng=None,
) -> MarkerScene:
    """A scene whose camera, ``distance_m`` from the tags' centroid at the aim pose, looks at that centroid.

    ``off_normal_deg`` turns the camera about the vertical through the centroid (0: optical axis normal to the
    arm plane); ``pitch_deg`` (positive: looking down) and ``roll_deg`` tilt it about its own axes afterwards.
    ``dist``: OpenCV distortion coefficients; each tag is then warped by the homography of its distorted corners
    (distortion is smooth over a tag's few dozen pixels).
    """
    rng = np.random.default_rng(rng)
    layout = layout or MarkerLayout()
    geometry = load_machine(machine) if isinstance(machine, str) else machine
    if not (distance_m > 0.5):
        raise InputError(f"distance_m: must be > 0.5, got {distance_m}")
    camera = PinholeCamera.from_fov(width_px, height_px, hfov_deg)
    if len(dist):
        camera = PinholeCamera(camera.fx, camera.fy, camera.cx, camera.cy, width_px, height_px, tuple(dist))
    centers = [c for c, _ in _tag_centers(geometry, layout, np.radians(aim_inclinations_deg)).values()]
    target = np.mean(centers, axis=0)
    target[1] = layout.face_y_m
    a = np.radians(off_normal_deg)
    side = -1.0 if layout.face_y_m < 0 else 1.0  # the camera stands on the side the tags face
    eye = target + distance_m * np.array([-side * np.sin(a), side * np.cos(a), 0.0])
    wfc = look_at(eye, target)
    tilt = cv2.Rodrigues(np.array([-np.radians(pitch_deg), 0.0, 0.0]))[0] @ \
        cv2.Rodrigues(np.array([0.0, 0.0, np.radians(roll_deg)]))[0]
    wfc = RigidTransform(wfc.rotation @ tilt, wfc.translation_m, "machine", "camera")
    return MarkerScene(camera, wfc, geometry, layout, _background(width_px, height_px, rng), noise_sigma,
                       blur_sigma_px, light_gain)


def _tag_centers(geometry: MachineGeometry, layout: MarkerLayout, incl_rad) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Tag id to (centre (3,), x axis (3,)) in the machine frame for absolute inclinations (3,) rad."""
    incl = np.asarray(incl_rad, float).reshape(3)
    q = np.concatenate([[0.0], relative_from_absolute(incl)])
    pins = forward_kinematics(geometry, q)
    out = {}
    spec = [("boom", layout.boom_ids, layout.boom_center_m, layout.spacing_m),
            ("stick", layout.stick_ids, layout.stick_center_m, layout.spacing_m),
            ("bucket", layout.bucket_ids, layout.bucket_center_m, layout.bucket_spacing_m)]
    for k, (_, ids, center_m, spacing) in enumerate(spec):
        if ids is None:
            continue
        a = incl[k]
        pin_dir = np.array([np.cos(a), 0.0, np.sin(a)])
        t = a + np.radians(layout.marker_tilt_deg[k])
        marker_dir = np.array([np.cos(t), 0.0, np.sin(t)])
        mid = pins[k] + center_m * pin_dir
        mid[1] = layout.face_y_m
        for sign, tag_id in zip((-0.5, 0.5), ids, strict=True):
            out[int(tag_id)] = (mid + sign * spacing * marker_dir, marker_dir)
    if layout.reference_id is not None:
        side = -1.0 if layout.face_y_m < 0 else 1.0
        c = np.array([layout.reference_xz_m[0], side * abs(layout.reference_face_y_m), layout.reference_xz_m[1]])
        # Upright as seen by the camera: its x axis points image right, the machine's forward or backward.
        out[int(layout.reference_id)] = (c, np.array([-side, 0.0, 0.0]))
    return out


def _arm_polygons(geometry: MachineGeometry, incl_rad, face_y_m: float) -> list[np.ndarray]:
    q = np.concatenate([[0.0], relative_from_absolute(np.asarray(incl_rad, float))])
    pins = forward_kinematics(geometry, q)
    w = float(geometry.body.link_width_m)
    polys = []
    for k in range(3):
        d = pins[k + 1] - pins[k]
        n = np.array([-d[2], 0.0, d[0]]) / max(np.linalg.norm(d), 1e-9)
        half = (0.6 if k < 2 else 0.9) * w
        p0, p1 = pins[k].copy(), pins[k + 1].copy()
        p0[1] = p1[1] = face_y_m + 0.05
        polys.append(np.array([p0 + half * n, p1 + half * n, p1 - half * n, p0 - half * n]))
    return polys


def render_marker_frame(
    scene: MarkerScene,
    inclinations_deg,
    *,
    rates_deg_s=(0.0, 0.0, 0.0),
    exposure_s: float = 0.0,
    draw_arm: bool = True,
    rng=None,
) -> MarkerFrame:
    """Render one BGR uint8 frame of the arm at absolute ``inclinations_deg`` (boom, stick, bucket).

    Motion blur integrates the exposure over sub-steps of the arm moving at ``rates_deg_s`` during
    ``exposure_s`` (centred on the frame time); lighting is a gain with a horizontal gradient; then Gaussian
    defocus ``scene.blur_sigma_px`` and Gaussian sensor noise ``scene.noise_sigma`` (grey levels).
    """
    rng = np.random.default_rng(rng)
    incl = np.radians(np.asarray(inclinations_deg, float).reshape(3))
    rates = np.radians(np.asarray(rates_deg_s, float).reshape(3))
    cam, cfw = scene.camera, scene.camera_from_world
    h_px, w_px = cam.height_px, cam.width_px
    layout = scene.layout
    normal = layout.face_normal

    def project(points):
        return cam.project(cfw.apply(points))

    albedo = scene.background.copy()
    if draw_arm:
        for poly in _arm_polygons(scene.geometry, incl, layout.face_y_m):
            uv = project(poly)
            if np.all(np.isfinite(uv)):
                cv2.fillConvexPoly(albedo, np.round(uv * 16).astype(np.int32), 0.62, cv2.LINE_AA, 4)

    span = float(np.max(np.abs(rates))) * exposure_s
    max_reach = scene.geometry.boom_m + scene.geometry.stick_m
    f = cam.fx / max(np.linalg.norm(cfw.translation_m), 1.0)
    n_sub = int(np.clip(np.ceil(span * max_reach * f / 0.5), 1, 24)) if span > 0 else 1
    offsets = (np.arange(n_sub) + 0.5) / n_sub - 0.5 if n_sub > 1 else np.zeros(1)
    sub_poses = [_tag_centers(scene.geometry, layout, incl + rates * exposure_s * o) for o in offsets]
    mid = _tag_centers(scene.geometry, layout, incl)

    S = int(scene.supersample)
    corners_out, visible = {}, []
    for tag_id, (c0, x0) in mid.items():
        exact = project(tag_corners_world(c0, x0, layout.tag_size_m, normal))
        if not np.all(np.isfinite(exact)):
            continue
        corners_out[tag_id] = exact
        if np.all((exact >= -0.5) & (exact[:, :1] <= w_px - 0.5) & (exact[:, 1:] <= h_px - 0.5)):
            visible.append(tag_id)
        border = 2.0 * _BORDER_CELLS / _CELLS
        outer = [project(tag_corners_world(p[tag_id][0], p[tag_id][1], layout.tag_size_m, normal, border))
                 for p in sub_poses]
        allpts = np.concatenate(outer)
        if not np.all(np.isfinite(allpts)):
            continue
        x_lo, y_lo = np.floor(allpts.min(0)).astype(int) - 2
        x_hi, y_hi = np.ceil(allpts.max(0)).astype(int) + 3
        x_lo, y_lo = max(x_lo, 0), max(y_lo, 0)
        x_hi, y_hi = min(x_hi, w_px), min(y_hi, h_px)
        if x_hi <= x_lo or y_hi <= y_lo:
            continue
        rw, rh = x_hi - x_lo, y_hi - y_lo
        size_px = float(np.max(np.ptp(outer[0], axis=0)))
        k = int(np.clip(np.ceil(size_px * S / 10 / 2), 1, 64))
        bmp = tag_bitmap(tag_id, k)
        n_bmp = bmp.shape[0]
        src = np.array([[-0.5, n_bmp - 0.5], [n_bmp - 0.5, n_bmp - 0.5], [n_bmp - 0.5, -0.5], [-0.5, -0.5]],
                       np.float32)
        # Original pixel u maps to supersampled S (u - x_lo + 0.5) - 0.5: INTER_AREA then averages S x S blocks.
        to_roi = np.array([[S, 0, S * (0.5 - x_lo) - 0.5], [0, S, S * (0.5 - y_lo) - 0.5], [0, 0, 1.0]])
        bg = cv2.resize(albedo[y_lo:y_hi, x_lo:x_hi], (rw * S, rh * S), interpolation=cv2.INTER_NEAREST)
        acc = np.zeros_like(bg)
        ones = np.ones_like(bmp)
        for quad in outer:
            hom = to_roi @ cv2.getPerspectiveTransform(src, quad.astype(np.float32))
            tex = cv2.warpPerspective(bmp, hom, (rw * S, rh * S), flags=cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
            mask = cv2.warpPerspective(ones, hom, (rw * S, rh * S), flags=cv2.INTER_LINEAR,
                                       borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
            acc += bg * (1.0 - mask) + (0.08 + 0.82 * tex) * mask
        acc /= len(outer)
        albedo[y_lo:y_hi, x_lo:x_hi] = cv2.resize(acc, (rw, rh), interpolation=cv2.INTER_AREA)

    gain = scene.light_gain * (1.0 + scene.light_gradient * np.linspace(-1, 1, w_px, dtype=np.float32))[None, :]
    img = albedo * (255.0 * gain)
    if scene.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), scene.blur_sigma_px)
    if scene.noise_sigma > 0:
        # OpenCV's generator, seeded from rng (same seed, same frame), is about 5 times faster than NumPy's here.
        cv2.setRNGSeed(int(rng.integers(0, 2**31 - 1)))
        noise = np.empty_like(img)
        cv2.randn(noise, 0.0, float(scene.noise_sigma))
        img += noise
    img += 0.5
    np.clip(img, 0, 255, out=img)
    gray = img.astype(np.uint8)
    return MarkerFrame(cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR), np.degrees(incl), corners_out, tuple(sorted(visible)))


def scene_rig_dict(scene: MarkerScene, *, camera: bool = True, machine: str | None = "midsize-20t",
                   reference: bool = True) -> dict:
    """The rig file (as a plain dict, YAML-ready) that describes ``scene``'s tags and camera."""
    lay = scene.layout
    links = {name: {"tags": [int(t) for t in ids]} for name, ids in lay.link_ids().items()}
    rig: dict = {"family": "tag36h11", "tag_size_m": float(lay.tag_size_m), "links": links,
                 "forward": "right" if lay.face_y_m < 0 else "left"}
    if camera:
        c = scene.camera
        rig["camera"] = {"fx_px": float(c.fx), "fy_px": float(c.fy), "cx_px": float(c.cx), "cy_px": float(c.cy),
                         "width_px": int(c.width_px), "height_px": int(c.height_px)}
        if c.distorted:
            rig["camera"]["dist"] = [float(v) for v in c.dist]
    if machine is not None:
        rig["machine"] = machine
    if reference and lay.reference_id is not None:
        rig["reference"] = {"tag": int(lay.reference_id)}
    return rig


def project_tags(scene: MarkerScene, inclinations_deg) -> dict[int, np.ndarray]:
    """Exact image corners (4, 2) px, detector order, of every tag in front of the camera (no rendering)."""
    incl = np.radians(np.asarray(inclinations_deg, float).reshape(3))
    cfw = scene.camera_from_world
    out = {}
    for tag_id, (c, x) in _tag_centers(scene.geometry, scene.layout, incl).items():
        uv = scene.camera.project(cfw.apply(tag_corners_world(c, x, scene.layout.tag_size_m,
                                                              scene.layout.face_normal)))
        if np.all(np.isfinite(uv)):
            out[tag_id] = uv
    return out


def sweep_inclinations_deg(n: int, fps: float = 30.0, center_deg=(30.0, -60.0, -90.0),
                           amplitude_deg=(8.0, 10.0, 15.0), period_s=(4.0, 3.0, 5.0)):
    """A smooth digging-like motion: absolute inclinations (n, 3) deg and their rates (n, 3) deg/s."""
    t = np.arange(int(n))[:, None] / fps
    w = 2 * np.pi / np.asarray(period_s, float)
    amp = np.asarray(amplitude_deg, float)
    return np.asarray(center_deg, float) + amp * np.sin(w * t), amp * w * np.cos(w * t)
