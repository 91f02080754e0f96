"""Skeleton overlays of predicted (and true) excavator keypoints."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["draw_machines"]

_COLOURS = [(0, 200, 255), (255, 120, 0), (80, 220, 80), (220, 60, 220)]


def draw_machines(image: np.ndarray, predictions, truth=None) -> np.ndarray:
    """A copy of a BGR image with each prediction's box and skeleton (truth, (M, 4, 2) px, dashed white)."""
    out = image.copy()
    scale = max(1, round(max(image.shape[:2]) / 400))
    if truth is not None:
        for kp in np.asarray(truth, float).reshape(-1, 4, 2):
            for a, b in ((0, 1), (1, 2), (2, 3)):
                if np.isfinite(kp[[a, b]]).all():
                    cv2.line(out, tuple(np.rint(kp[a]).astype(int)), tuple(np.rint(kp[b]).astype(int)),
                             (255, 255, 255), scale, cv2.LINE_AA)
    for i, p in enumerate(predictions):
        c = _COLOURS[i % len(_COLOURS)]
        x, y, w, h = (int(v) for v in np.rint(p.bbox_px))
        cv2.rectangle(out, (x, y), (x + w, y + h), c, scale)
        kp = p.keypoints_px
        for a, b in ((0, 1), (1, 2), (2, 3)):
            cv2.line(out, tuple(np.rint(kp[a]).astype(int)), tuple(np.rint(kp[b]).astype(int)), c, 2 * scale,
                     cv2.LINE_AA)
        for k in range(4):
            cv2.circle(out, tuple(np.rint(kp[k]).astype(int)), 2 * scale + 1, (0, 0, 255) if k == 3 else c, -1,
                       cv2.LINE_AA)
    return out
