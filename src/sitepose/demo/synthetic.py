"""Demo stage and contact sheet of the synthetic excavator imagery: random samples with their keypoints drawn."""

from __future__ import annotations

import io
import time
from pathlib import Path

import cv2
import numpy as np

from sitepose.io.results import write_bytes_atomic
from sitepose.synthetic.images import SynthOptions, generate_image
from sitepose.synthetic.render import SceneRenderer

__all__ = ["contact_sheet", "demo_section", "draw_annotations", "save_png"]

_BONE = (255, 0, 255)
_VISIBLE = (40, 230, 40)
_OCCLUDED = (255, 70, 40)


def draw_annotations(image: np.ndarray, annotations: list[dict], scale: int = 1) -> np.ndarray:
    """RGB image (upscaled by ``scale``) with bboxes, skeletons, visible (green dot) and occluded (red ring)
    keypoints drawn; keypoints outside the image are not drawn."""
    img = np.ascontiguousarray(image)
    if scale != 1:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    img = img.copy()

    def pt(x, y):  # OpenCV pixel convention through an upscale: centre of pixel i is at (i + 0.5) s - 0.5
        return round((x + 0.5) * scale - 0.5), round((y + 0.5) * scale - 0.5)

    for a in annotations:
        x, y, w, h = a["bbox"]
        cv2.rectangle(img, (int(x * scale), int(y * scale)), (int((x + w) * scale) - 1, int((y + h) * scale) - 1),
                      (255, 255, 255), 1)
        kp = np.asarray(a["keypoints"], float).reshape(-1, 3)
        for i, j in ((0, 1), (1, 2), (2, 3)):
            if kp[i, 2] > 0 and kp[j, 2] > 0:
                cv2.line(img, pt(*kp[i, :2]), pt(*kp[j, :2]), _BONE, 1, cv2.LINE_8)
        for u, v, s in kp:
            if s == 2:
                cv2.circle(img, pt(u, v), 3, _VISIBLE, -1, cv2.LINE_8)
            elif s == 1:
                cv2.circle(img, pt(u, v), 3, _OCCLUDED, 1, cv2.LINE_8)
    return img


def contact_sheet(tiles: list[np.ndarray], cols: int, tile_px: int = 224) -> np.ndarray:
    """Tiles resized to ``tile_px`` wide, in a grid of ``cols`` columns with 2 px gaps (RGB uint8)."""
    resized = [cv2.resize(t, (tile_px, round(t.shape[0] * tile_px / t.shape[1])), interpolation=cv2.INTER_AREA)
               for t in tiles]
    th = max(t.shape[0] for t in resized)
    rows = -(-len(resized) // cols)
    sheet = np.full((rows * (th + 2) + 2, cols * (tile_px + 2) + 2, 3), 255, np.uint8)
    for k, t in enumerate(resized):
        r, c = divmod(k, cols)
        sheet[2 + r * (th + 2):2 + r * (th + 2) + t.shape[0], 2 + c * (tile_px + 2):2 + c * (tile_px + 2) + tile_px] = t
    return sheet


def save_png(path: str | Path, image: np.ndarray, colours: int = 256,
             keep: tuple = (_BONE, _VISIBLE, _OCCLUDED, (255, 255, 255))) -> Path:
    """Save RGB uint8 as a palette PNG (small enough for a README), atomically; pixels of exactly the ``keep``
    colours (the drawn markers) get palette entries of their own, so quantising does not blur them."""
    from PIL import Image

    base = colours - len(keep)
    pal_img = Image.fromarray(image).quantize(base, method=Image.Quantize.MEDIANCUT)
    idx = np.array(pal_img)
    palette = pal_img.getpalette()[:3 * base]
    palette += [0] * (3 * base - len(palette))
    for j, c in enumerate(keep):
        idx[np.all(image == np.asarray(c, np.uint8), axis=-1)] = base + j
        palette += list(c)
    out = Image.fromarray(idx.astype(np.uint8), mode="P")
    out.putpalette(palette)
    buf = io.BytesIO()
    out.save(buf, format="PNG", optimize=True)
    return write_bytes_atomic(path, buf.getvalue())


def sample_tiles(n_site: int, n_lab: int, seed: int, size_px: int = 256) -> tuple[list[np.ndarray], dict]:
    """Render random site and lab samples with their annotations drawn; returns tiles and a few counts."""
    renderer = SceneRenderer(size_px, size_px)
    tiles, stats = [], {"images": 0, "instances": 0, "v2": 0, "v1": 0, "v0": 0, "max_reproj_px": 0.0}
    t0 = time.perf_counter()
    try:
        jobs = [(SynthOptions(machines=(1, 3), hard_prob=0.3, width_px=size_px, height_px=size_px), i)
                for i in range(n_site)]
        jobs += [(SynthOptions(style="lab", hard_prob=0.2, width_px=size_px, height_px=size_px), 1000 + i)
                 for i in range(n_lab)]
        for opts, i in jobs:
            image, _, anns, scene, _ = generate_image(i, seed, opts, renderer)
            tiles.append(draw_annotations(image, anns))
            stats["images"] += 1
            for a in anns:
                stats["instances"] += 1
                kp = np.asarray(a["keypoints"], float).reshape(4, 3)
                uv = scene.camera.project(np.asarray(a["keypoints_cam_m"]))
                seen = kp[:, 2] > 0
                if seen.any():
                    stats["max_reproj_px"] = max(stats["max_reproj_px"], float(np.abs(uv[seen] - kp[seen, :2]).max()))
                for v in (0, 1, 2):
                    stats[f"v{v}"] += int(np.sum(kp[:, 2] == v))
    finally:
        renderer.close()
    stats["seconds"] = time.perf_counter() - t0
    return tiles, stats


def hard_case_tiles(seed: int, size_px: int = 256) -> list[np.ndarray]:
    """One site image per hard case (that case alone, always on) plus one with three machines, labelled."""
    from sitepose.synthetic.images import HARD_CASES

    renderer = SceneRenderer(size_px, size_px)
    tiles = []
    try:
        cases = [((c,), (1, 1), c) for c in HARD_CASES] + [((), (3, 3), "3 machines")]
        for k, (hard, machines, label) in enumerate(cases):
            opts = SynthOptions(hard=hard, hard_prob=1.0, machines=machines, width_px=size_px, height_px=size_px)
            image, _, anns, _, _ = generate_image(k, seed, opts, renderer)
            tile = draw_annotations(image, anns)
            cv2.rectangle(tile, (0, 0), (8 * len(label) + 8, 18), (0, 0, 0), -1)
            cv2.putText(tile, label, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(tile)
    finally:
        renderer.close()
    return tiles


def demo_section(out_dir: Path, rng: np.random.Generator):
    """Demo stage: a contact sheet of random site and lab samples and the dataset's truth checks."""
    from sitepose.io.report import Section, metrics_table

    seed = int(rng.integers(0, 2**31))
    tiles, st = sample_tiles(12, 4, seed)
    path = save_png(Path(out_dir) / "synth_contact_sheet.png", contact_sheet(tiles, 4, 256), colours=128)
    hard_path = save_png(Path(out_dir) / "synth_hard_cases.png", contact_sheet(hard_case_tiles(seed), 4, 256),
                         colours=200)
    n_kp = st["v0"] + st["v1"] + st["v2"]
    metrics = {
        "images": st["images"],
        "instances": st["instances"],
        "images_per_s_one_process": round(st["images"] / st["seconds"], 2),
        "visible_frac": round(st["v2"] / max(n_kp, 1), 3),
        "occluded_frac": round(st["v1"] / max(n_kp, 1), 3),
        "outside_frac": round(st["v0"] / max(n_kp, 1), 3),
        "max_reprojection_px": st["max_reproj_px"],
    }
    body = (
        "<p>Random samples of <code>sitepose synth images</code> (12 site images with 1-3 machines, 4 lab images of "
        "the KUKA arm with bucket at 10 m; hard cases on with probability 0.3). Green dots: visible keypoints; red "
        "rings: occluded (depth test); magenta: skeleton; white: visible-mask box. The stored 3D keypoints "
        "reproject onto the stored 2D ones (the largest difference is in the table).</p>"
        f'<img src="{path.name}" alt="synthetic contact sheet">'
        "<p>One image per hard case (that case alone, always on), and one with three machines:</p>"
        f'<img src="{hard_path.name}" alt="hard cases">'
        + metrics_table(metrics, {
            "images": "images rendered", "instances": "machines in them",
            "images_per_s_one_process": "images per second, one process",
            "visible_frac": "keypoints visible (share)", "occluded_frac": "keypoints occluded (share)",
            "outside_frac": "keypoints outside the image (share)",
            "max_reprojection_px": "3D keypoints reprojected against the stored 2D: largest difference (px)"})
    )
    return Section("Synthetic excavator imagery", body, metrics, ok=st["max_reproj_px"] < 1e-6)
