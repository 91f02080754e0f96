"""Offline person boxes: OpenCV's HOG people detector (its SVM ships inside OpenCV), and a small IoU tracker.

References
----------
Dalal N., Triggs B. (2005), Histograms of oriented gradients for human detection, CVPR.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

__all__ = ["HogPeopleDetector", "IouTracker", "iou", "overlap"]


def overlap(a, b) -> float:
    """Intersection over the smaller box: 1 when one box holds the other."""
    x0, y0 = max(a[0], b[0]), max(a[1], b[1])
    x1, y1 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x1 - x0) * max(0.0, y1 - y0)
    small = min((a[2] - a[0]) * (a[3] - a[1]), (b[2] - b[0]) * (b[3] - b[1]))
    return inter / small if small > 0 else 0.0


def iou(a, b) -> float:
    """Intersection over union of two (x0, y0, x1, y1) boxes."""
    x0, y0 = max(a[0], b[0]), max(a[1], b[1])
    x1, y1 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x1 - x0) * max(0.0, y1 - y0)
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


@dataclass
class HogPeopleDetector:
    """HOG people boxes (x0, y0, x1, y1) px at a few down-scaled widths, merged by non-maximum suppression."""

    widths_px: tuple = (400, 560)
    score_threshold: float = 0.3

    def __post_init__(self) -> None:
        self._hog = cv2.HOGDescriptor()
        self._hog.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())

    def __call__(self, image) -> list[tuple]:
        h, w = image.shape[:2]
        boxes, scores = [], []
        for width in self.widths_px:
            scale = min(1.0, width / w)
            size = (round(w * scale), round(h * scale))
            if size[0] < self._hog.winSize[0] or size[1] < self._hog.winSize[1]:
                continue  # smaller than HOG's window: no person fits (and OpenCV 4.11 corrupts its heap there)
            small = cv2.resize(image, size) if scale < 1 else image
            found, weights = self._hog.detectMultiScale(small, winStride=(8, 8), padding=(8, 8), scale=1.08)
            for (x, y, bw, bh), wt in zip(found, np.ravel(weights), strict=False):
                boxes.append([x / scale, y / scale, bw / scale, bh / scale])
                scores.append(float(wt))
        if not boxes:
            return []
        keep = np.ravel(cv2.dnn.NMSBoxes(boxes, scores, self.score_threshold, 0.4))
        return [(b[0], b[1], b[0] + b[2], b[1] + b[3]) for b in (boxes[i] for i in keep)]


@dataclass
class IouTracker:
    """Greedy IoU matching of boxes to the previous frame's tracks; new ids for the unmatched."""

    min_iou: float = 0.3
    max_misses: int = 5
    _tracks: dict = field(default_factory=dict)
    _misses: dict = field(default_factory=dict)
    _next: int = 0

    def __call__(self, boxes: list[tuple]) -> list[int]:
        ids, free = [], set(self._tracks)
        for b in boxes:
            best = max(free, key=lambda t: iou(b, self._tracks[t]), default=None)
            if best is not None and iou(b, self._tracks[best]) >= self.min_iou:
                free.discard(best)
                tid = best
            else:
                tid, self._next = self._next, self._next + 1
            self._tracks[tid], self._misses[tid] = b, 0
            ids.append(tid)
        for t in free:
            self._misses[t] += 1
            if self._misses[t] > self.max_misses:
                del self._tracks[t], self._misses[t]
        return ids
