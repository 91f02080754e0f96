"""ONNX backend: a user's 3D pose model file run with onnxruntime on each person box.

Model contract (documented for users): input ``(1, 3, H, W)`` float32 RGB in [0, 1] (H, W read from the model;
dynamic sizes default to 256), one person crop; first output ``(1, 18, 3)`` root-relative joints in metres in
camera axes (x right, y down, z away) in :data:`sitepose.core.skeleton.JOINTS` order; optional outputs named
``keypoints`` ``(1, 18, 2)`` (crop coordinates in [0, 1]) and ``confidence`` ``(1, 18)``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from sitepose.ergonomics.backends.base import PersonPose3D, to_level_world
from sitepose.ergonomics.backends.detect import HogPeopleDetector, IouTracker
from sitepose.errors import ModelWeightsError

__all__ = ["OnnxPoseBackend"]


class OnnxPoseBackend:
    """Person boxes from HOG (the whole frame when none), the user's ONNX model on each crop, IoU track ids."""

    def __init__(self, model_path: str | Path, pitch_down_deg: float = 0.0, detector=None,
                 world_from_camera_rot=None) -> None:
        import onnxruntime as ort

        path = Path(model_path)
        if not path.is_file():
            raise ModelWeightsError(f"{path}: no such ONNX model file")
        try:
            self._sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own types for corrupt files
            raise ModelWeightsError(f"{path}: not a loadable ONNX model ({' '.join(str(exc).split())[:200]})") from None
        inp = self._sess.get_inputs()[0]
        if len(inp.shape) != 4 or inp.shape[1] not in (3, "3"):
            raise ModelWeightsError(f"{path}: input must be (1, 3, H, W), got {inp.shape}")
        self._name = inp.name
        self._hw = tuple(d if isinstance(d, int) else 256 for d in inp.shape[2:])
        self._outs = [o.name for o in self._sess.get_outputs()]
        out0 = self._sess.get_outputs()[0].shape
        if len(out0) != 3 or out0[1:] != [18, 3]:
            raise ModelWeightsError(f"{path}: first output must be (1, 18, 3) joints, got {out0}")
        self.pitch_down_deg, self.world_from_camera_rot = pitch_down_deg, world_from_camera_rot
        self._detector = detector or HogPeopleDetector()
        self._tracker = IouTracker()

    def predict_crop(self, crop_bgr) -> dict:
        """Raw model outputs for one BGR crop."""
        h, w = self._hw
        x = cv2.resize(crop_bgr, (w, h))[..., ::-1].astype(np.float32) / 255.0
        res = self._sess.run(None, {self._name: np.ascontiguousarray(x.transpose(2, 0, 1)[None])})
        return dict(zip(self._outs, res, strict=True))

    def __call__(self, image) -> list[PersonPose3D]:
        h, w = image.shape[:2]
        boxes = self._detector(image) or [(0.0, 0.0, float(w), float(h))]
        ids = self._tracker(boxes)
        out = []
        for box, tid in zip(boxes, ids, strict=True):
            x0, y0 = int(max(0, box[0])), int(max(0, box[1]))
            x1, y1 = int(min(w, box[2])), int(min(h, box[3]))
            if x1 - x0 < 8 or y1 - y0 < 8:
                continue
            res = self.predict_crop(image[y0:y1, x0:x1])
            joints = to_level_world(np.asarray(res[self._outs[0]], float)[0], self.pitch_down_deg,
                                    self.world_from_camera_rot)
            if "keypoints" in res:
                kp = np.asarray(res["keypoints"], float)[0] * [x1 - x0, y1 - y0] + [x0, y0]
            else:
                kp = np.full((18, 2), np.nan)
            conf = np.asarray(res["confidence"], float)[0] if "confidence" in res else np.ones(18)
            out.append(PersonPose3D(joints, kp, conf, (float(x0), float(y0), float(x1), float(y1)), tid))
        return out

    def close(self) -> None:
        """Nothing to release (the session is freed with the object)."""
