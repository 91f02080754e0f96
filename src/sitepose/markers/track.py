"""Tracking a frame stream: detect, measure link angles, filter, pins and tip depth, one record a frame.

A record (JSON-ready dict) per frame::

    {"frame": 0, "t_s": 0.0, "boom_deg": 31.2, "stick_deg": -64.0, "quality": "good",
     "links": {"boom": {"raw_deg": .., "estimate_deg": .., "rate_deg_s": .., "measured": "pair",
                        "status": "measured", "tags": [0, 1], "spread_deg": ..}, ...},
     "tags": [{"id": 0, "center_px": [..], "decision_margin": ..}], "horizon": "level",
     "pins_m": {"boom_foot": [x, y, z], ...}, "tip_point": "stick_bucket", "tip_height_m": .., "tip_depth_m": ..}

``<link>_deg`` is the filtered pin-line inclination (offset applied) when the link was measured and accepted this
frame, else null; ``estimate_deg`` carries the prediction through short dropouts, and the pins use it.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from sitepose.io.video import Frame
from sitepose.markers.angles import FrameAngles, measure_links
from sitepose.markers.detect import TagDetection, TagDetector, backend_info, to_gray
from sitepose.markers.filter import AngleFilter
from sitepose.markers.kinematics import GroundCalibration, pins_from_inclinations
from sitepose.markers.rig import Rig

__all__ = ["MarkerTracker", "RoiDetector", "TrackSummary", "track_frames"]


class RoiDetector:
    """Detection in windows around the tags of the previous frame, with full-frame scans as needed.

    A full scan runs on the first frame, every ``full_scan_every`` frames (to pick up tags that came into view)
    and whenever a tag seen in the previous frame is not found in its window. Windows are the tag's box grown by
    ``margin`` times its size (at least ``min_margin_px``), merged where they overlap.
    """

    def __init__(self, detector: TagDetector, wanted: set[int], full_scan_every: int = 10, margin: float = 1.0,
                 min_margin_px: int = 24, enabled: bool = True) -> None:
        self.detector, self.wanted = detector, set(wanted)
        self.full_scan_every, self.margin, self.min_margin_px = int(full_scan_every), float(margin), min_margin_px
        self.enabled = enabled
        self._prev: list[TagDetection] = []
        self._since_full = 0
        self.full_scans = 0

    def _windows(self, shape) -> list[tuple[int, int, int, int]]:
        h, w = shape[:2]
        boxes = []
        for d in self._prev:
            lo, hi = d.corners_px.min(0), d.corners_px.max(0)
            m = max(self.margin * float(np.max(hi - lo)), self.min_margin_px)
            boxes.append([max(int(lo[0] - m), 0), max(int(lo[1] - m), 0), min(int(hi[0] + m) + 1, w),
                          min(int(hi[1] + m) + 1, h)])
        merged = True
        while merged and len(boxes) > 1:
            merged = False
            for i in range(len(boxes)):
                for j in range(i + 1, len(boxes)):
                    a, b = boxes[i], boxes[j]
                    if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                        boxes[i] = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
                        boxes.pop(j)
                        merged = True
                        break
                if merged:
                    break
        return [tuple(b) for b in boxes]

    def _full(self, gray) -> list[TagDetection]:
        self._since_full = 0
        self.full_scans += 1
        return self.detector.detect(gray)

    def detect(self, gray: np.ndarray) -> list[TagDetection]:
        """Detections (OpenCV pixel convention, whole-image coordinates) in a gray uint8 image."""
        self._since_full += 1
        if not self.enabled or not self._prev or self._since_full >= self.full_scan_every:
            dets = self._full(gray)
        else:
            dets = []
            for x0, y0, x1, y1 in self._windows(gray.shape):
                for d in self.detector.detect(np.ascontiguousarray(gray[y0:y1, x0:x1])):
                    off = np.array([x0, y0], float)
                    dets.append(TagDetection(d.tag_id, d.corners_px + off, d.center_px + off, d.decision_margin,
                                             d.hamming))
            if {d.tag_id for d in self._prev} - {d.tag_id for d in dets}:
                dets = self._full(gray)
        self._prev = [d for d in dets if d.tag_id in self.wanted]
        return sorted(dets, key=lambda t: (t.tag_id, t.center_px[0], t.center_px[1]))


@dataclass
class TrackSummary:
    """Counts over a run: frames, frames with an image, per-link measured frames (pair or single), tags seen."""

    frames: int = 0
    frames_with_image: int = 0
    link_measured: dict = field(default_factory=dict)
    link_pair: dict = field(default_factory=dict)
    tag_frames: dict = field(default_factory=dict)
    seconds: float = 0.0
    bad_frames: list = field(default_factory=list)

    def to_dict(self, rig: Rig | None = None) -> dict:
        n = max(self.frames_with_image, 1)
        out = {
            "frames": self.frames, "frames_with_image": self.frames_with_image,
            "detection_rate": {k: v / n for k, v in self.link_measured.items()},
            "pair_rate": {k: v / n for k, v in self.link_pair.items()},
            "frames_per_s": self.frames / self.seconds if self.seconds > 0 else None,
            "bad_frames": self.bad_frames[:50],
        }
        if rig is not None:
            out["tags_never_seen"] = {int(t): name for t, name in rig.tag_ids.items() if not self.tag_frames.get(t)}
            out["detector"] = backend_info(rig.detector.backend)
        return out


class MarkerTracker:
    """Stateful per-stream tracker; ``process(frame)`` returns the frame's record."""

    def __init__(self, rig: Rig, method: str = "planar", ground: GroundCalibration | None = None,
                 detector: TagDetector | None = None) -> None:
        self.rig, self.method, self.ground = rig, method, ground
        # measure_links checks the method and the intrinsics up front, before the first frame.
        measure_links([], rig, method)
        self.detector = detector or TagDetector(rig.detector)
        spec = rig.spec.detector
        self.roi = RoiDetector(self.detector, set(rig.tag_ids), spec.full_scan_every, enabled=spec.roi_tracking)
        f = rig.filter
        self.filters = {name: AngleFilter(np.radians(f.accel_sigma_deg_s2), f.gate_sigma, np.radians(f.gate_min_deg),
                                          f.max_gap_s, f.reset_after, enabled=f.kind == "kalman")
                        for name in rig.links}
        self.offsets = {name: rig.offset_rad(name) for name in rig.links}
        self.summary = TrackSummary(link_measured=dict.fromkeys(rig.links, 0), link_pair=dict.fromkeys(rig.links, 0))
        self._normal = None
        self.last_detections: list[TagDetection] = []
        self.last_angles: FrameAngles | None = None

    def process(self, frame: Frame) -> dict:
        t0 = time.perf_counter()
        s = self.summary
        s.frames += 1
        rec: dict = {"frame": frame.index, "t_s": frame.t_s}
        if frame.image is None:
            s.bad_frames.append(frame.index)
            for name in self.rig.links:
                self.filters[name].step(frame.t_s, None, 1.0)
                rec[f"{name}_deg"] = None
            rec.update(quality="none", error=frame.error or "no image", links={}, tags=[], pins_m=None,
                       tip_point=None, tip_height_m=None, tip_depth_m=None)
            self.last_detections, self.last_angles = [], None
            s.seconds += time.perf_counter() - t0
            return rec
        s.frames_with_image += 1
        dets = self.roi.detect(to_gray(frame.image))
        wanted = self.rig.tag_ids
        for d in dets:
            if d.tag_id in wanted:
                s.tag_frames[d.tag_id] = s.tag_frames.get(d.tag_id, 0) + 1
        fa = measure_links(dets, self.rig, self.method, self._normal)
        if fa.poses.get("normal") is not None:
            self._normal = fa.poses["normal"]
        f = self.rig.filter
        links, estimates, statuses = {}, {}, []
        for name, la in fa.links.items():
            sigma = np.radians(f.pair_sigma_deg if la.quality == "pair" else f.single_sigma_deg)
            z = None if la.angle_rad is None else la.angle_rad + self.offsets[name]
            step = self.filters[name].step(frame.t_s, z, sigma)
            if la.quality != "none":
                s.link_measured[name] += 1
                s.link_pair[name] += la.quality == "pair"
            accepted = step.status in ("measured", "reset")
            rec[f"{name}_deg"] = float(np.degrees(step.angle_rad)) if accepted else None
            estimates[name] = step.angle_rad
            statuses.append(la.quality if accepted else step.status)
            links[name] = {
                "raw_deg": None if z is None else float(np.degrees(z)),
                "estimate_deg": None if step.angle_rad is None else float(np.degrees(step.angle_rad)),
                "rate_deg_s": None if step.rate_rad_s is None else float(np.degrees(step.rate_rad_s)),
                "sigma_deg": None if step.sigma_rad is None else float(np.degrees(step.sigma_rad)),
                "measured": la.quality, "status": step.status, "tags": list(la.tags),
                "spread_deg": float(np.degrees(la.spread_rad)),
            }
        quality = "good" if all(q == "pair" for q in statuses) else (
            "none" if all(q in ("none", "lost", "outlier") for q in statuses) else "degraded")
        rec.update(quality=quality, links=links, horizon=fa.horizon,
                   tags=[{"id": d.tag_id, "center_px": d.center_px.round(2).tolist(),
                          "decision_margin": round(d.decision_margin, 1)} for d in dets if d.tag_id in wanted])
        rec.update(self._kinematics(estimates))
        self.last_detections, self.last_angles = dets, fa
        s.seconds += time.perf_counter() - t0
        return rec

    def _kinematics(self, est: dict) -> dict:
        g = self.rig.machine
        none = {"pins_m": None, "tip_point": None, "tip_height_m": None, "tip_depth_m": None}
        if g is None or est.get("boom") is None or est.get("stick") is None:
            return none
        bucket = est.get("bucket") if "bucket" in self.rig.links else None
        if "bucket" in self.rig.links and bucket is None:
            return none
        pins, tip = pins_from_inclinations(g, est["boom"], est["stick"], bucket)
        z = pins[tip][2]
        ground = self.ground or GroundCalibration(0.0, 0.0, tip)
        return {"pins_m": {k: np.round(v, 4).tolist() for k, v in pins.items()}, "tip_point": tip,
                "tip_height_m": round(z + ground.base_height_m, 4), "tip_depth_m": round(ground.depth_below_m(z), 4)}


def track_frames(frames: Iterable[Frame], tracker: MarkerTracker) -> Iterator[tuple[Frame, dict]]:
    """Yield (frame, record) for every frame of a source."""
    for frame in frames:
        yield frame, tracker.process(frame)
