"""Annotated frames for ``--overlay``: tag outlines and ids, link lines, angles and tip height."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from sitepose.errors import InputError
from sitepose.markers.detect import TagDetection
from sitepose.markers.rig import Rig

__all__ = ["OverlayWriter", "draw_overlay"]

_LINK_COLOURS = {"boom": (0, 165, 255), "stick": (255, 160, 0), "bucket": (200, 0, 200)}


def draw_overlay(image: np.ndarray, detections: list[TagDetection], rig: Rig, record: dict) -> np.ndarray:
    """A copy of the BGR ``image`` with the tags, the link lines and a text panel drawn on it."""
    out = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    wanted = rig.tag_ids
    centres = {}
    for d in detections:
        colour = (0, 220, 0) if d.tag_id in wanted else (0, 0, 220)
        cv2.polylines(out, [np.round(d.corners_px * 4).astype(np.int32)], True, colour, 2, cv2.LINE_AA, 2)
        c = tuple(int(v) for v in np.round(d.center_px))
        cv2.putText(out, str(d.tag_id), (c[0] + 6, c[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
        centres[d.tag_id] = d.center_px
    for name, ids in rig.links.items():
        pts = [centres[t] for t in ids if t in centres]
        if len(pts) == 2:
            a, b = (tuple(int(v) for v in np.round(p * 4)) for p in pts)
            cv2.line(out, a, b, _LINK_COLOURS.get(name, (255, 255, 255)), 2, cv2.LINE_AA, 2)
    lines = []
    for name in rig.links:
        v = record.get(f"{name}_abs_deg", record.get(f"{name}_deg"))
        status = record.get(f"{name}_status") or record.get("links", {}).get(name, {}).get("measured", "none")
        lines.append((f"{name}: {'--' if v is None else f'{v:6.2f} deg'} ({status})",
                      _LINK_COLOURS.get(name, (255, 255, 255))))
    if record.get("tip_depth_m") is not None:
        lines.append((f"{record['tip_point']}: height {record['tip_height_m']:.2f} m, "
                      f"depth {record['tip_depth_m']:.2f} m", (255, 255, 255)))
    lines.append((f"frame {record.get('frame')}  quality {record.get('quality')}", (255, 255, 255)))
    h = 22 * len(lines) + 10
    cv2.rectangle(out, (0, 0), (430, h), (0, 0, 0), -1)
    for i, (text, colour) in enumerate(lines):
        cv2.putText(out, text, (8, 24 + 22 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.55, colour, 1, cv2.LINE_AA)
    return out


class OverlayWriter:
    """An mp4 (or any OpenCV container) writer opened on the first frame."""

    def __init__(self, path: str | Path, fps: float = 30.0) -> None:
        self.path = Path(path)
        self.fps = fps if fps and fps > 0 else 30.0
        self._w = None

    def write(self, image: np.ndarray) -> None:
        if self._w is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            h, w = image.shape[:2]
            from sitepose.io.video_writer import VideoWriter  # H.264 (browsers play it), renamed when complete

            self._w = VideoWriter(self.path, fps=self.fps, frame_size=(w, h))
            if not self._w.isOpened():
                raise InputError(f"{self.path}: cannot open the overlay video for writing")
        self._w.write(image)

    def close(self) -> None:
        if self._w is not None:
            self._w.release()
            self._w = None

    def __enter__(self) -> OverlayWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
