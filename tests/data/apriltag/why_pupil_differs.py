"""Why libapriltag 3.1.0 (pupil-apriltags) misses two official reference corners by 0.106 and 0.139 px.

Run: ``.venv/bin/python tests/data/apriltag/why_pupil_differs.py`` (a diagnostic, not a test; a few seconds).

It runs 3.1.0's own quad stage step by step through ctypes (``threshold``, ``connected_components``,
``gradient_clusters``, ``fit_quad``, all exported by that build) on the images decoded by its own ``pjpeg``, and
fits every boundary cluster twice with 3.1.0's ``fit_quad``: as the library does (``fit_quad`` sorts the points by
angle and then drops only *adjacent* repeats of a point), and with every repeated point removed beforehand (what
libapriltag 3.4 does: "Stop adding duplicate points to the clusters", AprilRobotics/apriltag PR #308). With the
second, 3.1.0's quads reproduce all 47 reference tags to the references' 4 printed decimals; with the first, two
corners move. The struct layouts below are 3.1.0's (``struct pt``, ``struct quad``, ``zarray_t``).
"""

from __future__ import annotations

import ctypes
import re
from pathlib import Path

import numpy as np

from sitepose.markers.detect import _library_path

HERE = Path(__file__).parent
NUM = re.compile(r"-?\d+\.\d+")


class Image(ctypes.Structure):
    _fields_ = [("width", ctypes.c_int32), ("height", ctypes.c_int32), ("stride", ctypes.c_int32),
                ("buf", ctypes.POINTER(ctypes.c_uint8))]


class ZArray(ctypes.Structure):
    _fields_ = [("el_sz", ctypes.c_size_t), ("size", ctypes.c_int), ("alloc", ctypes.c_int),
                ("data", ctypes.c_void_p)]


class Quad(ctypes.Structure):
    _fields_ = [("p", (ctypes.c_float * 2) * 4), ("reversed_border", ctypes.c_bool), ("H", ctypes.c_void_p),
                ("Hinv", ctypes.c_void_p)]


PT_BYTES = 12  # struct pt {uint16_t x, y; int16_t gx, gy; float slope;}


def load():
    lib = ctypes.CDLL(str(_library_path("pupil")))
    img_p, vp = ctypes.POINTER(Image), ctypes.c_void_p
    for name, res, args in (
            ("apriltag_detector_create", vp, []), ("tag36h11_create", vp, []),
            ("apriltag_detector_add_family_bits", None, [vp, vp, ctypes.c_int]),
            ("apriltag_detector_detect", vp, [vp, img_p]), ("image_u8_create", img_p, [ctypes.c_int, ctypes.c_int]),
            ("threshold", img_p, [vp, img_p]),
            ("connected_components", vp, [vp, img_p, ctypes.c_int, ctypes.c_int, ctypes.c_int]),
            ("gradient_clusters", ctypes.POINTER(ZArray), [vp, img_p, ctypes.c_int, ctypes.c_int, ctypes.c_int, vp]),
            ("fit_quad", ctypes.c_int, [vp, img_p, ctypes.POINTER(ZArray), ctypes.POINTER(Quad), ctypes.c_int,
                                        ctypes.c_bool, ctypes.c_bool]),
            ("pjpeg_create_from_file", vp, [ctypes.c_char_p, ctypes.c_uint32, ctypes.POINTER(ctypes.c_int)]),
            ("pjpeg_to_u8_baseline", img_p, [vp])):
        getattr(lib, name).restype = res
        getattr(lib, name).argtypes = args
    td = lib.apriltag_detector_create()
    lib.apriltag_detector_add_family_bits(td, lib.tag36h11_create(), 2)
    ctypes.c_float.from_address(td + 4).value = 1.0  # quad_decimate (3.1.0: int nthreads; float quad_decimate)
    ctypes.c_int.from_address(td + 12).value = 0  # refine_edges
    lib.apriltag_detector_detect(td, lib.image_u8_create(64, 64))  # creates the worker pool
    return lib, td


def quads(lib, td, path: Path, dedupe: bool) -> list[np.ndarray]:
    err = ctypes.c_int(0)
    im = lib.pjpeg_to_u8_baseline(lib.pjpeg_create_from_file(str(path).encode(), 0, ctypes.byref(err)))
    th = lib.threshold(td, im)
    w, h, ts = im.contents.width, im.contents.height, th.contents.stride
    clusters = lib.gradient_clusters(td, th, w, h, ts, lib.connected_components(td, th, w, h, ts)).contents
    out = []
    for i in range(clusters.size):
        c = ZArray.from_address(ctypes.c_void_p.from_address(clusters.data + i * clusters.el_sz).value)
        if c.size < 24:
            continue
        pts = np.frombuffer(ctypes.string_at(c.data, c.size * PT_BYTES), np.uint8).reshape(-1, PT_BYTES)
        if dedupe:
            _, first = np.unique(pts[:, :4].copy().view(np.uint32).ravel(), return_index=True)
            pts = pts[np.sort(first)]
        buf = ctypes.create_string_buffer(pts.tobytes(), len(pts) * PT_BYTES)
        za = ZArray(PT_BYTES, len(pts), len(pts), ctypes.cast(buf, ctypes.c_void_p))
        q = Quad()
        if lib.fit_quad(td, im, ctypes.byref(za), ctypes.byref(q), 8, True, False):
            out.append(np.array(q.p, dtype=float))
    return out


def main() -> None:
    lib, td = load()
    for path in sorted(HERE.glob("*.jpg")):
        ref = [np.array([float(v) for v in NUM.findall(line)]).reshape(4, 2)
               for line in path.with_suffix(".txt").read_text().splitlines() if line.strip()]
        for dedupe in (False, True):
            qs = quads(lib, td, path, dedupe)
            # each reference tag's worst coordinate error to the nearest quad (corner order aside)
            worst = np.array([min(np.abs(q[:, None] - r[None]).max(-1).min(0).max() for q in qs) for r in ref])
            label = "all repeats removed first" if dedupe else "as 3.1.0 does        "
            print(f"{path.stem}  {label}: {len(ref)} tags, worst {worst.max():.4f} px, "
                  f"over 0.1 px: {np.round(worst[worst > 0.1], 3).tolist()}")


if __name__ == "__main__":
    main()
