"""MoCap to COCO-style 3D annotations: a Vicon-style 48-marker CSV to the 18 joints, camera projection, loader.

Marker template (our choice; the study names a 48-marker Vicon template without listing it): the 39 markers of
Vicon Plug-in Gait full body (LFHD RFHD LBHD RBHD C7 T10 CLAV STRN RBAK, per side SHO UPA ELB FRM WRA WRB FIN ASI
PSI THI KNE TIB ANK HEE TOE) plus 9 medial/extra markers: LSHB RSHB (posterior shoulder), LELM RELM (medial
epicondyle), LKNM RKNM (medial femoral condyle), LMED RMED (medial malleolus), SACR (sacrum).

Joint definitions (the study's): head = centre of the four head markers; shoulder = midpoint of the anterior
(SHO) and posterior (SHB) shoulder markers; elbow, knee, ankle = midpoints of the lateral and medial markers; wrist =
midpoint of the two wrist-bar markers; hand = FIN; hip = Harrington et al. (2007) regression from the ASIS/PSIS
markers; thorax, pelvis, nose as in :mod:`sitepose.core.skeleton`.

The CSV holds one row per frame: ``frame`` then ``<MARKER>_x, <MARKER>_y, <MARKER>_z`` in mm, z up (Vicon's lab
frame). The COCO-style output follows the 3DMPPE / CP3D layout: ``images`` with ``cam_param`` {focal, princpt, R,
t}, ``annotations`` with ``keypoints_cam`` (mm, OpenCV camera frame), ``keypoints_img`` (px), ``keypoints_world``
(mm), ``joint_vis`` and ``bbox``.

References
----------
Harrington M.E. et al. (2007), Prediction of the hip joint centre in adults, children, and patients with cerebral
palsy based on magnetic resonance imaging, J. Biomech. 40(3):595-602. Moon G. et al. (2019), 3DMPPE (annotation
format). Kim W. et al. (2023), CP3D.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitepose.core.camera import PinholeCamera
from sitepose.core.skeleton import BONES, JOINTS
from sitepose.core.transforms import RigidTransform
from sitepose.errors import InputError

__all__ = ["MARKERS", "Coco3D", "joints_from_markers", "load_coco3d", "markers_from_joints", "read_marker_csv",
           "to_coco3d", "write_marker_csv"]

_SIDE = ("SHO", "SHB", "UPA", "ELB", "ELM", "FRM", "WRA", "WRB", "FIN", "ASI", "PSI", "THI", "KNE", "KNM", "TIB",
         "ANK", "MED", "HEE", "TOE")
MARKERS = ("LFHD", "RFHD", "LBHD", "RBHD", "C7", "T10", "CLAV", "STRN", "RBAK", "SACR") + tuple(
    s + m for s in "LR" for m in _SIDE)
assert len(MARKERS) == 48
_M = {n: i for i, n in enumerate(MARKERS)}
_J = {n: i for i, n in enumerate(JOINTS)}


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _pelvis_frame(m):
    lasi, rasi, lpsi, rpsi = (m[..., _M[k], :] for k in ("LASI", "RASI", "LPSI", "RPSI"))
    origin = 0.5 * (lasi + rasi)
    y = _unit(lasi - rasi)                          # left
    back = 0.5 * (lpsi + rpsi)
    x = origin - back
    x = _unit(x - np.einsum("...i,...i->...", x, y)[..., None] * y)  # anterior
    z = np.cross(x, y)                               # superior
    pw = np.linalg.norm(lasi - rasi, axis=-1)
    pd = np.einsum("...i,...i->...", origin - back, x)
    return origin, x, y, z, pw, pd


def _harrington(pw, pd):
    """Harrington (2007) hip centre in the pelvis frame (m): posterior, lateral, inferior offsets."""
    return -(0.24 * pd + 0.0099), 0.33 * pw + 0.0073, -(0.30 * pw + 0.0109)


def joints_from_markers(markers_m) -> np.ndarray:
    """The 18 joints (..., 18, 3) from 48 markers (..., 48, 3) in :data:`MARKERS` order (same units and frame)."""
    m = np.asarray(markers_m, dtype=float)
    if m.ndim < 2 or m.shape[-2:] != (48, 3):
        raise InputError(f"markers: expected shape (..., 48, 3), got {m.shape}")
    mid = lambda a, b: 0.5 * (m[..., _M[a], :] + m[..., _M[b], :])  # noqa: E731
    out = np.full(m.shape[:-2] + (18, 3), np.nan)
    out[..., _J["head"], :] = m[..., [_M[k] for k in ("LFHD", "RFHD", "LBHD", "RBHD")], :].mean(-2)
    origin, x, y, z, pw, pd = _pelvis_frame(m)
    ax, ay, az = _harrington(pw, pd)
    for s, p, sign in (("L", "l_", 1.0), ("R", "r_", -1.0)):
        out[..., _J[p + "shoulder"], :] = mid(s + "SHO", s + "SHB")
        out[..., _J[p + "elbow"], :] = mid(s + "ELB", s + "ELM")
        out[..., _J[p + "wrist"], :] = mid(s + "WRA", s + "WRB")
        out[..., _J[p + "hand"], :] = m[..., _M[s + "FIN"], :]
        out[..., _J[p + "knee"], :] = mid(s + "KNE", s + "KNM")
        out[..., _J[p + "ankle"], :] = mid(s + "ANK", s + "MED")
        out[..., _J[p + "hip"], :] = origin + ax[..., None] * x + (sign * ay)[..., None] * y + az[..., None] * z
    out[..., _J["thorax"], :] = 0.5 * (out[..., _J["l_shoulder"], :] + out[..., _J["r_shoulder"], :])
    out[..., _J["pelvis"], :] = 0.5 * (out[..., _J["l_hip"], :] + out[..., _J["r_hip"], :])
    out[..., _J["nose"], :] = 0.5 * (out[..., _J["head"], :] + out[..., _J["thorax"], :])
    return out


def markers_from_joints(joints_m, rng=None, noise_m: float = 0.0, psis_depth_m: float = 0.16) -> np.ndarray:
    """A synthetic 48-marker set (..., 48, 3) whose conversion gives back ``joints_m`` exactly (without noise).

    Pair markers sit on either side of their joint along the limb's lateral axis; the pelvis markers are placed so
    that Harrington's regression returns the hips. Needs a z-up world frame.
    """
    rng = np.random.default_rng(rng)
    j = np.asarray(joints_m, dtype=float)
    if j.ndim < 2 or j.shape[-2:] != (18, 3):
        raise InputError(f"joints_m: expected shape (..., 18, 3), got {j.shape}")
    J = {n: j[..., i, :] for n, i in _J.items()}
    up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), J["pelvis"].shape)
    m = np.zeros(j.shape[:-2] + (48, 3))
    setm = lambda k, v: m.__setitem__((..., _M[k], slice(None)), v)  # noqa: E731
    lat = _unit(J["l_shoulder"] - J["r_shoulder"])
    trunk = _unit(J["thorax"] - J["pelvis"])
    fwd = _unit(np.cross(lat, trunk))
    head = J["head"]
    for k, (a, b) in {"LFHD": (1, 1), "RFHD": (1, -1), "LBHD": (-1, 1), "RBHD": (-1, -1)}.items():
        setm(k, head + 0.09 * a * fwd + 0.07 * b * lat)
    setm("C7", J["thorax"] - 0.08 * fwd + 0.05 * trunk)
    setm("T10", J["thorax"] - 0.10 * fwd - 0.20 * trunk)
    setm("CLAV", J["thorax"] + 0.06 * fwd)
    setm("STRN", J["thorax"] + 0.09 * fwd - 0.15 * trunk)
    setm("RBAK", J["thorax"] - 0.10 * fwd - 0.10 * trunk - 0.08 * lat)
    setm("SACR", J["pelvis"] - 0.12 * fwd)
    # pelvis: solve Harrington for the ASIS midpoint given the hips
    hl, hr = J["l_hip"], J["r_hip"]
    y = _unit(hl - hr)
    x = _unit(np.cross(y, up))
    z = np.cross(x, y)
    half = 0.5 * np.linalg.norm(hl - hr, axis=-1)
    pw = (half - 0.0073) / 0.33
    pd = np.full_like(pw, psis_depth_m)
    ax, _, az = _harrington(pw, pd)
    origin = J["pelvis"] - ax[..., None] * x - az[..., None] * z
    setm("LASI", origin + 0.5 * pw[..., None] * y)
    setm("RASI", origin - 0.5 * pw[..., None] * y)
    setm("LPSI", origin - pd[..., None] * x + 0.04 * y)
    setm("RPSI", origin - pd[..., None] * x - 0.04 * y)
    for s, p, sign in (("L", "l_", 1.0), ("R", "r_", -1.0)):
        out = sign * lat
        setm(s + "SHO", J[p + "shoulder"] + 0.05 * fwd)
        setm(s + "SHB", J[p + "shoulder"] - 0.05 * fwd)
        setm(s + "UPA", 0.5 * (J[p + "shoulder"] + J[p + "elbow"]) + 0.05 * out)
        setm(s + "ELB", J[p + "elbow"] + 0.035 * out)
        setm(s + "ELM", J[p + "elbow"] - 0.035 * out)
        setm(s + "FRM", 0.5 * (J[p + "elbow"] + J[p + "wrist"]) + 0.04 * out)
        setm(s + "WRA", J[p + "wrist"] + 0.03 * fwd)
        setm(s + "WRB", J[p + "wrist"] - 0.03 * fwd)
        setm(s + "FIN", J[p + "hand"])
        setm(s + "THI", 0.5 * (J[p + "hip"] + J[p + "knee"]) + 0.07 * out)
        setm(s + "KNE", J[p + "knee"] + 0.05 * out)
        setm(s + "KNM", J[p + "knee"] - 0.05 * out)
        setm(s + "TIB", 0.5 * (J[p + "knee"] + J[p + "ankle"]) + 0.05 * out)
        setm(s + "ANK", J[p + "ankle"] + 0.035 * out)
        setm(s + "MED", J[p + "ankle"] - 0.035 * out)
        setm(s + "HEE", J[p + "ankle"] - 0.06 * fwd - 0.05 * up)
        setm(s + "TOE", J[p + "ankle"] + 0.14 * fwd - 0.06 * up)
    if noise_m:
        m = m + rng.normal(0.0, noise_m, m.shape)
    return m


def write_marker_csv(path: str | Path, markers_m) -> Path:
    """Write markers (N, 48, 3) m as a Vicon-style CSV in mm (one row per frame)."""
    from sitepose.io.results import write_text_atomic

    m = np.asarray(markers_m, float) * 1000.0
    head = ["frame"] + [f"{k}_{a}" for k in MARKERS for a in "xyz"]
    lines = [",".join(head)] + [",".join([str(i)] + [f"{v:.3f}" for v in row.ravel()]) for i, row in enumerate(m)]
    return write_text_atomic(path, "\n".join(lines) + "\n")


def read_marker_csv(path: str | Path) -> np.ndarray:
    """Markers (N, 48, 3) in metres from a Vicon-style CSV (mm); an InputError names a missing marker or bad row."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except UnicodeDecodeError:
        raise InputError(f"{path}: (top level): not a text file (not UTF-8)") from None
    except csv.Error as exc:
        raise InputError(f"{path}: (top level): not a CSV file ({exc})") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the marker CSV: {exc.strerror or exc}") from None
    if len(rows) < 2:
        raise InputError(f"{path}: needs a header and at least one frame")
    head = [h.strip() for h in rows[0]]
    pos = {h: i for i, h in enumerate(head)}
    missing = [k for k in MARKERS if f"{k}_x" not in pos]
    if missing:
        raise InputError(f"{path}: missing markers {missing[:6]}{'...' if len(missing) > 6 else ''} of the 48-marker "
                         "template")
    cols = [pos[f"{k}_{a}"] for k in MARKERS for a in "xyz"]
    out = np.empty((len(rows) - 1, 48 * 3))
    for r, row in enumerate(rows[1:]):
        try:
            out[r] = [float(row[c]) if row[c].strip() else np.nan for c in cols]
        except (ValueError, IndexError):
            raise InputError(f"{path}: row {r + 2} is not a full row of numbers") from None
    return out.reshape(-1, 48, 3) / 1000.0


def to_coco3d(joints_world_m, camera: PinholeCamera, world_from_camera: RigidTransform,
              file_names=None) -> dict:
    """COCO-style (3DMPPE/CP3D) annotations of (N, 18, 3) world joints seen by one camera."""
    j = np.asarray(joints_world_m, float)
    cam = world_from_camera.inverse().apply(j)
    uv = camera.project(cam)
    r, t = world_from_camera.inverse().rotation, world_from_camera.inverse().translation_m
    images, anns = [], []
    for i in range(len(j)):
        name = file_names[i] if file_names is not None else f"{i:06d}.jpg"
        images.append({"id": i, "file_name": name, "width": camera.width_px, "height": camera.height_px,
                       "cam_param": {"focal": [camera.fx, camera.fy], "princpt": [camera.cx, camera.cy],
                                     "R": r.tolist(), "t": (t * 1000.0).tolist()}})
        vis = np.isfinite(uv[i]).all(-1) & (cam[i, :, 2] > 0)
        good = uv[i][vis]
        bbox = ([float(good[:, 0].min()), float(good[:, 1].min()), float(np.ptp(good[:, 0])),
                 float(np.ptp(good[:, 1]))] if len(good) else [0.0, 0.0, 0.0, 0.0])
        anns.append({"id": i, "image_id": i, "category_id": 1, "keypoints_cam": (cam[i] * 1000.0).round(3).tolist(),
                     "keypoints_img": np.where(np.isfinite(uv[i]), uv[i], -1).round(3).tolist(),
                     "keypoints_world": (j[i] * 1000.0).round(3).tolist(), "joint_vis": vis.astype(int).tolist(),
                     "bbox": bbox})
    return {"images": images, "annotations": anns,
            "categories": [{"id": 1, "name": "person", "keypoints": list(JOINTS),
                            "skeleton": [list(b) for b in BONES]}]}


@dataclass(frozen=True)
class Coco3D:
    """Loaded COCO-style 3D annotations: joints in the camera frame (N, 18, 3) m, 2D (N, 18, 2) px, K (N, 3, 3)."""

    keypoints_cam_m: np.ndarray
    keypoints_img_px: np.ndarray
    K: np.ndarray
    image_size_px: np.ndarray
    file_names: tuple


def load_coco3d(path: str | Path) -> Coco3D:
    """Read COCO-style 3D annotations (``keypoints_cam`` in mm, ``cam_param`` focal/princpt per image)."""
    from sitepose.io.config import load_json_file

    path = Path(path)
    doc = load_json_file(path, "COCO 3D annotation")
    try:
        images = {im["id"]: im for im in doc["images"]}
        anns = doc["annotations"]
        if not isinstance(anns, list):
            raise TypeError("'annotations' is not a list")
    except (KeyError, TypeError) as exc:
        raise InputError(f"{path}: (top level): not a COCO-style 3D annotation file ({exc})") from None
    cam, img, ks, size, names = [], [], [], [], []
    for n, a in enumerate(anns):
        where = f"{path}: annotations[{n}]"
        try:
            kc = np.asarray(a.get("keypoints_cam"), dtype=float)
            if kc.shape != (18, 3):
                raise InputError(f"{where}: keypoints_cam: must be 18 x 3 (mm), got {kc.shape}")
            im = images.get(a["image_id"])
            if not isinstance(im, dict) or "cam_param" not in im:
                raise InputError(f"{where}: image_id: image {a.get('image_id')} has no cam_param")
            (fx, fy), (cx, cy) = im["cam_param"]["focal"], im["cam_param"]["princpt"]
            kimg = np.asarray(a.get("keypoints_img", np.full((18, 2), -1.0)), dtype=float)
            if kimg.shape != (18, 2):
                raise InputError(f"{where}: keypoints_img: must be 18 x 2 (px), got {kimg.shape}")
            k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=float)
            wh = np.array([im.get("width", 0), im.get("height", 0)], dtype=float)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise InputError(f"{where}: not a valid 3D annotation ({type(exc).__name__}: {exc})") from None
        if not (np.isfinite(kc).all() and np.isfinite(k).all()):
            raise InputError(f"{where}: keypoints_cam/cam_param: NaN or infinite value")
        cam.append(kc / 1000.0)
        img.append(kimg)
        ks.append(k)
        size.append(wh)
        names.append(str(im.get("file_name", "")))
    return Coco3D(np.array(cam).reshape(-1, 18, 3), np.array(img).reshape(-1, 18, 2),
                  np.array(ks, float).reshape(-1, 3, 3), np.array(size).reshape(-1, 2), tuple(names))
