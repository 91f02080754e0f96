"""Tracking a frame stream: detect, measure link angles, filter, pins and tip depth, one record a frame.

A record (JSON-ready dict) per frame, output contract v2 (docs/contracts.md)::

    {"frame": 0, "t_s": 0.0, "clock": "stream", "reason": null,
     "boom_abs_deg": 31.2, "stick_abs_deg": -64.0, "bucket_abs_deg": null, "stick_rel_deg": -95.2,
     "bucket_rel_deg": null, "boom_status": "measured", "stick_status": "reacquired", "bucket_status": "lost",
     "quality": "degraded",
     "links": {"boom": {"raw_deg": .., "estimate_deg": .., "rate_deg_s": .., "sigma_deg": .., "measured": "pair",
                        "precise": true, "filter": "measured", "tags": [0, 1], "spread_deg": ..,
                        "decision_margin_min": .., "reproj_px": .., "agreement_deg": .., "reason": null}, ...},
     "tags": [{"id": 0, "center_px": [..], "decision_margin": .., "reproj_px": ..}], "horizon": "level",
     "pins_m": {"boom_foot": [x, y, z], ...}, "tip_point": "stick_bucket", "tip_frame": "machine",
     "tip_m": [x, y, z], "tip_height_m": .., "tip_depth_m": ..}

``<link>_abs_deg`` is always the best value available (pin-line inclination, offset applied), with
``<link>_status``: ``measured`` (both tags, accepted), ``single`` (one tag's own edges, accepted), ``reacquired``
(a precise measurement, or two agreeing ones, that the motion model did not expect: taken as measured),
``predicted`` (no usable measurement this frame: the filter's prediction, within ``max_gap_s``), ``lost`` (null;
``reason`` says why). A precise measurement is never replaced by a prediction or by null.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np

from sitepose.errors import InputError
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
    ``margin`` times its size (at least ``min_margin_px``), merged where they overlap. After windows miss, the next
    ``2**misses - 1`` frames (at most ``full_scan_every``) go straight to a full scan: a stream whose tags jump
    between frames (a time-lapse, dropped frames) does not pay for windows that cannot hold them.

    A full scan finds the tags first in a copy of the frame blurred for the quad search (``quad_sigma``
    ``FIND_SIGMA_PX``: on noisy frames the unblurred threshold breaks into thousands of segments, and the search
    takes twice as long), then reads each found tag in a small window of the original frame at the configured
    settings, so the corners are those of a window read, as on every tracked frame. Where the blurred search
    misses some of the rig's tags, a plain full scan runs when it found fewer than the last plain scan did, and
    otherwise every ``PLAIN_SCAN_EVERY`` such scans (for small tags the blurred search may miss).
    """

    FIND_SIGMA_PX = 0.8
    FIND_MARGIN, FIND_MIN_MARGIN_PX = 0.3, 8
    PLAIN_SCAN_EVERY = 5

    def __init__(self, detector: TagDetector, wanted: set[int], full_scan_every: int = 10, margin: float = 1.0,
                 min_margin_px: int = 24, enabled: bool = True) -> None:
        self.detector, self.wanted = detector, set(wanted)
        self.full_scan_every, self.margin, self.min_margin_px = int(full_scan_every), float(margin), min_margin_px
        self.enabled = enabled
        self._prev: list[TagDetection] = []
        self._since_full = 0
        self._misses = self._skip = 0
        self.full_scans = 0
        self.plain_scans = 0
        c = detector.config
        self._finder = (TagDetector(replace(c, quad_sigma=self.FIND_SIGMA_PX))
                        if enabled and c.quad_sigma < self.FIND_SIGMA_PX else None)
        self._plain_ids: set[int] = set(wanted)   # what the last plain full scan found (at first: everything)
        self._plain_due = 0

    def _windows(self, shape, dets, margin: float, min_margin_px: int) -> list[tuple[int, int, int, int]]:
        h, w = shape[:2]
        boxes = []
        for d in dets:
            lo, hi = d.corners_px.min(0), d.corners_px.max(0)
            m = max(margin * float(np.max(hi - lo)), min_margin_px)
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

    def _read_windows(self, gray, dets, margin: float, min_margin_px: int) -> list[TagDetection]:
        out = []
        for x0, y0, x1, y1 in self._windows(gray.shape, dets, margin, min_margin_px):
            off = np.array([x0, y0], float)
            for d in self.detector.detect(np.ascontiguousarray(gray[y0:y1, x0:x1])):
                out.append(TagDetection(d.tag_id, d.corners_px + off, d.center_px + off, d.decision_margin,
                                        d.hamming))
        return out

    def _full(self, gray) -> list[TagDetection]:
        self._since_full = 0
        self.full_scans += 1
        if self._finder is not None:
            found = [d for d in self._finder.detect(gray) if d.tag_id in self.wanted]
            ids = {d.tag_id for d in found}
            every = ids >= self.wanted   # every rig tag found: nothing a plain scan could add
            if ids and (every or (ids >= self._plain_ids and self._plain_due > 0)):
                dets = self._read_windows(gray, found, self.FIND_MARGIN, self.FIND_MIN_MARGIN_PX)
                if {d.tag_id for d in dets} >= ids:
                    if not every:
                        self._plain_due -= 1
                    return dets
        self.plain_scans += 1
        dets = self.detector.detect(gray)
        self._plain_ids = {d.tag_id for d in dets if d.tag_id in self.wanted}
        self._plain_due = self.PLAIN_SCAN_EVERY - 1
        return dets

    def detect(self, gray: np.ndarray) -> list[TagDetection]:
        """Detections (OpenCV pixel convention, whole-image coordinates) in a gray uint8 image."""
        self._since_full += 1
        if not self.enabled or not self._prev or self._since_full >= self.full_scan_every or self._skip > 0:
            self._skip = max(self._skip - 1, 0)
            dets = self._full(gray)
        else:
            dets = self._read_windows(gray, self._prev, self.margin, self.min_margin_px)
            if {d.tag_id for d in self._prev} - {d.tag_id for d in dets}:
                self._misses += 1
                self._skip = min(2 ** self._misses - 1, self.full_scan_every)
                dets = self._full(gray)
            else:
                self._misses = 0
        self._prev = [d for d in dets if d.tag_id in self.wanted]
        return sorted(dets, key=lambda t: (t.tag_id, t.center_px[0], t.center_px[1]))


@dataclass
class TrackSummary:
    """Counts over a run: frames, frames with an image, per-link frames with a top-level value, measured frames
    (pair or single), pairs, statuses, tags seen."""

    frames: int = 0
    frames_with_image: int = 0
    link_reported: dict = field(default_factory=dict)
    link_measured: dict = field(default_factory=dict)
    link_pair: dict = field(default_factory=dict)
    link_status: dict = field(default_factory=dict)
    tag_frames: dict = field(default_factory=dict)
    seconds: float = 0.0
    bad_frames: list = field(default_factory=list)

    def to_dict(self, rig: Rig | None = None) -> dict:
        n = max(self.frames_with_image, 1)
        out = {
            "frames": self.frames, "frames_with_image": self.frames_with_image,
            "reported_rate": {k: v / max(self.frames, 1) for k, v in self.link_reported.items()},
            "detection_rate": {k: v / n for k, v in self.link_measured.items()},
            "pair_rate": {k: v / n for k, v in self.link_pair.items()},
            "status_counts": self.link_status,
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
                 detector: TagDetector | None = None, filter_kind: str | None = None, clock: str = "stream") -> None:
        if filter_kind not in (None, "kalman", "none"):
            raise InputError(f"filter: must be kalman or none, got {filter_kind!r}")
        if clock not in ("stream", "epoch"):
            raise InputError(f"clock: must be stream or epoch, got {clock!r}")
        self.rig, self.method, self.ground, self.clock = rig, method, ground, clock
        # measure_links checks the method and the intrinsics up front, before the first frame.
        measure_links([], rig, method)
        self.detector = detector or TagDetector(rig.detector)
        spec = rig.spec.detector
        self.roi = RoiDetector(self.detector, set(rig.tag_ids), spec.full_scan_every_frames,
                               enabled=spec.roi_tracking)
        f = rig.filter
        self.filter_kind = filter_kind or f.kind
        self.filters = {name: AngleFilter(np.radians(f.accel_sigma_deg_s2), f.gate_sigma, np.radians(f.gate_min_deg),
                                          f.max_gap_s, f.reset_after_frames, enabled=self.filter_kind == "kalman")
                        for name in rig.links}
        self.offsets = {name: rig.offset_rad(name) for name in rig.links}
        self.summary = TrackSummary(link_reported=dict.fromkeys(rig.links, 0),
                                    link_measured=dict.fromkeys(rig.links, 0), link_pair=dict.fromkeys(rig.links, 0),
                                    link_status={n: {} for n in rig.links})
        self._normal = None
        self.last_detections: list[TagDetection] = []
        self.last_angles: FrameAngles | None = None

    def measurement_quality(self, la) -> tuple[float, bool]:
        """The measurement's own std (rad) and whether it is precise (see ``filter.precise_*`` in the rig).

        A pair's std is the rig's ``pair_sigma_deg`` combined with half its corner-line spread (planar) or a
        tenth of its two tags' normal disagreement (pnp), scaled up when a decode is weaker than
        ``precise_margin``; a single tag's is ``single_sigma_deg``, likewise scaled (precise on margin and
        reprojection alone).
        """
        f = self.rig.filter
        weak = max(1.0, f.precise_margin / max(la.margin_min, 1e-3))
        if la.quality == "none":
            return np.radians(f.single_sigma_deg), False
        if la.quality != "pair":
            # One tag: precise when strongly decoded and (pnp) reprojecting well; its larger sigma widens its gate.
            precise = la.margin_min >= f.precise_margin and (
                la.reproj_px is None or la.reproj_px <= f.precise_reproj_px)
            return np.radians(f.single_sigma_deg) * weak, bool(precise)
        agree = la.agreement_rad or 0.0
        sigma = np.sqrt(np.radians(f.pair_sigma_deg) ** 2 + (la.spread_rad / 2) ** 2 + (agree / 10) ** 2) * weak
        precise = (la.margin_min >= f.precise_margin and la.spread_rad <= np.radians(f.precise_spread_deg)
                   and (la.reproj_px is None or la.reproj_px <= f.precise_reproj_px)
                   and agree <= np.radians(f.precise_agreement_deg))
        return float(sigma), bool(precise)

    def _empty(self, rec: dict, reason: str) -> dict:
        est = {}
        for name in self.rig.links:
            step = self.filters[name].step(rec["t_s"], None, 1.0)
            self._top(rec, name, step, "lost" if step.angle_rad is None else "predicted")
            est[name] = step.angle_rad
        rec.update(quality="none", reason=reason, error=reason, links={}, tags=[], horizon=None)
        rec.update(self._kinematics(est))
        return rec

    def _top(self, rec: dict, name: str, step, status: str) -> None:
        rec[f"{name}_abs_deg"] = None if step.angle_rad is None else float(np.degrees(step.angle_rad))
        rec[f"{name}_status"] = status
        s = self.summary
        s.link_reported[name] += rec[f"{name}_abs_deg"] is not None
        s.link_status[name][status] = s.link_status[name].get(status, 0) + 1

    def process(self, frame: Frame) -> dict:
        t0 = time.perf_counter()
        s = self.summary
        s.frames += 1
        rec: dict = {"frame": frame.index, "t_s": frame.t_s, "clock": self.clock}
        if frame.image is None:
            s.bad_frames.append(frame.index)
            self._empty(rec, frame.error or "no image")
            self._finish(rec)
            self.last_detections, self.last_angles = [], None
            s.seconds += time.perf_counter() - t0
            return rec
        gray = to_gray(frame.image)
        problem = self.detector.image_problem(gray.shape)
        if problem:
            s.bad_frames.append(frame.index)
            self._empty(rec, problem)
            self._finish(rec)
            self.last_detections, self.last_angles = [], None
            s.seconds += time.perf_counter() - t0
            return rec
        s.frames_with_image += 1
        dets = self.roi.detect(gray)
        wanted = self.rig.tag_ids
        for d in dets:
            if d.tag_id in wanted:
                s.tag_frames[d.tag_id] = s.tag_frames.get(d.tag_id, 0) + 1
        fa = measure_links(dets, self.rig, self.method, self._normal)
        if fa.poses.get("normal") is not None:
            self._normal = fa.poses["normal"]
        links, estimates, statuses, reasons = {}, {}, [], []
        for name, la in fa.links.items():
            sigma, precise = self.measurement_quality(la)
            z = None if la.angle_rad is None else la.angle_rad + self.offsets[name]
            step = self.filters[name].step(frame.t_s, z, sigma, precise)
            if la.quality != "none":
                s.link_measured[name] += 1
                s.link_pair[name] += la.quality == "pair"
            if step.status in ("measured", "reset"):
                status = "measured" if la.quality == "pair" else "single"
            elif step.status == "reacquired":
                status = "reacquired"
            elif step.angle_rad is not None:
                status = "predicted"
            else:
                status = "lost"
            self._top(rec, name, step, status)
            if status == "lost":
                reasons.append(f"{name}: {la.reason or 'not measured'}")
            estimates[name] = step.angle_rad
            statuses.append(status)
            links[name] = {
                "raw_deg": None if z is None else float(np.degrees(z)),
                "estimate_deg": None if step.angle_rad is None else float(np.degrees(step.angle_rad)),
                "rate_deg_s": None if step.rate_rad_s is None else float(np.degrees(step.rate_rad_s)),
                "sigma_deg": None if step.sigma_rad is None else float(np.degrees(step.sigma_rad)),
                "measured": la.quality, "precise": precise, "filter": step.status, "tags": list(la.tags),
                "spread_deg": float(np.degrees(la.spread_rad)),
                "decision_margin_min": round(la.margin_min, 1),
                "reproj_px": None if la.reproj_px is None else round(la.reproj_px, 4),
                "agreement_deg": None if la.agreement_rad is None else round(float(np.degrees(la.agreement_rad)), 4),
                "reason": la.reason or None,
            }
        good = ("measured", "reacquired")
        quality = "good" if all(q in good and links[n]["measured"] == "pair" for q, n in zip(statuses, links,
                                                                                              strict=True)) else (
            "none" if all(q in ("lost", "predicted") for q in statuses) else "degraded")
        tags = []
        for d in dets:
            if d.tag_id in wanted:
                pose = fa.poses.get(d.tag_id)
                tags.append({"id": d.tag_id, "center_px": d.center_px.round(2).tolist(),
                             "decision_margin": round(d.decision_margin, 1),
                             "reproj_px": None if pose is None else round(pose.reproj_px, 4)})
        rec.update(quality=quality, reason="; ".join(reasons) or None, links=links, horizon=fa.horizon, tags=tags)
        rec.update(self._kinematics(estimates))
        self._finish(rec)
        self.last_detections, self.last_angles = dets, fa
        s.seconds += time.perf_counter() - t0
        return rec

    def _finish(self, rec: dict) -> None:
        """The relative joint angles from the absolute ones (contract v2)."""
        b, st, bu = (rec.get(f"{n}_abs_deg") for n in ("boom", "stick", "bucket"))
        rec["stick_rel_deg"] = None if b is None or st is None else st - b
        rec["bucket_rel_deg"] = None if st is None or bu is None else bu - st
        for n in ("stick", "bucket"):
            rec.setdefault(f"{n}_abs_deg", None)
            rec.setdefault(f"{n}_status", "lost" if n not in self.rig.links else rec.get(f"{n}_status"))

    def _kinematics(self, est: dict) -> dict:
        g = self.rig.machine
        none = {"pins_m": None, "tip_point": None, "tip_frame": None, "tip_m": None, "tip_height_m": None,
                "tip_depth_m": None}
        if g is None or est.get("boom") is None or est.get("stick") is None:
            return none
        bucket = est.get("bucket") if "bucket" in self.rig.links else None
        if "bucket" in self.rig.links and bucket is None:
            return none
        pins, tip = pins_from_inclinations(g, est["boom"], est["stick"], bucket)
        z = pins[tip][2]
        ground = self.ground or GroundCalibration(0.0, 0.0, tip)
        return {"pins_m": {k: np.round(v, 4).tolist() for k, v in pins.items()}, "tip_point": tip,
                "tip_frame": "machine", "tip_m": np.round(pins[tip], 4).tolist(),
                "tip_height_m": round(z + ground.base_height_m, 4), "tip_depth_m": round(ground.depth_below_m(z), 4)}


def track_frames(frames: Iterable[Frame], tracker: MarkerTracker) -> Iterator[tuple[Frame, dict]]:
    """Yield (frame, record) for every frame of a source."""
    for frame in frames:
        yield frame, tracker.process(frame)
