"""AprilTag detection against the official AprilTag 3 test images, both bindings, and the pixel-convention shift."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from sitepose.errors import InputError
from sitepose.markers.detect import (
    APRILTAG_TO_OPENCV_PX,
    BACKENDS,
    DEFAULT_BACKEND,
    DetectorConfig,
    TagDetector,
    backend_info,
    read_luma_apriltag,
    to_gray,
)
from sitepose.synthetic.marker_scene import make_marker_scene, render_marker_frame

DATA = Path(__file__).parent / "data" / "apriltag"
IMAGES = sorted(DATA.glob("*.jpg"))
_NUM = re.compile(r"-?\d+\.\d+")
# Upstream's test_detection.c settings: full-resolution quads, no edge refinement, every decode kept (its
# detector corrects up to 2 bits).
OFFICIAL = {"quad_decimate": 1.0, "refine_edges": False, "min_decision_margin": 0.0, "max_hamming": 2}


def _reference(path: Path) -> list[tuple[int, np.ndarray]]:
    rows = []
    for line in path.with_suffix(".txt").read_text().splitlines():
        if line.strip():
            tag_id = int(line.split(",")[0])
            rows.append((tag_id, np.array([float(v) for v in _NUM.findall(line)]).reshape(4, 2)))
    return rows


def _worst_errors(found, ref) -> np.ndarray:
    """Per reference tag, the largest of its 8 coordinate errors to its matched detection (px)."""
    assert len(found) == len(ref), "a missing tag or a false positive"
    unmatched = list(range(len(found)))
    worst = []
    for tag_id, corners in ref:
        # Reference corners are in the library's convention: shift them to OpenCV's to compare.
        target = corners + APRILTAG_TO_OPENCV_PX
        errs = [np.abs(found[i].corners_px - target).max() if found[i].tag_id == tag_id else np.inf
                for i in unmatched]
        best = int(np.argmin(errs))
        worst.append(errs[best])
        unmatched.pop(best)
    assert not unmatched
    return np.array(worst)


def test_data_present():
    assert len(IMAGES) == 3
    assert [len(_reference(p)) for p in IMAGES] == [12, 25, 10]


def test_default_backend_is_the_newer_library():
    assert DEFAULT_BACKEND == "apriltag" and DetectorConfig().backend == "apriltag"
    assert backend_info("apriltag")["libapriltag"].endswith("3.4.5")
    assert backend_info("pupil")["libapriltag"].endswith("3.1.0")


@pytest.mark.parametrize("path", IMAGES, ids=lambda p: p.stem)
def test_official_images_match_reference(path):
    # The bar, with the default backend: every expected tag, no false positive, all 8 coordinates of
    # every tag within 0.1 px of the reference after the -0.5 px shift.
    det = TagDetector(DetectorConfig(**OFFICIAL))
    gray = read_luma_apriltag(path)
    assert np.abs(gray.astype(int) - cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)).max() <= 2
    worst = _worst_errors(det.detect(gray), _reference(path))
    assert np.all(worst <= 0.1), worst.round(4)


@pytest.mark.parametrize("path", IMAGES, ids=lambda p: p.stem)
def test_official_images_pupil_backend(path):
    # libapriltag 3.1.0 (inside pupil-apriltags 1.0.4) keeps duplicate boundary points that 3.4.5 drops: one
    # corner of one tag in two of the images lands 0.106 and 0.139 px away (tests/data/apriltag/README.md).
    det = TagDetector(DetectorConfig(**OFFICIAL, backend="pupil"))
    gray = read_luma_apriltag(path, backend="pupil")
    assert np.array_equal(gray, read_luma_apriltag(path))  # both bundled decoders give the same luma
    worst = _worst_errors(det.detect(gray), _reference(path))
    assert np.all(worst <= 0.15), worst.round(3)
    assert np.sum(worst > 0.1) <= 1 and np.median(worst) < 0.01, worst.round(3)


def test_libjpeg_luma_needs_two_bit_correction():
    # Why an earlier try of apriltag-python missed a tag: decoded by libjpeg (OpenCV) instead of the library's
    # pjpeg, one tag of this image reads with 2 bit errors, beyond apriltag-python's default of 1.
    path = DATA / "34085369442_304b6bafd9_c.jpg"
    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    one = TagDetector(DetectorConfig(**{**OFFICIAL, "max_hamming": 1})).detect(gray)
    two = TagDetector(DetectorConfig(**OFFICIAL)).detect(gray)
    assert len(one) == 24 and len(two) == 25 and sorted(d.hamming for d in two)[-1] == 2


def _square_canvas() -> np.ndarray:
    tag = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), 7, 8)
    big = cv2.resize(np.pad(tag, 1, constant_values=255), (200, 200), interpolation=cv2.INTER_NEAREST)
    canvas = np.full((300, 300), 255, np.uint8)
    canvas[50:250, 50:250] = big
    return canvas


def _edge_error_px(d) -> float:
    # A black square covering pixel columns/rows 70..229 has its edges at 69.5 and 229.5 in OpenCV's convention.
    edges = [69.5, 69.5, 229.5, 229.5]
    return float(max(np.abs(np.sort(d.corners_px[:, 0]) - edges).max(),
                     np.abs(np.sort(d.corners_px[:, 1]) - edges).max(), np.abs(d.center_px - 149.5).max()))


@pytest.mark.parametrize("backend", BACKENDS)
def test_shift_is_half_pixel_on_synthetic_square(backend):
    (d,) = TagDetector(DetectorConfig(quad_decimate=1.0, refine_edges=False, backend=backend)).detect(_square_canvas())
    assert d.tag_id == 7 and _edge_error_px(d) < 0.05


def test_edge_refinement_unbiased_in_the_default_backend():
    # With edge refinement (the default setting), libapriltag 3.4.5 keeps the sharp square's corners in place
    # at decimation 1 and 2; 3.1.0 (pupil) moves them by about 0.2 px (the bias fixed upstream in PR #346).
    canvas = _square_canvas()
    for decimate in (1.0, 2.0):
        (d,) = TagDetector(DetectorConfig(quad_decimate=decimate)).detect(canvas)
        assert d.tag_id == 7 and _edge_error_px(d) < 0.05
    (d,) = TagDetector(DetectorConfig(quad_decimate=1.0, backend="pupil")).detect(canvas)
    assert _edge_error_px(d) > 0.1


def test_backends_agree_on_rendered_frames():
    # Rendered 1280x720 and 640x480 scenes with exact corners: both bindings find the same tags; the default's
    # corners lie closer to the truth (its edge refinement is unbiased; upstream PR #346).
    err = {b: [] for b in BACKENDS}
    for width, height, dist in ((1280, 720, 6.0), (640, 480, 4.0)):
        scene = make_marker_scene(width_px=width, height_px=height, distance_m=dist, noise_sigma=3.0,
                                  blur_sigma_px=0.6, rng=1)
        for i, incl in enumerate(([30.0, -60.0, -90.0], [40.0, -45.0, -80.0])):
            frame = render_marker_frame(scene, incl, rng=i)
            found = {b: TagDetector(DetectorConfig(backend=b)).detect(frame.image) for b in BACKENDS}
            ids = {b: [d.tag_id for d in f] for b, f in found.items()}
            assert ids["apriltag"] == ids["pupil"] == sorted(frame.visible)
            for b, f in found.items():
                err[b] += [np.linalg.norm(d.corners_px - frame.corners_px[d.tag_id], axis=1).mean() for d in f]
    mean = {b: float(np.mean(v)) for b, v in err.items()}
    assert mean["apriltag"] < 0.1 and mean["apriltag"] < mean["pupil"], mean


def test_no_tags_in_noise_and_bad_inputs():
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, (240, 320), dtype=np.uint8)
    for backend in BACKENDS:
        assert TagDetector(DetectorConfig(backend=backend)).detect(noise) == []
    assert to_gray(np.zeros((4, 5, 3), np.uint8)).shape == (4, 5)
    with pytest.raises(InputError, match="uint8"):
        to_gray(np.zeros((4, 4), np.float32))
    with pytest.raises(InputError, match="family"):
        DetectorConfig(family="tag99h1")
    with pytest.raises(InputError, match="quad_decimate"):
        DetectorConfig(quad_decimate=0.5)
    with pytest.raises(InputError, match="backend"):
        DetectorConfig(backend="opencv")
    with pytest.raises(InputError, match="decode_sharpening.*pupil"):
        DetectorConfig(decode_sharpening=0.5)
    assert DetectorConfig(decode_sharpening=0.5, backend="pupil").decode_sharpening == 0.5
    with pytest.raises(InputError, match="max_hamming"):
        DetectorConfig(max_hamming=4)
    with pytest.raises(InputError, match="no such JPEG"):
        read_luma_apriltag(DATA / "missing.jpg")
    with pytest.raises(InputError, match="backend"):
        backend_info("opencv")


def test_automatic_decimation_by_width():
    for backend in BACKENDS:
        det = TagDetector(DetectorConfig(backend=backend))
        assert det.decimate_for(640) == 1.0 and det.decimate_for(1280) == 2.0
        assert TagDetector(DetectorConfig(quad_decimate=3.0, backend=backend)).decimate_for(640) == 3.0


def test_raw_call_matches_wrapped_call():
    frame = render_marker_frame(make_marker_scene(rng=2), [30.0, -60.0, -90.0], rng=0)
    gray = to_gray(frame.image)
    for backend in BACKENDS:
        det = TagDetector(DetectorConfig(backend=backend, min_decision_margin=0.0, max_hamming=2))
        assert len(det.detect_raw(gray)) == len(det.detect(gray)) == len(frame.visible)


def test_only_detect_imports_the_bindings():
    root = Path(__file__).parents[1] / "src" / "sitepose"
    pattern = re.compile(r"^\s*(import (pupil_apriltags|apriltag)\b|from (pupil_apriltags|apriltag)\b)", re.M)
    users = sorted(str(p.relative_to(root)) for p in root.rglob("*.py") if pattern.search(p.read_text()))
    assert users == ["markers/detect.py"]


def test_both_backends_work_in_one_process_whichever_comes_first():
    # Both bindings bundle a libapriltag with the same SONAME: pupil first must not break apriltag-python, and
    # pupil must keep its own library (its corners differ from 3.4.5's on this image).
    import subprocess
    import sys

    code = f"""
import numpy as np
from sitepose.markers.detect import DetectorConfig, TagDetector, read_luma_apriltag
gray = read_luma_apriltag({str(IMAGES[0])!r}, backend="pupil")
out = {{}}
for be in ("pupil", "apriltag"):
    det = TagDetector(DetectorConfig(backend=be, quad_decimate=1.0, refine_edges=False, min_decision_margin=0.0))
    out[be] = np.array(sorted([t.corners_px.ravel() for t in det.detect(gray)], key=lambda a: tuple(a.round(1))))
print(len(out["pupil"]), len(out["apriltag"]), np.abs(out["pupil"] - out["apriltag"]).max())
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    n_pupil, n_apriltag, diff = res.stdout.strip().splitlines()[-1].split()     # pjpeg warns on stdout
    assert n_pupil == n_apriltag == "12" and float(diff) > 0.05
