"""H.264 MP4 writing through PyAV (its wheel carries FFmpeg with libx264), under a temporary name.

Browsers play the result (H.264, yuv420p, ``+faststart``). The file is written as ``.NAME.partial.mp4`` beside
the final name and renamed when closed, so a killed run leaves no unplayable file under the final name. The API
is OpenCV's ``VideoWriter`` (``write``, ``release``, ``isOpened``), so a caller changes one import.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from sitepose.errors import InputError, OutputError
from sitepose.io.limits import check_image_dims
from sitepose.io.results import check_output_path

__all__ = ["VideoWriter"]


class VideoWriter:
    """Write BGR uint8 frames to an H.264 MP4 at ``path``.

    ``VideoWriter(path, fps)`` or, OpenCV style, ``VideoWriter(path, fourcc, fps, (w, h))`` (the fourcc is
    ignored: the codec is always H.264). The frame size is fixed by ``frame_size`` or by the first frame; odd
    sizes are padded by one pixel (H.264 4:2:0 needs even sides). Frames of another size are resized.
    """

    def __init__(self, path: str | Path, fourcc=None, fps: float = 30.0, frame_size: tuple[int, int] | None = None,
                 *, crf: int = 23) -> None:
        if isinstance(fourcc, (float, int)) and 0 < fourcc <= 1000 and frame_size is None:
            fps, fourcc = float(fourcc), None  # VideoWriter(path, 25.0), as markers' OverlayWriter(path, fps)
        self.path = Path(path)
        self.fps = float(fps) if fps and np.isfinite(fps) and 0 < fps <= 1000 else 30.0
        self.crf = int(crf)
        check_output_path(self.path, "video")
        self._tmp = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix or '.mp4'}")
        self._size: tuple[int, int] | None = (
            (int(frame_size[0]), int(frame_size[1])) if frame_size is not None else None)
        self._container: Any = None  # av.container.OutputContainer once the first frame fixes the size
        self._stream: Any = None
        self.count = 0

    def isOpened(self) -> bool:  # OpenCV's name
        return True

    def _open(self, w: int, h: int) -> None:
        import av

        try:
            av.logging.set_level(av.logging.PANIC)
        except Exception:
            pass
        check_image_dims(w, h, str(self.path))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._container = av.open(str(self._tmp), "w", format="mp4", options={"movflags": "+faststart"})
            st = self._container.add_stream("libx264", rate=_rate(self.fps))
            st.width, st.height = w + (w % 2), h + (h % 2)
            st.pix_fmt = "yuv420p"
            st.options = {"crf": str(self.crf), "preset": "veryfast"}
            self._stream = st
        except OSError as exc:
            self._discard()
            raise OutputError(f"{self.path}: cannot write the video: {exc.strerror or exc}") from None

    def write(self, image: np.ndarray) -> None:
        """Append one BGR (or grey) uint8 frame."""
        import av

        img = np.asarray(image)
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        if img.ndim != 3 or img.shape[2] not in (3, 4):
            raise InputError(f"{self.path}: a video frame must be (H, W, 3), got {img.shape}")
        img = np.ascontiguousarray(img[:, :, :3], dtype=np.uint8)
        if self._container is None:
            w, h = self._size or (img.shape[1], img.shape[0])
            self._size = (w, h)
            self._open(w, h)
        w, h = self._size or (img.shape[1], img.shape[0])
        if (img.shape[1], img.shape[0]) != (w, h):
            import cv2

            img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
        if self._stream.width != w or self._stream.height != h:
            img = np.pad(img, ((0, self._stream.height - h), (0, self._stream.width - w), (0, 0)), mode="edge")
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img, np.uint8), format="bgr24")
        try:
            for pkt in self._stream.encode(frame):
                self._container.mux(pkt)
        except OSError as exc:
            self._discard()
            raise OutputError(f"{self.path}: cannot write the video: {exc.strerror or exc}") from None
        self.count += 1

    def release(self) -> None:
        """Finish the file and rename it to its final name (nothing is written when no frame came)."""
        if self._container is None:
            return
        try:
            for pkt in self._stream.encode():
                self._container.mux(pkt)
            self._container.close()
            self._container = None
            os.chmod(self._tmp, 0o666 & ~_umask())
            os.replace(self._tmp, self.path)
        except OSError as exc:
            self._discard()
            raise OutputError(f"{self.path}: cannot write the video: {exc.strerror or exc}") from None

    close = release

    def _discard(self) -> None:
        if self._container is not None:
            try:
                self._container.close()
            except Exception:
                pass
            self._container = None
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _rate(fps: float):
    from fractions import Fraction

    return Fraction(fps).limit_denominator(1001)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
