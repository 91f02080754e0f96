"""AprilTag 3 detection, corners in OpenCV's pixel convention, through one of two bindings of libapriltag.

The only module of sitepose that imports the AprilTag bindings: ``apriltag`` (the ``apriltag-python`` package,
AprilRobotics' own binding, bundling libapriltag 3.4.5; backend ``"apriltag"``, the default) and
``pupil_apriltags`` (pupil-apriltags 1.0.4, bundling libapriltag 3.1.0; backend ``"pupil"``). The default is the
newer library because it is the one that reproduces the official test images (all 8 coordinates of all 47 tags
within 1e-4 px, where 3.1.0 leaves two corners 0.106 and 0.139 px away: it drops only adjacent duplicate boundary
points before fitting the quad's lines, fixed upstream by "Stop adding duplicate points to the clusters",
AprilRobotics/apriltag PR #308) and because its edge refinement is unbiased (PR #346): a sharp synthetic tag's
corners land within 0.001 px (3.1.0: 0.2 px), and on rendered frames with exact corners its mean corner error is
about two thirds of 3.1.0's (0.036 against 0.057 px at 1280x720), at the same speed (``benchmarks/markers.py``).

The C library reports corners with pixel (0, 0) at the top-left corner of the top-left pixel; OpenCV (and the rest
of sitepose) puts pixel centres on integers, so every corner is shifted by -0.5 px here, once.

Corner order (the library's): counter-clockwise as seen in the image, starting bottom-left of an upright tag:
``0`` bottom-left, ``1`` bottom-right, ``2`` top-right, ``3`` top-left. In the tag frame (x right, y down, z into
the tag) they are ``(-s/2, s/2), (s/2, s/2), (s/2, -s/2), (-s/2, -s/2)``, the order of OpenCV's IPPE-square PnP.

References
----------
Wang J., Olson E. (2016), AprilTag 2: Efficient and robust fiducial detection, IROS.
Krogius M., Haggenmiller A., Olson E. (2019), Flexible layouts for fiducial tags, IROS (AprilTag 3).
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib.metadata
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sitepose.errors import InputError

__all__ = ["APRILTAG_TO_OPENCV_PX", "BACKENDS", "DEFAULT_BACKEND", "DetectorConfig", "TagDetection", "TagDetector",
           "backend_info", "read_luma_apriltag", "to_gray"]

APRILTAG_TO_OPENCV_PX = -0.5
AUTO_DECIMATE_WIDTH_PX = 1000
# Option bounds, checked before the C library sees them: beyond these it misbehaves or crashes (a decimation
# larger than the image, a blur kernel wider than it, more threads than any machine has).
MAX_DECIMATE = 64.0
MAX_SIGMA_PX = 20.0
MAX_THREADS = 256
MIN_IMAGE_PX = 8
MAX_IMAGE_PX = 1 << 15
BACKENDS = ("apriltag", "pupil")
DEFAULT_BACKEND = "apriltag"
_PACKAGES = {"apriltag": "apriltag-python", "pupil": "pupil-apriltags"}
# libapriltag's own default, which apriltag-python neither exposes nor changes.
_LIBRARY_SHARPENING = 0.25
_FAMILIES = ("tag36h11", "tag25h9", "tag16h5", "tagCircle21h7", "tagCircle49h12", "tagStandard41h12",
             "tagStandard52h13", "tagCustom48h12")


@dataclass(frozen=True)
class DetectorConfig:
    """Every tuning knob of the AprilTag 3 detector, plus a minimum decision margin and the binding to use.

    ``quad_decimate`` 0 means automatic: 1 for images up to ``AUTO_DECIMATE_WIDTH_PX`` wide (640x480 frames and
    the tracker's windows: small tags stay readable), 2 above (1280x720 near 30 ms on one core, 8 in tags read at
    9 m);
    ``min_decision_margin`` drops weak decodes (false positives have margins below about 20);
    ``backend``: ``"apriltag"`` (apriltag-python, libapriltag 3.4.5, the default) or ``"pupil"``
    (pupil-apriltags, libapriltag 3.1.0). apriltag-python keeps the library's ``decode_sharpening`` of 0.25 and
    corrects at most 3 bits; pupil-apriltags corrects at most 2.
    """

    family: str = "tag36h11"
    quad_decimate: float = 0.0
    quad_sigma: float = 0.0
    refine_edges: bool = True
    decode_sharpening: float = 0.25
    nthreads: int = 1
    min_decision_margin: float = 20.0
    max_hamming: int = 1
    backend: str = DEFAULT_BACKEND

    def __post_init__(self) -> None:
        if self.family not in _FAMILIES:
            raise InputError(f"family: must be one of {', '.join(_FAMILIES)}, got {self.family!r}")
        if self.backend not in BACKENDS:
            raise InputError(f"backend: must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if not (1.0 <= self.quad_decimate <= MAX_DECIMATE or self.quad_decimate == 0.0):
            raise InputError(f"quad_decimate: must be in [1, {MAX_DECIMATE:g}] (or 0: automatic), "
                             f"got {self.quad_decimate}")
        if not 0 <= self.quad_sigma <= MAX_SIGMA_PX:
            raise InputError(f"quad_sigma_px: must be in [0, {MAX_SIGMA_PX:g}], got {self.quad_sigma}")
        if not 1 <= int(self.nthreads) <= MAX_THREADS:
            raise InputError(f"nthreads: must be in [1, {MAX_THREADS}], got {self.nthreads}")
        if not 0 <= self.decode_sharpening <= 10:
            raise InputError(f"decode_sharpening: must be in [0, 10], got {self.decode_sharpening}")
        if not np.isfinite(self.min_decision_margin) or self.min_decision_margin < 0:
            raise InputError(f"min_decision_margin: must be >= 0, got {self.min_decision_margin}")
        if not 0 <= self.max_hamming <= 3:
            raise InputError(f"max_hamming: must be in [0, 3], got {self.max_hamming}")
        if self.backend == "apriltag":
            if self.decode_sharpening != _LIBRARY_SHARPENING:
                raise InputError(f"decode_sharpening: the apriltag backend keeps libapriltag's "
                                 f"{_LIBRARY_SHARPENING}; use backend 'pupil' to set {self.decode_sharpening}")
            if self.max_hamming > 3:
                raise InputError(f"max_hamming: at most 3 with the apriltag backend, got {self.max_hamming}")

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class TagDetection:
    """One decoded tag: id, corners (4, 2) px in OpenCV's convention, centre (2,) px, decision margin, hamming."""

    tag_id: int
    corners_px: np.ndarray
    center_px: np.ndarray
    decision_margin: float
    hamming: int

    def to_dict(self) -> dict:
        return {"id": self.tag_id, "corners_px": self.corners_px.round(3).tolist(),
                "center_px": self.center_px.round(3).tolist(), "decision_margin": round(self.decision_margin, 2),
                "hamming": self.hamming}


def to_gray(image: np.ndarray) -> np.ndarray:
    """8-bit single-channel image from a BGR, BGRA or gray uint8 image (the luma the detector reads)."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise InputError(f"image: expected uint8, got {img.dtype}")
    if img.ndim == 2:
        return np.ascontiguousarray(img)
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    raise InputError(f"image: expected (H, W), (H, W, 3) or (H, W, 4), got {img.shape}")


def _import(backend: str):
    """The binding's module; InputError naming the package to install when it is missing or another one."""
    try:
        if backend == "apriltag":
            import apriltag as module

            if not callable(getattr(module, "apriltag", None)):
                raise ImportError(f"the module 'apriltag' at {module.__file__} is not apriltag-python")
        else:
            # Both packages bundle a libapriltag whose SONAME is libapriltag.so.3. Loaded first, pupil's 3.1.0
            # copy would also serve apriltag-python's extension (by that SONAME), which then misses 3.4 symbols;
            # loaded first, apriltag-python's copy leaves pupil's (opened by path) alone. So it goes first.
            with contextlib.suppress(ImportError):
                import apriltag  # noqa: F401
            import pupil_apriltags as module
    except ImportError as exc:
        raise InputError(f"backend {backend!r}: needs the {_PACKAGES[backend]} package ({exc})") from None
    return module


def _library_path(backend: str) -> Path:
    """The libapriltag shared library that the backend's package bundles."""
    root = Path(_import(backend).__file__).parent
    for pattern in ("libapriltag*.so*", "lib*/libapriltag*.so*", "libapriltag*.dylib", "lib*/libapriltag*.dylib",
                    "*apriltag*.dll", "lib*/*apriltag*.dll"):
        hits = sorted(root.glob(pattern), key=lambda p: (-len(p.name), p.name))
        if hits:
            return hits[0]
    raise InputError(f"backend {backend!r}: no libapriltag shared library in {root}")


def backend_info(backend: str = DEFAULT_BACKEND) -> dict:
    """``{"backend", "package", "version", "libapriltag"}`` of an installed backend (the library's file name)."""
    if backend not in BACKENDS:
        raise InputError(f"backend: must be one of {', '.join(BACKENDS)}, got {backend!r}")
    package = _PACKAGES[backend]
    return {"backend": backend, "package": package, "version": importlib.metadata.version(package),
            "libapriltag": _library_path(backend).name}


class _AprilTagPython:
    """apriltag-python: one library detector per decimation (its settings are fixed at construction)."""

    def __init__(self, c: DetectorConfig) -> None:
        self._module = _import("apriltag")
        self._config = c
        self._by_decimate: dict[float, object] = {}

    def _detector(self, decimate: float):
        det = self._by_decimate.get(decimate)
        if det is None:
            c = self._config
            det = self._by_decimate[decimate] = self._module.apriltag(
                c.family, threads=int(c.nthreads), maxhamming=int(c.max_hamming), decimate=float(decimate),
                blur=float(c.quad_sigma), refine_edges=bool(c.refine_edges))
        return det

    def raw(self, gray: np.ndarray, decimate: float):
        return self._detector(decimate).detect(gray)

    def detect(self, gray: np.ndarray, decimate: float) -> list[tuple]:
        return [(int(d["id"]), d["lb-rb-rt-lt"], d["center"], float(d["margin"]), int(d["hamming"]))
                for d in self._detector(decimate).detect(gray)]


class _Pupil:
    """pupil-apriltags, with two of its binding bugs worked around."""

    def __init__(self, c: DetectorConfig) -> None:
        module = _import("pupil")
        self._det = module.Detector(
            families=c.family, nthreads=int(c.nthreads), quad_decimate=float(c.quad_decimate or 2.0),
            quad_sigma=float(c.quad_sigma), refine_edges=int(bool(c.refine_edges)),
            decode_sharpening=float(c.decode_sharpening),
        )
        # pupil-apriltags 1.0.4 casts decode_sharpening to int (0.25 becomes 0, which loses a tag of the
        # official test set): write the double into the C struct directly.
        self._det.tag_detector_ptr.contents.decode_sharpening = float(c.decode_sharpening)

    def close(self) -> None:
        # pupil-apriltags 1.0.4 frees the tag families before the detector, whose destructor then reads them
        # (a use-after-free that segfaults now and then): detach the families while they are still alive.
        det = getattr(self, "_det", None)
        if det is not None and getattr(det, "tag_detector_ptr", None) is not None:
            det.libc.apriltag_detector_clear_families(det.tag_detector_ptr)

    def __del__(self) -> None:
        self.close()

    def _set_decimate(self, decimate: float) -> None:
        if self._det.tag_detector_ptr.contents.quad_decimate != decimate:
            self._det.tag_detector_ptr.contents.quad_decimate = decimate

    def raw(self, gray: np.ndarray, decimate: float):
        self._set_decimate(decimate)
        return self._det.detect(gray)

    def detect(self, gray: np.ndarray, decimate: float) -> list[tuple]:
        return [(int(d.tag_id), d.corners, d.center, float(d.decision_margin), int(d.hamming))
                for d in self.raw(gray, decimate)]


class TagDetector:
    """A reusable AprilTag detector; ``detect(image)`` returns detections sorted by id."""

    def __init__(self, config: DetectorConfig | None = None) -> None:
        self.config = config or DetectorConfig()
        self._impl = _Pupil(self.config) if self.config.backend == "pupil" else _AprilTagPython(self.config)

    @property
    def backend(self) -> str:
        return self.config.backend

    def decimate_for(self, width_px: int) -> float:
        """The quad decimation used for an image ``width_px`` wide."""
        if self.config.quad_decimate:
            return float(self.config.quad_decimate)
        return 1.0 if width_px <= AUTO_DECIMATE_WIDTH_PX else 2.0

    def image_problem(self, shape) -> str | None:
        """Why an image of ``shape`` cannot go to the C library (None: it can).

        libapriltag segfaults or hangs on images under about 2 px a side after decimation (1x1, 1x8000, 16x16 at
        decimate 8 all crash it); no tag is readable under ``MIN_IMAGE_PX`` a side anyway, so those are refused
        here, before the call, as are sides over ``MAX_IMAGE_PX``.
        """
        h, w = int(shape[0]), int(shape[1])
        dec = self.decimate_for(w)
        if min(h, w) / dec < MIN_IMAGE_PX:
            return (f"image {w}x{h} px is too small for the detector: under {MIN_IMAGE_PX} px a side after "
                    f"decimation by {dec:g}")
        if max(h, w) > MAX_IMAGE_PX:
            return f"image {w}x{h} px is too large for the detector: over {MAX_IMAGE_PX} px a side"
        return None

    def detect_raw(self, gray: np.ndarray):
        """The binding's own call on a gray uint8 image, its own result objects (for benchmarks)."""
        problem = self.image_problem(gray.shape)
        if problem:
            raise InputError(problem)
        return self._impl.raw(gray, self.decimate_for(gray.shape[1]))

    def detect(self, image: np.ndarray) -> list[TagDetection]:
        """Detections sorted by id; none in an image the library cannot take (see :meth:`image_problem`)."""
        gray = to_gray(image)
        c = self.config
        out = []
        if self.image_problem(gray.shape):
            return out
        for tag_id, corners, center, margin, hamming in self._impl.detect(gray, self.decimate_for(gray.shape[1])):
            if margin < c.min_decision_margin or hamming > c.max_hamming:
                continue
            out.append(TagDetection(tag_id, np.asarray(corners, dtype=float) + APRILTAG_TO_OPENCV_PX,
                                    np.asarray(center, dtype=float) + APRILTAG_TO_OPENCV_PX, margin, hamming))
        out.sort(key=lambda t: (t.tag_id, t.center_px[0], t.center_px[1]))
        return out


class _ImageU8(ctypes.Structure):
    _fields_ = [("width", ctypes.c_int32), ("height", ctypes.c_int32), ("stride", ctypes.c_int32),
                ("buf", ctypes.POINTER(ctypes.c_uint8))]


def read_luma_apriltag(path: str | Path, backend: str = DEFAULT_BACKEND) -> np.ndarray:
    """The luma of a baseline JPEG decoded by the AprilTag C library's own decoder (``pjpeg``).

    The library's reference detections were made on this decoding; libjpeg (OpenCV, PIL) differs by 1 grey level
    here and there, enough to move a corner by a tenth of a pixel or to add a bit error to a decode. ``backend``
    picks whose bundled library decodes (both give the same luma). Shape (H, W) uint8.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such JPEG file")
    if backend not in BACKENDS:
        raise InputError(f"backend: must be one of {', '.join(BACKENDS)}, got {backend!r}")
    lib = ctypes.CDLL(str(_library_path(backend)))
    lib.pjpeg_create_from_file.restype = ctypes.c_void_p
    lib.pjpeg_create_from_file.argtypes = [ctypes.c_char_p, ctypes.c_uint32, ctypes.POINTER(ctypes.c_int)]
    lib.pjpeg_to_u8_baseline.restype = ctypes.POINTER(_ImageU8)
    lib.pjpeg_to_u8_baseline.argtypes = [ctypes.c_void_p]
    lib.pjpeg_destroy.argtypes = [ctypes.c_void_p]
    lib.image_u8_destroy.argtypes = [ctypes.POINTER(_ImageU8)]
    err = ctypes.c_int(0)
    pj = lib.pjpeg_create_from_file(str(path).encode(), 0, ctypes.byref(err))
    if not pj or err.value:
        raise InputError(f"{path}: the AprilTag JPEG decoder cannot read it (error {err.value})")
    try:
        im_ptr = lib.pjpeg_to_u8_baseline(pj)
        im = im_ptr.contents
        out = np.ctypeslib.as_array(im.buf, shape=(im.height, im.stride))[:, : im.width].copy()
        lib.image_u8_destroy(im_ptr)
    finally:
        lib.pjpeg_destroy(pj)
    return out
