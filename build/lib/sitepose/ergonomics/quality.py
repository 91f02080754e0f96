"""Quality gate: marks poses whose scores cannot be trusted (low keypoint confidence, key joints unseen, person
too small or cut by the frame edge), and names the camera view."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from sitepose.core.skeleton import JOINTS
from sitepose.ergonomics.backends.base import PersonPose3D

__all__ = ["QualityGate"]

_KEY = ("l_shoulder", "r_shoulder", "l_hip", "r_hip", "l_elbow", "r_elbow", "l_knee", "r_knee")
_J = {n: i for i, n in enumerate(JOINTS)}


@dataclass(frozen=True)
class QualityGate:
    """Thresholds of the gate (a choice; tune per site)."""

    min_mean_confidence: float = 0.5
    min_key_confidence: float = 0.3
    min_height_px: float = 80.0
    edge_margin_px: float = 2.0

    def __call__(self, person: PersonPose3D, image_shape) -> dict:
        """``{"ok", "confidence", "reasons", "view"}`` for one person in an image of ``image_shape`` (H, W, ...)."""
        h, w = image_shape[:2]
        conf = np.asarray(person.confidence, float)
        reasons = []
        mean = float(np.nanmean(conf)) if np.isfinite(conf).any() else 0.0
        if mean < self.min_mean_confidence:
            reasons.append(f"low keypoint confidence {mean:.2f}")
        # other joints not seen do not fail the gate: the scores are a range over them (scoring module)
        seen = np.isfinite(np.asarray(person.joints_m, float)).all(axis=1)
        low = [n for n in _KEY if not (conf[_J[n]] >= self.min_key_confidence and seen[_J[n]])]
        if low:
            reasons.append("key joints unseen: " + ", ".join(low))
        x0, y0, x1, y1 = person.box_px
        if y1 - y0 < self.min_height_px:
            reasons.append(f"person too small ({y1 - y0:.0f} px high)")
        m = self.edge_margin_px
        if x0 <= m or y0 <= m or x1 >= w - 1 - m or y1 >= h - 1 - m:
            reasons.append("person cut by the frame edge")
        view, far = view_of(person.joints_m)
        return {"ok": not reasons, "confidence": round(mean, 3), "reasons": reasons, "view": view, "far_side": far}

    @staticmethod
    def check_side(quality: dict, record: dict) -> dict:
        """Distrust a pose scored from the side the camera cannot see: in a side view, when the worse REBA or RULA
        side is the far (occluded) side, the score rests on guessed joints."""
        far = quality.get("far_side")
        if far and any((record.get(m) or {}).get("side") == far for m in ("reba", "rula")):
            quality = {**quality, "ok": False,
                       "reasons": [*quality["reasons"], f"side view: the worse side ({far}) is the occluded one"]}
        return quality

    def to_dict(self) -> dict:
        return asdict(self)


def view_of(joints_m) -> tuple[str, str | None]:
    """('front/back' | 'side' | 'oblique', far side in a side view) from the shoulder line against the viewing
    direction (world +x points away from the camera in the backends' frame)."""
    j = np.asarray(joints_m, float)
    s = j[_J["l_shoulder"]] - j[_J["r_shoulder"]]
    s = s[:2] / (np.linalg.norm(s[:2]) + 1e-12)
    c = abs(s[0])  # component along the viewing direction
    if c > 0.87:
        return "side", "left" if s[0] > 0 else "right"
    return ("front/back" if c < 0.5 else "oblique"), None
