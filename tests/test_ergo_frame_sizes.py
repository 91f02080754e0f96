"""The default pose backend on frames of any size and on empty scenes: no crash, no exception, no person where none
fits, and discovery on its schedule while nobody is tracked."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

cv2 = pytest.importorskip("cv2")
pytest.importorskip("mediapipe")

from sitepose.ergonomics.backends.detect import HogPeopleDetector  # noqa: E402
from sitepose.ergonomics.backends.mediapipe import MediaPipeBackend  # noqa: E402


@settings(max_examples=25, deadline=None)
@given(h=st.integers(1, 140), w=st.integers(1, 140), seed=st.integers(0, 2**16))
def test_any_small_frame_is_taken(h, w, seed):
    """Frames under HOG's 64 x 128 window aborted the process (OpenCV 4.11 corrupted its heap) and a 1 px frame made
    MediaPipe refuse an empty region: now each is a frame like any other."""
    image = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    backend = MediaPipeBackend()
    try:
        assert all(isinstance(p.box_px, tuple) for _ in range(2) for p in backend(image))
    finally:
        backend.close()


@pytest.mark.parametrize("shape", [(1, 8000, 3), (8000, 1, 3), (16, 600, 3), (600, 16, 3), (127, 63, 3)])
def test_hog_skips_frames_smaller_than_its_window(shape):
    assert HogPeopleDetector()(np.zeros(shape, np.uint8)) == []


def test_an_empty_scene_runs_discovery_on_the_detection_schedule():
    """While nobody is tracked, HOG and discovery run every ``detect_every`` frames, not on every frame (an empty
    scene cost 200 ms a frame)."""
    calls = []

    class Counting(MediaPipeBackend):
        def _detect(self, image):
            calls.append(("hog", self._frame - 1))
            return []

        def _discover(self, image):
            calls.append(("discover", self._frame - 1))

    backend = Counting(detect_every=15, discover_every=45)
    try:
        for _ in range(31):
            assert backend(np.full((240, 320, 3), 120, np.uint8)) == []
    finally:
        backend.close()
    assert calls == [(k, f) for f in (0, 15, 30) for k in ("hog", "discover")]
