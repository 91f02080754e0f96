"""Frame sources: a video file, a folder of images, a camera index or a stream URL, behind one Protocol.

Every source yields :class:`Frame`; an unreadable image inside a folder yields a frame with ``image=None`` and an
``error`` so that a stream goes on past a bad frame and records it. A video file is read through PyAV (FFmpeg),
which decodes on past damage: the frames lost to it come as one gap :class:`Frame` per run (``image=None``,
``gap=(first, last)``, ``error`` naming the range and the reason), and :attr:`VideoSource.lost` counts them.
Frame times are the container's presentation timestamps (a phone's variable frame rate is kept), ``clock``
``"stream"``; a live camera's frames carry wall-clock times, ``clock`` ``"epoch"``.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from sitepose.errors import InputError
from sitepose.io.limits import MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE_PX, check_image_dims

__all__ = ["IMAGE_SUFFIXES", "VIDEO_SUFFIXES", "Frame", "FrameSource", "ImageFolderSource", "ListSource", "LossTally",
           "VideoSource", "frame_total", "gap_record", "open_source", "read_image"]

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm"}
VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg"}


@dataclass(frozen=True)
class Frame:
    """One frame: index, time (s), BGR image (H, W, 3) uint8 or None, its name and any read error.

    ``clock`` says what ``t_s`` counts from (docs/contracts.md): ``"stream"`` (the first frame) or ``"epoch"``.
    A gap frame (``gap`` set) stands for the frames ``gap[0]..gap[1]`` (inclusive) lost to damage; ``index`` is
    then ``gap[0]`` and ``error`` says why.
    """

    index: int
    t_s: float
    image: np.ndarray | None
    name: str = ""
    error: str = ""
    clock: str = "stream"
    gap: tuple[int, int] | None = None

    @property
    def lost(self) -> int:
        """Frames this one stands for that were lost (0 for a decoded frame)."""
        return 0 if self.gap is None else self.gap[1] - self.gap[0] + 1


def gap_record(frame: Frame) -> dict:
    """The contract's gap record for a gap frame: ``{"gap": {first_frame, last_frame, reason}, t_s, clock}``."""
    first, last = frame.gap if frame.gap is not None else (frame.index, frame.index)
    return {"gap": {"first_frame": int(first), "last_frame": int(last), "reason": frame.error or "unreadable"},
            "t_s": float(frame.t_s), "clock": frame.clock}


class LossTally:
    """Counts what a stream lost (gap frames and frames without an image), for the summary line."""

    def __init__(self) -> None:
        self.frames_lost = 0
        self.gaps = 0
        self.reasons: dict[str, int] = {}

    def add(self, frame: Frame) -> bool:
        """Count ``frame`` if it carries no image; True when it did (so the caller records a gap)."""
        if frame.image is not None:
            return False
        n = max(frame.lost, 1)
        self.frames_lost += n
        self.gaps += 1
        why = frame.error or "unreadable"
        key = (why.split(" lost: ", 1)[1] if " lost: " in why else why.split(": ")[-1]).strip()[:80]
        self.reasons[key] = self.reasons.get(key, 0) + n
        return True

    def summary(self) -> str:
        """``"no frames lost"`` or ``"lost 24 frames in 1 gap (undecodable data)"``."""
        if not self.frames_lost:
            return "no frames lost"
        why = "; ".join(f"{k}: {v}" for k, v in self.reasons.items())
        return f"lost {self.frames_lost} frame(s) in {self.gaps} gap(s) ({why})"

    def to_dict(self) -> dict:
        return {"frames_lost": self.frames_lost, "gaps": self.gaps, "reasons": dict(self.reasons)}


class FrameSource(Protocol):
    """Anything that iterates frames and knows its frame rate (``fps`` 0 when unknown)."""

    fps: float

    def __iter__(self) -> Iterator[Frame]: ...


def read_image(path: str | Path) -> np.ndarray:
    """Read one image as BGR uint8; InputError names the file when it cannot be decoded."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such image file")
    try:
        data = np.fromfile(str(path), dtype=np.uint8)
    except OSError as exc:
        raise InputError(f"{path}: cannot read image: {exc.strerror or exc}") from None
    if not data.size:
        raise InputError(f"{path}: empty file, not an image")
    _check_header_size(path)
    img = cv2.imdecode(data, cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"{path}: cannot decode image (corrupt or not an image)")
    check_image_dims(img.shape[1], img.shape[0], str(path))
    return img


def _check_header_size(path: Path) -> None:
    """Refuse an image whose header declares more pixels than the limit, before anything decodes it."""
    try:
        from PIL import Image

        Image.MAX_IMAGE_PIXELS = None  # we state our own limit below
        with Image.open(path) as im:
            w, h = im.size
    except Exception:  # not a format PIL reads, or a damaged header: cv2 decides below
        return
    if max(w, h) > MAX_IMAGE_SIDE_PX or w * h > MAX_IMAGE_PIXELS:
        check_image_dims(w, h, str(path))


def frame_total(source, max_frames: int | None = None) -> int | None:
    """How many frames ``source`` will give (for a progress bar): a folder's images, a list's frames, a video's
    stated count (None for a camera or a stream, or a container that states none), at most ``max_frames``."""
    total: int | None
    if hasattr(source, "paths"):
        total = len(source.paths)
    elif hasattr(source, "images"):
        total = len(source.images)
    else:
        total = getattr(source, "total", None)
    if max_frames is not None and total is not None:
        return min(total, max_frames)
    return total if total is not None else max_frames


@dataclass
class ListSource:
    """Frames from memory, for tests and pipelines."""

    images: list
    fps: float = 30.0

    def __iter__(self) -> Iterator[Frame]:
        for i, img in enumerate(self.images):
            yield Frame(i, i / self.fps if self.fps else float(i), img, f"frame{i}")


@dataclass
class ImageFolderSource:
    """Images of a folder in name order; ``fps`` sets the timestamps (0: the index is the time)."""

    folder: Path
    fps: float = 0.0

    def __post_init__(self) -> None:
        self.folder = Path(self.folder)
        self.paths = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.paths:
            raise InputError(f"{self.folder}: folder holds no images ({', '.join(sorted(IMAGE_SUFFIXES))})")

    def __iter__(self) -> Iterator[Frame]:
        for i, p in enumerate(self.paths):
            t = i / self.fps if self.fps else float(i)
            try:
                yield Frame(i, t, read_image(p), p.name)
            except InputError as exc:
                yield Frame(i, t, None, p.name, str(exc))


def _quiet_ffmpeg(av) -> None:
    try:
        av.logging.set_level(av.logging.PANIC)
    except Exception:  # older PyAV: logging already off
        pass


class VideoSource:
    """A video file or stream URL through PyAV (read past damage), or a camera index through OpenCV.

    ``fps`` is the container's average rate (0 when unknown), ``total`` its frame count where the container
    states one (else None), ``lost`` the frames lost so far to damage.
    """

    def __init__(self, spec: str | int, max_failures: int = 30) -> None:
        self.spec = spec
        self.max_failures = max_failures
        self.lost = 0
        self.total: int | None = None
        self.fps = 0.0
        if isinstance(spec, int):
            self._open_camera(spec)
        else:
            self._open_av(str(spec))

    # -- cameras (OpenCV) ----------------------------------------------------------------------------------------
    def _open_camera(self, index: int) -> None:
        self._backend = "cv2"
        self._cap = cv2.VideoCapture(index)
        if not self._cap.isOpened():
            raise InputError(f"camera {index}: cannot open video source")
        fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = fps if np.isfinite(fps) and 0 < fps <= 1000 else 0.0

    def _iter_camera(self) -> Iterator[Frame]:
        i, failures = 0, 0
        try:
            while True:
                ok, frame = self._cap.read()
                if not ok or frame is None:
                    failures += 1
                    if failures > self.max_failures:
                        break
                    continue
                failures = 0
                yield Frame(i, time.time(), frame, f"frame{i}", clock="epoch")
                i += 1
        finally:
            self._cap.release()

    # -- files and URLs (PyAV) -----------------------------------------------------------------------------------
    def _open_av(self, spec: str) -> None:
        try:
            import av
        except ImportError:  # pragma: no cover - av is a dependency of the video extra
            raise InputError(f"{spec}: reading video needs PyAV (pip install 'sitepose[video]')") from None
        _quiet_ffmpeg(av)
        self._backend = "av"
        self._av = av
        try:
            self._container = av.open(spec, timeout=10.0) if "://" in spec else av.open(spec)
        except (av.error.FFmpegError, OSError, ValueError, UnicodeDecodeError) as exc:
            raise InputError(f"{spec}: cannot open video ({_why(exc)})") from None
        if not self._container.streams.video:
            self._container.close()
            raise InputError(f"{spec}: holds no video stream")
        self._stream = st = self._container.streams.video[0]
        w, h = st.codec_context.width, st.codec_context.height
        if w and h:
            try:
                check_image_dims(w, h, spec)
            except InputError:
                self._container.close()
                raise
        rate = st.average_rate or st.guessed_rate
        fps = float(rate) if rate else 0.0
        self.fps = fps if np.isfinite(fps) and 0 < fps <= 1000 else 0.0
        self.total = int(st.frames) if st.frames and st.frames > 0 else None
        self._started = False

    def _iter_av(self) -> Iterator[Frame]:
        av, st, spec = self._av, self._stream, str(self.spec)
        tb = float(st.time_base) if st.time_base else (1.0 / self.fps if self.fps else 1.0)
        dur = 1.0 / self.fps if self.fps else None
        t0: float | None = None
        pending: dict[int, str] = {}  # pts of packets sent, not yet seen as frames -> why, if the send failed
        index = 0
        yielded_any = False

        def times(pts):
            nonlocal t0
            t = pts * tb if pts is not None else None
            if t is not None and t0 is None:
                t0 = t
            return t

        def flush_lost_before(pts):
            """Every pending packet before ``pts`` in presentation order was lost; make one gap of them."""
            nonlocal index
            before = sorted(p for p in pending if pts is None or p < pts)
            if not before:
                return None
            reasons = {pending.pop(p) for p in before}
            reason = "; ".join(sorted(r for r in reasons if r)) or "frame not produced by the decoder"
            first = index
            index += len(before)
            self.lost += len(before)
            tb_first = times(before[0])
            t = (tb_first - t0) if (tb_first is not None and t0 is not None) else (first * dur if dur else first)
            return Frame(first, float(t), None, f"frames{first}-{index - 1}",
                         f"frames {first}-{index - 1} lost: {reason}", "stream", (first, index - 1))

        tainted = False  # after lost data, frames up to the next key frame are built on it: lost too

        def emit(vf):
            nonlocal index, tainted
            if vf.key_frame and not getattr(vf, "is_corrupt", False):
                tainted = False
            if getattr(vf, "is_corrupt", False) or tainted:
                tainted = True
                if vf.pts is not None:
                    pending[vf.pts] = pending.get(vf.pts) or ("built on lost data (frames up to the next key "
                                                              "frame decode with errors)")
                return None
            try:
                img = vf.to_ndarray(format="bgr24")
            except (av.error.FFmpegError, ValueError) as exc:
                if vf.pts is not None:
                    pending[vf.pts] = f"cannot convert frame: {_why(exc)}"
                return None
            t = times(vf.pts)
            if vf.pts is not None:
                pending.pop(vf.pts, None)
            ts = (t - t0) if (t is not None and t0 is not None) else (index * dur if dur else float(index))
            f = Frame(index, float(ts), img, f"frame{index}", "", "stream")
            index += 1
            return f

        def release(frames):
            """The decoded frames in order, each after the gap of the packets lost before it."""
            nonlocal yielded_any
            for vf in frames:
                gap = flush_lost_before(vf.pts) if vf.pts is not None else None
                if gap is not None:
                    yield gap
                f = emit(vf)
                if f is not None:
                    yielded_any = True
                    yield f

        try:
            packets = self._container.demux(st)
            while True:
                try:
                    pkt = next(packets)
                except StopIteration:
                    break
                except (av.error.FFmpegError, OSError) as exc:
                    # A damaged container: what follows cannot be found; report the rest as lost.
                    if self.total is not None and self.total > index + len(pending):
                        for k in range(self.total - index - len(pending)):
                            pending[(max(pending) if pending else 0) + 1 + k] = ""
                    for p in pending:
                        pending[p] = pending[p] or f"damaged container: {_why(exc)}"
                    break
                if pkt.size == 0 and pkt.pts is None:
                    frames, err = self._decode(None)
                else:
                    key = pkt.pts if pkt.pts is not None else (max(pending) + 1 if pending else index)
                    frames, err = self._decode(pkt)
                    pending[key] = f"undecodable data: {err}" if err else pending.get(key, "")
                    tainted = tainted or bool(err)
                yield from release(frames)
            yield from release(self._decode(None)[0])   # what the decoder still holds
            gap = flush_lost_before(None)
            if gap is not None:
                if not yielded_any:
                    why = gap.error.split(" lost: ")[-1]
                    raise InputError(f"{spec}: no frame of the video could be decoded ({why})")
                yield gap
            elif not yielded_any:
                raise InputError(f"{spec}: video holds no frames (empty or corrupt)")
        finally:
            self._container.close()

    def _decode(self, pkt):
        av = self._av
        try:
            return (pkt.decode() if pkt is not None else self._stream.codec_context.decode(None)), ""
        except (av.error.FFmpegError, ValueError) as exc:
            return [], _why(exc)

    def __iter__(self) -> Iterator[Frame]:
        return self._iter_camera() if self._backend == "cv2" else self._iter_av()


def _why(exc: BaseException) -> str:
    msg = getattr(exc, "strerror", None) or str(exc)
    return " ".join(str(msg).split())[:160]


def open_source(spec: str | int | Path, fps: float = 0.0) -> FrameSource:
    """A frame source for ``spec``: an image folder, an image, a video file, a camera index or a URL."""
    if isinstance(spec, int) or (isinstance(spec, str) and spec.isdigit()):
        return VideoSource(int(spec))
    s = str(spec)
    if "://" in s:
        return VideoSource(s)
    path = Path(s)
    if path.is_dir():
        return ImageFolderSource(path, fps)
    if not path.exists():
        raise InputError(f"{path}: no such file, folder, camera index or URL")
    if path.suffix.lower() in IMAGE_SUFFIXES:
        return ListSource([read_image(path)], fps or 1.0)
    return VideoSource(s)
