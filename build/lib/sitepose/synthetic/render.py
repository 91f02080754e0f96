"""Render parts with pyrender (headless EGL): colour, metric depth and instance masks; image effects; visibility.

Pixel convention: OpenCV's (pixel centres on integers). pyrender's ``IntrinsicsCamera`` puts the principal point in
window coordinates whose pixel centres sit at +0.5, so ``cx_gl = cx + 0.5`` and ``cy_gl = cy + 0.5``; the test
``test_synth_images_render`` checks a rendered sphere lands on ``PinholeCamera.project``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

from sitepose.core.camera import PinholeCamera
from sitepose.errors import InputError, SiteposeError
from sitepose.synthetic.excavator_scene import Part, mesh_for_key

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

__all__ = ["Effects", "Lighting", "RenderResult", "SceneRenderer", "apply_effects", "background_photos",
           "keypoint_visibility", "randomise_appearance",
           "sky_image"]

# OpenCV camera (x right, y down, z forward) to OpenGL camera (x right, y up, z backward).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])
_SMOOTH = ("sphere", "hemi")  # shaded smooth; everything else flat
_SEG_STEP = 40  # instance id k is drawn as red = 40 k in the segmentation pass


@dataclass(frozen=True)
class Lighting:
    """Sun direction (world, unit, pointing from the sun to the scene), its colour and strength, sky and ambient."""

    sun_direction: tuple[float, float, float] = (-0.4, -0.3, -0.87)
    sun_color: tuple[float, float, float] = (1.0, 0.97, 0.9)
    sun_intensity: float = 3.0
    fill_intensity: float = 0.8
    ambient: tuple[float, float, float] = (0.25, 0.25, 0.27)
    sky_zenith: tuple[float, float, float] = (0.35, 0.55, 0.85)
    sky_horizon: tuple[float, float, float] = (0.75, 0.82, 0.9)
    shadows: bool = False

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["sun_elevation_deg"] = float(np.degrees(np.arcsin(-np.asarray(self.sun_direction)[2])))
        return d


@dataclass(frozen=True)
class Effects:
    """Image degradations, applied in this order: haze, motion blur, noise, JPEG round trip. 0 turns one off."""

    haze_per_m: float = 0.0
    haze_color: tuple[float, float, float] = (0.8, 0.78, 0.72)
    blur_px: float = 0.0
    blur_angle_deg: float = 0.0
    noise_sigma: float = 0.0
    jpeg_quality: int = 0
    seed: int = 0

    def to_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "seed"}


@dataclass(frozen=True)
class RenderResult:
    """Colour (H, W, 3) uint8 RGB, depth (H, W) float m along the optical axis (inf where nothing) and instance
    ids (H, W) int (0 background, k machine k)."""

    color: np.ndarray
    depth_m: np.ndarray
    instance: np.ndarray = field(repr=False)


@lru_cache(maxsize=256)
def _triangle_arrays(key: str) -> tuple[np.ndarray, np.ndarray]:
    """Unindexed corner positions and normals (3F, 3) of a mesh: face normals (flat) or vertex normals (smooth)."""
    mesh = mesh_for_key(key)
    pos = mesh.vertices[mesh.faces].reshape(-1, 3)
    if key in _SMOOTH:
        nrm = mesh.vertex_normals[mesh.faces].reshape(-1, 3)
    else:
        nrm = np.repeat(mesh.face_normals, 3, axis=0)
    return pos, nrm


def _merge(parts: list[Part]) -> tuple[np.ndarray, np.ndarray]:
    """World positions and unit normals (N, 3) float32 of all corners of ``parts`` (normals by the inverse
    transpose, so scaled boxes shade right)."""
    pos_all, nrm_all = [], []
    for part in parts:
        m = np.asarray(part.world_from_mesh, dtype=float)
        pos, nrm = _triangle_arrays(part.mesh_key)
        pos_all.append(pos @ m[:3, :3].T + m[:3, 3])
        n = nrm @ np.linalg.inv(m[:3, :3])
        nrm_all.append(n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12))
    return np.concatenate(pos_all).astype(np.float32), np.concatenate(nrm_all).astype(np.float32)


class SceneRenderer:
    """A pyrender off-screen renderer; one per process.

    Parts are merged into one mesh per (colour, machine) before drawing: pyrender's cost is per node (uniforms
    set from Python), so a few merged meshes draw several times faster than fifty small ones.
    """

    def __init__(self, width_px: int, height_px: int) -> None:
        import pyrender

        self._pr = pyrender
        self._size = (int(width_px), int(height_px))
        try:
            self._renderer = pyrender.OffscreenRenderer(*self._size)
        except Exception as exc:  # no EGL/OSMesa library or no device: say so in one line
            raise SiteposeError(
                f"renderer: cannot open a headless OpenGL context (PYOPENGL_PLATFORM="
                f"{os.environ.get('PYOPENGL_PLATFORM')}; needs libegl1 and libgl1): {type(exc).__name__}: {exc}"
            ) from None
        self._materials: dict[tuple, object] = {}

    def _material(self, color) -> object:
        ck = tuple(round(float(c), 4) for c in color)
        mat = self._materials.get(ck)
        if mat is None:
            if len(self._materials) > 1024:  # tinted colours vary per image: keep the cache bounded
                self._materials.clear()
            mat = self._pr.MetallicRoughnessMaterial(baseColorFactor=(*ck, 1.0), metallicFactor=0.0,
                                                     roughnessFactor=0.85)
            self._materials[ck] = mat
        return mat

    def close(self) -> None:
        self._renderer.delete()

    def render(self, parts: list[Part], camera: PinholeCamera, world_from_camera: np.ndarray,
               lighting: Lighting, *, segmentation: bool = True) -> RenderResult:
        """Render ``parts`` seen by ``camera`` placed at ``world_from_camera`` (4x4, OpenCV axes)."""
        pr = self._pr
        w, h = int(camera.width_px), int(camera.height_px)
        if (w, h) != self._size:
            self._renderer.delete()
            self._renderer = pr.OffscreenRenderer(w, h)
            self._size = (w, h)
        if camera.distorted:
            raise InputError("camera: the renderer draws pinhole images; distortion must be empty")
        groups: dict[tuple, list[Part]] = {}
        for part in parts:
            groups.setdefault((tuple(part.color), max(part.instance, 0)), []).append(part)
        scene = pr.Scene(bg_color=(0.0, 0.0, 0.0, 1.0), ambient_light=np.asarray(lighting.ambient))
        nodes = []
        for (color, inst), members in groups.items():
            pos, nrm = _merge(members)
            # pyrender orders draws by node distance to the camera, ties by set order (memory addresses): a node
            # at its own centroid makes the order, and so the result where surfaces touch, reproducible.
            centre = pos.astype(np.float64).mean(0)
            prim = pr.Primitive(positions=(pos - centre).astype(np.float32), normals=nrm,
                                material=self._material(color))
            node = pr.Node(mesh=pr.Mesh([prim]), translation=centre)
            scene.add_node(node)
            nodes.append((node, inst))
        cam = pr.IntrinsicsCamera(camera.fx, camera.fy, camera.cx + 0.5, camera.cy + 0.5, znear=0.05, zfar=2000.0)
        scene.add(cam, pose=np.asarray(world_from_camera) @ _CV_TO_GL)
        sun = -np.asarray(lighting.sun_direction, float)
        scene.add(pr.DirectionalLight(color=np.asarray(lighting.sun_color), intensity=lighting.sun_intensity),
                  pose=_light_pose(sun))
        scene.add(pr.DirectionalLight(color=np.asarray(lighting.sky_zenith), intensity=lighting.fill_intensity),
                  pose=_light_pose(np.array([0.2, 0.3, 1.0])))
        flags = pr.RenderFlags.SHADOWS_DIRECTIONAL if lighting.shadows else pr.RenderFlags.NONE
        color, depth = self._renderer.render(scene, flags=flags)
        depth_m = np.where(depth > 0, depth.astype(np.float64), np.inf)
        if segmentation:
            # Second pass with the machines alone (pyrender's SEG pass skips nodes not in the map); a machine
            # pixel counts where its depth is the full scene's depth, i.e. nothing else was in front of it.
            seg_map = {node: (min(255, _SEG_STEP * inst), 0, 0) for node, inst in nodes if inst > 0}
            seg, seg_depth = self._renderer.render(scene, flags=pr.RenderFlags.SEG, seg_node_map=seg_map)
            instance = np.rint(seg[..., 0].astype(np.float64) / _SEG_STEP).astype(np.int32)
            # (the two passes resolve their 4x multisampled depth differently by up to a few cm on silhouettes)
            front = (seg_depth > 0) & (seg_depth <= depth_m * 1.005 + 0.03)
            instance[~front] = 0
        else:
            instance = np.zeros((h, w), np.int32)
        return RenderResult(np.ascontiguousarray(color[..., :3]), depth_m, instance)


def _light_pose(towards_light: np.ndarray) -> np.ndarray:
    """Pose of a pyrender directional light shining along -z of the pose, from ``towards_light``."""
    z = towards_light / np.linalg.norm(towards_light)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.95 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    return m


def sky_image(camera: PinholeCamera, world_from_camera: np.ndarray, lighting: Lighting) -> np.ndarray:
    """Sky colour (H, W, 3) float 0-1 by ray elevation: horizon colour at 0 deg to zenith colour at 60 deg up."""
    h, w = int(camera.height_px), int(camera.width_px)
    # The gradient is smooth: evaluate it on a coarse grid of pixel positions and resize.
    gw, gh = min(w, 33), min(h, 33)
    u, v = np.meshgrid(np.linspace(0, w - 1, gw), np.linspace(0, h - 1, gh))
    rays_cam = camera.unproject(np.stack([u, v], -1))
    rays = rays_cam @ np.asarray(world_from_camera)[:3, :3].T
    elev = np.arcsin(np.clip(rays[..., 2] / np.linalg.norm(rays, axis=-1), -1, 1))
    t = np.clip(elev / np.radians(60.0), 0.0, 1.0)[..., None] ** 0.7
    sky = ((1 - t) * np.asarray(lighting.sky_horizon) + t * np.asarray(lighting.sky_zenith)).astype(np.float32)
    return cv2.resize(sky, (w, h), interpolation=cv2.INTER_LINEAR)


def apply_effects(color: np.ndarray, depth_m: np.ndarray, sky: np.ndarray | None, effects: Effects) -> np.ndarray:
    """Sky, haze, motion blur, sensor noise and JPEG artefacts on a rendered RGB uint8 image; returns uint8."""
    img = color.astype(np.float32) / 255.0
    background = ~np.isfinite(depth_m)
    if sky is not None:
        img[background] = sky[background]
    if effects.haze_per_m > 0:
        d = np.where(background, 1e4, depth_m)
        t = np.exp(-effects.haze_per_m * d)[..., None].astype(np.float32)  # Koschmieder's law
        img = img * t + np.asarray(effects.haze_color, np.float32) * (1 - t)
    if effects.blur_px >= 1.5:
        n = round(effects.blur_px) | 1
        kernel = np.zeros((n, n), np.float32)
        kernel[n // 2, :] = 1.0
        rot = cv2.getRotationMatrix2D(((n - 1) / 2, (n - 1) / 2), effects.blur_angle_deg, 1.0)
        kernel = cv2.warpAffine(kernel, rot, (n, n))
        kernel /= max(kernel.sum(), 1e-6)
        img = cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REFLECT)
    if effects.noise_sigma > 0:
        rng = np.random.default_rng(effects.seed)
        img = img + rng.normal(0.0, effects.noise_sigma / 255.0, img.shape).astype(np.float32)
    out = np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if effects.jpeg_quality > 0:
        _, buf = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(effects.jpeg_quality)])
        out = np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])
    return out


def keypoint_visibility(keypoints_px, z_cam_m, depth_m: np.ndarray, tolerance_m) -> np.ndarray:
    """COCO visibility (N,) of points: 0 outside the image or behind the camera, 2 visible, 1 occluded.

    A point inside the image is visible when the depth buffer at its pixel is no nearer than the point's own depth
    minus ``tolerance_m`` (the machine's own surface around a pin): nothing else lies in front of it.

    Parameters
    ----------
    keypoints_px : (N, 2) pixel positions, OpenCV convention.
    z_cam_m : (N,) depth of each point along the optical axis, m.
    depth_m : (H, W) depth buffer along the optical axis, m (inf where nothing was drawn).
    tolerance_m : scalar or (N,) m.
    """
    uv = np.asarray(keypoints_px, dtype=float).reshape(-1, 2)
    z = np.asarray(z_cam_m, dtype=float).reshape(-1)
    tol = np.broadcast_to(np.asarray(tolerance_m, dtype=float), z.shape)
    h, w = depth_m.shape
    vis = np.zeros(len(z), np.int32)
    col = np.rint(uv[:, 0])
    row = np.rint(uv[:, 1])
    inside = np.isfinite(uv).all(1) & (z > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    idx = np.flatnonzero(inside)
    buf = depth_m[row[idx].astype(int), col[idx].astype(int)]
    vis[idx] = np.where(buf >= z[idx] - tol[idx], 2, 1)
    return vis


def background_photos() -> list:
    """Real photographs that ship inside installed packages, for randomised backgrounds: scikit-learn's
    ``china.jpg`` and ``flower.jpg`` (CC BY 2.0, danielbuechele and vultilion on Flickr, per scikit-learn's
    ``datasets/images/README.txt``) and Matplotlib's ``grace_hopper.jpg`` (US Navy photograph, public domain).
    Those found are returned (paths); nothing is downloaded."""
    from pathlib import Path

    paths = []
    try:
        import sklearn.datasets

        root = Path(sklearn.datasets.__file__).parent / "images"
        paths += [root / "china.jpg", root / "flower.jpg"]
    except ImportError:
        pass
    try:
        import matplotlib

        paths.append(Path(matplotlib.get_data_path()) / "sample_data" / "grace_hopper.jpg")
    except ImportError:
        pass
    return [p for p in paths if p.is_file()]


_PHOTOS: dict = {}


def _photo(path) -> np.ndarray:
    if str(path) not in _PHOTOS:
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(f"{path}: cannot read background photograph")
        _PHOTOS[str(path)] = img[..., ::-1].astype(np.float32) / 255.0
    return _PHOTOS[str(path)]


def _photo_crop(photo: np.ndarray, w: int, h: int, rng) -> np.ndarray:
    ph, pw = photo.shape[:2]
    s = rng.uniform(0.4, 1.0)
    cw = max(int(min(pw, ph * w / h) * s), 8)
    ch = max(int(cw * h / w), 8)
    x0, y0 = int(rng.integers(0, max(pw - cw, 0) + 1)), int(rng.integers(0, max(ph - ch, 0) + 1))
    crop = photo[y0:y0 + ch, x0:x0 + cw]
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    return cv2.resize(np.ascontiguousarray(crop), (w, h), interpolation=cv2.INTER_AREA)


def randomise_appearance(rgb: np.ndarray, depth_m: np.ndarray, instance: np.ndarray, rng,
                         photos: list) -> tuple[np.ndarray, dict]:
    """Cheap domain randomisation of a finished render (RGB uint8), the geometry untouched: each machine's colour
    scaled (brightness and a per-channel tint) and given a smooth procedural texture, the sky replaced by a crop of
    a real photograph and the ground given another's grey-level detail, then global lighting (gain, gamma, white
    balance), Gaussian lens blur, sensor noise and JPEG artefacts. Returns the image and what was drawn (for the
    image record)."""
    h, w = rgb.shape[:2]
    img = rgb.astype(np.float32) / 255.0
    scale = max(w, h) / 256.0
    info: dict = {"machine_gains": {}}
    for k in np.unique(instance[instance > 0]):
        m = instance == k
        gains = (rng.uniform(0.7, 1.3) * rng.uniform(0.85, 1.15, 3)).astype(np.float32)
        img[m] *= gains
        info["machine_gains"][int(k)] = [round(float(g), 3) for g in gains]
    cells = (max(w // int(12 * scale + 1), 2), max(h // int(12 * scale + 1), 2))
    tex = cv2.resize(rng.normal(1.0, 0.12, (cells[1], cells[0])).astype(np.float32), (w, h),
                     interpolation=cv2.INTER_CUBIC)
    fg = instance > 0
    img[fg] *= tex[fg][:, None]
    sky = ~np.isfinite(depth_m)
    ground = np.isfinite(depth_m) & ~fg
    if photos:
        i = int(rng.integers(len(photos)))
        img[sky] = _photo_crop(_photo(photos[i]), w, h, rng)[sky]
        alpha = float(rng.uniform(0.1, 0.35))
        g = _photo_crop(_photo(photos[int(rng.integers(len(photos)))]), w, h, rng).mean(-1)
        g = g / max(float(g.mean()), 1e-3)                                # the photo's detail, not its colours
        img[ground] *= ((1 - alpha) + alpha * g[ground])[:, None]
        info.update(sky_photo=photos[i].name, ground_alpha=round(alpha, 3))
    gain, gamma = float(rng.uniform(0.65, 1.35)), float(rng.uniform(0.75, 1.35))
    wb = rng.uniform(0.88, 1.12, 3).astype(np.float32)
    img = np.clip(img * gain * wb, 0, 1) ** gamma
    blur = float(rng.uniform(0, 1.2) * scale)
    if blur > 0.3:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    noise = float(rng.uniform(0, 6))
    img = img + rng.normal(0, noise / 255.0, img.shape).astype(np.float32)
    out = np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)
    quality = int(rng.integers(35, 96)) if rng.random() < 0.7 else 0
    if quality:
        _, buf = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
        out = np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])
    info.update(gain=round(gain, 3), gamma=round(gamma, 3), white_balance=[round(float(v), 3) for v in wb],
                blur_sigma_px=round(blur, 3), noise_sigma=round(noise, 3), jpeg_quality=quality)
    return out, info
