"""A second, independent marker-scene generator for tests and benchmarks (not the one the tracker was tuned on).

It shares no code with ``sitepose.synthetic.marker_scene``: its own arm (its own link lengths, its own foot), its
own tag ids, size, spacing and mounting (tags off the link's centre line, each link's face at its own depth), its
own tag bitmaps (OpenCV's copy of the tag36h11 codes, ``cv2.aruco.DICT_APRILTAG_36h11``), its own rendering
(each tag warped by the exact homography at 4x and area-averaged down, lit per frame, blurred, noisy), a level
camera turned about the vertical by ``off_normal_deg``. The truth is the inclination of each link (first tag to
second) above the horizontal, in degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sitepose.core.camera import PinholeCamera

LINKS = ("boom", "stick", "bucket")
IDS = {"boom": (3, 7), "stick": (11, 12), "bucket": (20, 21)}
LENGTHS_M = (5.7, 2.9, 1.4)
FOOT_M = np.array([0.0, 0.0, 1.8])
# Tag centres along each link (m from the link's start), their offset across it in the arm plane (m) and the depth
# of the link's face towards the camera (m).
ALONG_M = {"boom": (2.6, 3.9), "stick": (0.55, 1.55), "bucket": (0.25, 0.8)}
ACROSS_M = {"boom": 0.25, "stick": -0.12, "bucket": 0.0}
FACE_M = {"boom": 0.45, "stick": 0.35, "bucket": 0.30}
RANGES_DEG = ((5.0, 55.0), (-110.0, -35.0), (-150.0, -50.0))
MID_DEG = (30.0, -70.0, -100.0)


def _bitmap(tag_id: int, cells_px: int = 16) -> np.ndarray:
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    tag = cv2.aruco.generateImageMarker(d, tag_id, 8 * cells_px, borderBits=1)
    # OpenCV's bit layout is the AprilTag library's turned by 180 deg (checked: corner 0 then lands bottom-left).
    return np.pad(np.rot90(tag, 2), cells_px, constant_values=255)  # one white cell of quiet zone


_BACKGROUNDS: dict = {}


def _background(w: int, h: int, seed: int) -> np.ndarray:
    key = (w, h, seed)
    if key not in _BACKGROUNDS:
        rng = np.random.default_rng(seed + 1000)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        gx, gy = rng.uniform(-40, 40, 2)
        base = 120 + gx * (xx / w - 0.5) + gy * (yy / h - 0.5)
        base += cv2.GaussianBlur(rng.normal(0, 25, (h, w)).astype(np.float32), (0, 0), 6)
        _BACKGROUNDS[key] = np.repeat(base[..., None], 3, axis=2) * np.array([0.95, 1.0, 1.05], np.float32)
    return _BACKGROUNDS[key]


@dataclass
class World:
    camera: PinholeCamera
    rot_cw: np.ndarray  # world to camera
    t_cw: np.ndarray
    tag_size_m: float
    seed: int

    def rig(self, camera: bool = True) -> dict:
        c = self.camera
        rig = {"family": "tag36h11", "tag_size_m": self.tag_size_m, "forward": "right",
               "links": {n: {"tags": list(IDS[n])} for n in LINKS}}
        if camera:
            rig["camera"] = {"fx_px": c.fx, "fy_px": c.fy, "cx_px": c.cx, "cy_px": c.cy,
                             "width_px": c.width_px, "height_px": c.height_px}
        return rig


def make_world(off_normal_deg: float = 0.0, distance_m: float = 6.0, width_px: int = 1280, height_px: int = 720,
               hfov_deg: float = 65.0, tag_size_m: float = 0.16, seed: int = 0) -> World:
    """A level camera ``distance_m`` from the arm's centre, turned ``off_normal_deg`` about the vertical."""
    centre = np.mean([c for c in tag_corners(MID_DEG, tag_size_m).values()], axis=(0, 1))
    th = np.radians(off_normal_deg)
    pos = centre + distance_m * np.array([np.sin(th), -np.cos(th), 0.0])
    z = centre - pos
    z /= np.linalg.norm(z)
    y = np.array([0.0, 0.0, -1.0])
    x = np.cross(y, z)
    rot = np.array([x, y, z])  # rows: the camera axes in world coordinates
    f = 0.5 * width_px / np.tan(np.radians(hfov_deg) / 2)
    cam = PinholeCamera(f, f, (width_px - 1) / 2 + 3.0, (height_px - 1) / 2 - 2.0, width_px, height_px)
    return World(cam, rot, -rot @ pos, tag_size_m, seed)


def tag_corners(incl_deg, tag_size_m: float) -> dict[int, np.ndarray]:
    """World corners (4, 3) of every tag, in the detector's order (bottom-left, bottom-right, top-right, top-left)."""
    a = np.radians(np.asarray(incl_deg, float))
    start, out, h = FOOT_M.copy(), {}, tag_size_m / 2
    for k, name in enumerate(LINKS):
        u = np.array([np.cos(a[k]), 0.0, np.sin(a[k])])
        across = np.array([-np.sin(a[k]), 0.0, np.cos(a[k])])  # u turned 90 deg up, in the arm plane
        x_t, y_t = u, -across  # the tag's x along the link, its y (image down when upright) across it
        for tag_id, s in zip(IDS[name], ALONG_M[name], strict=True):
            c = start + s * u + ACROSS_M[name] * across + np.array([0.0, -FACE_M[name], 0.0])
            out[tag_id] = np.array([c + dx * x_t + dy * y_t for dx, dy in ((-h, h), (h, h), (h, -h), (-h, -h))])
        start = start + LENGTHS_M[k] * u
    return out


def project(world: World, pts_w: np.ndarray) -> np.ndarray:
    p = pts_w @ world.rot_cw.T + world.t_cw
    c = world.camera
    return np.column_stack([c.fx * p[:, 0] / p[:, 2] + c.cx, c.fy * p[:, 1] / p[:, 2] + c.cy])


def corners_px(world: World, incl_deg) -> dict[int, np.ndarray]:
    return {t: project(world, c) for t, c in tag_corners(incl_deg, world.tag_size_m).items()}


def pose_ok(world: World, incl_deg, margin_px: float = 24.0) -> bool:
    """Every tag inside the image by ``margin_px`` and no two tags closer than two tag widths."""
    cs = corners_px(world, incl_deg)
    w, h = world.camera.width_px, world.camera.height_px
    for c in cs.values():
        if c[:, 0].min() < margin_px or c[:, 1].min() < margin_px or c[:, 0].max() > w - margin_px \
                or c[:, 1].max() > h - margin_px:
            return False
    centres = np.array([c.mean(0) for c in cs.values()])
    size = np.mean([np.linalg.norm(c[1] - c[0]) for c in cs.values()])
    d = np.linalg.norm(centres[:, None] - centres[None], axis=2) + np.eye(len(centres)) * 1e9
    return bool(d.min() > 2.0 * size)


def random_poses(world: World, n: int, rng) -> np.ndarray:
    """``n`` independent random poses (deg), each uniform in ``RANGES_DEG`` and fully in view."""
    rng = np.random.default_rng(rng)
    out = []
    while len(out) < n:
        a = np.array([rng.uniform(lo, hi) for lo, hi in RANGES_DEG])
        if pose_ok(world, a):
            out.append(a)
    return np.array(out)


def render(world: World, incl_deg, rng, hidden=()) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """One BGR frame (H, W, 3) uint8 and the exact corners (px) of the tags drawn (``hidden`` ids left out)."""
    rng = np.random.default_rng(rng)
    cam = world.camera
    w, h = cam.width_px, cam.height_px
    img = _background(w, h, world.seed) * np.float32(rng.uniform(0.85, 1.15))
    # The arm: each link a thick band through its tags, ochre.
    a = np.radians(np.asarray(incl_deg, float))
    start = FOOT_M.copy()
    for k in range(3):
        u = np.array([np.cos(a[k]), 0.0, np.sin(a[k])])
        end = start + LENGTHS_M[k] * u
        seg = project(world, np.array([start, end]) + np.array([0.0, -0.2, 0.0]))
        width = int(max(6, 0.5 * cam.fx / np.linalg.norm(world.t_cw)))
        cv2.line(img, tuple(int(v) for v in seg[0]), tuple(int(v) for v in seg[1]), (40, 150, 200), width)
        start = end
    cs = corners_px(world, incl_deg)
    black, white = rng.uniform(20, 55), rng.uniform(175, 235)
    ss = 4
    for tag_id, c in cs.items():
        if tag_id in hidden:
            continue
        bm = _bitmap(tag_id).astype(np.float32)
        n = bm.shape[0]
        cells = n / 10.0  # 10 cells: quiet zone, 8 of the tag, quiet zone
        e0, e1 = cells - 0.5, n - cells - 0.5  # the black square's edges, pixel centres on integers
        src = np.array([[e0, e1], [e1, e1], [e1, e0], [e0, e0]], np.float32)
        lo = np.floor(c.min(0) - 8).astype(int)
        hi = np.ceil(c.max(0) + 8).astype(int)
        lo, hi = np.maximum(lo, 0), np.minimum(hi, [w, h])
        # Pixel centres on integers: image x maps to (x - lo + 0.5) * ss - 0.5 in the 4x patch.
        dst = ((c - lo + 0.5) * ss - 0.5).astype(np.float32)
        H = cv2.getPerspectiveTransform(src, dst)
        size = ((hi - lo) * ss).astype(int)
        patch = cv2.warpPerspective(bm, H, tuple(size), flags=cv2.INTER_LINEAR, borderValue=-1.0)
        mask = cv2.warpPerspective(np.ones_like(bm), H, tuple(size), flags=cv2.INTER_LINEAR, borderValue=0.0)
        patch = cv2.resize(np.where(mask > 0, patch, 0.0), tuple(hi - lo), interpolation=cv2.INTER_AREA)
        mask = cv2.resize(mask, tuple(hi - lo), interpolation=cv2.INTER_AREA)
        lum = black + (white - black) * np.clip(patch / np.maximum(mask, 1e-6), 0, 255) / 255.0
        roi = img[lo[1]:hi[1], lo[0]:hi[0]]
        roi[:] = roi * (1 - mask[..., None]) + (lum * mask)[..., None]
    img = cv2.GaussianBlur(img, (0, 0), 0.55)
    img += rng.normal(0, 2.5, (h, w, 1)).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8), {t: c for t, c in cs.items() if t not in hidden}
