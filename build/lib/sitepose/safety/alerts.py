"""Site-safety alerts from a machine stream joined with a worker stream by time.

Four conditions, each checked at every machine update:

``swing_radius``  a worker joint horizontally within the machine's swing radius (the farthest of the arm's
                  current keypoints and the house's tail corner from the swing axis) plus ``swing_margin_m``;
``clearance``     a worker joint within ``clearance_m`` of any machine part's surface (warning; ``danger_m``:
                  danger), by :func:`sitepose.safety.proximity.proximity`;
``dig_depth``     the bucket tip deeper than ``dig_depth_m`` below the grade ``grade_z_m``;
``utility``       the bucket (its pin-to-tip segment, as a capsule of half the bucket width) within the utility's
                  clearance of a marked line (polyline with a radius) or box.

A condition gives an alert record when it starts (``event: start``), one per update while it holds
(``continue``) and one when it clears (``end``, severity ``clear``). Distances are closed form (no collision
library is needed for segments, capsules and boxes).
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from sitepose.safety.proximity import machine_shape, proximity
from sitepose.safety.records import MachineState, WorkerState
from sitepose.safety.site import Thresholds, Utility

__all__ = ["AlertTracker", "Condition", "WorkerIndex", "conditions", "swing_radius_m", "utility_distance_m"]


@dataclass(frozen=True)
class Condition:
    """One active hazard at one machine update."""

    kind: str
    severity: str
    distance_m: float
    threshold_m: float
    machine: MachineState
    worker: WorkerState | None = None
    utility: str | None = None
    detail: dict | None = None

    @property
    def key(self) -> tuple:
        return (self.machine.source, self.machine.machine_id, self.kind,
                self.worker.person if self.worker else None, self.utility)


def swing_radius_m(state: MachineState) -> float:
    """Horizontal reach (m) of the machine about its swing axis: the arm's farthest keypoint or the house tail."""
    if state.swing_radius_m is not None:
        return float(state.swing_radius_m)
    kp = state.keypoints_m()
    arm = float(np.max(np.hypot(*(kp[:, :2] - state.base_m[:2]).T))) + state.geometry.body.link_width_m / 2
    b = state.geometry.body
    return max(arm, 0.5 * float(np.hypot(b.house_length_m, b.house_width_m)))


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0, 1)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def utility_distance_m(a_m, b_m, radius_m: float, utility: Utility, samples: int = 33) -> float:
    """Clearance (m, <= 0 touching) between a capsule (segment a-b, radius) and a utility line or box.

    The capsule's axis is sampled at ``samples`` points (1/32 of the bucket length apart: far below any
    clearance used on site); the distance of each to the utility is closed form.
    """
    a, b = np.asarray(a_m, float), np.asarray(b_m, float)
    pts = a + np.linspace(0, 1, samples)[:, None] * (b - a)
    if utility.line_m is not None:
        line = np.asarray(utility.line_m, float)
        d = np.min([_point_segment(pts, line[k], line[k + 1]) for k in range(len(line) - 1)], axis=0)
        d = d - utility.radius_m
    else:
        lo, hi = np.asarray(utility.box_min_m, float), np.asarray(utility.box_max_m, float)
        c, h = (lo + hi) / 2, (hi - lo) / 2
        q = np.abs(pts - c) - h
        d = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
    return float(d.min() - radius_m)


def conditions(state: MachineState, workers: Iterable[WorkerState], thresholds: Thresholds,
               utilities: Iterable[Utility] = ()) -> list[Condition]:
    """Every hazard active at one machine state (empty for a state without a pose)."""
    if state.q is None:
        return []
    out = []
    th = thresholds
    shape = machine_shape(state.geometry, state.q, state.world_from_machine)
    reach = swing_radius_m(state)
    for w in workers:
        ok = np.all(np.isfinite(w.joints_m), axis=1)
        if not ok.any():
            continue
        horiz = np.hypot(*(w.joints_m[ok, :2] - state.base_m[:2]).T)
        k = int(np.argmin(horiz))
        if horiz[k] < reach + th.swing_margin_m:
            out.append(Condition("swing_radius", "warning", float(horiz[k]), reach + th.swing_margin_m, state, w,
                                 detail={"swing_radius_m": round(reach, 4)}))
        p = proximity(w.joints_m, shape, th.danger_m, th.clearance_m)
        if p.distance_m < th.clearance_m:
            out.append(Condition("clearance", "danger" if p.distance_m < th.danger_m else "warning",
                                 p.distance_m, th.clearance_m, state, w, detail={"part": p.part, "joint": p.joint}))
    kp = state.keypoints_m()
    if th.dig_depth_m is not None:
        depth = th.grade_z_m - float(kp[3, 2])
        if depth > th.dig_depth_m:
            out.append(Condition("dig_depth", "warning", depth, th.dig_depth_m, state,
                                 detail={"tip_m": np.round(kp[3], 4).tolist()}))
    r_bucket = state.geometry.body.bucket_width_m / 2
    for u in utilities:
        clear = u.clearance_m if u.clearance_m is not None else th.utility_clearance_m
        d = utility_distance_m(kp[2], kp[3], r_bucket, u)
        if d < clear:
            out.append(Condition("utility", "danger", d, clear, state, utility=u.name))
    return out


def _ref(rec: dict, source: str) -> dict:
    keys = ("t_s", "t_start_s", "t_end_s", "clock", "frame", "update", "person", "name")
    return {"source": source, **{k: rec[k] for k in keys if k in rec}}


class AlertTracker:
    """Turns the active conditions of successive updates into start / continue / end alert records."""

    def __init__(self) -> None:
        self._active: dict[tuple, Condition] = {}

    def step(self, t_s: float | None, clock: str | None, active: list[Condition]) -> list[dict]:
        now = {c.key: c for c in active}
        out = [self._record(c, "continue" if c.key in self._active else "start", t_s, clock) for c in active]
        for key, c in self._active.items():
            if key not in now:
                out.append(self._record(c, "end", t_s, clock))
        self._active = now
        return out

    @staticmethod
    def _record(c: Condition, event: str, t_s, clock) -> dict:
        return {"alert": c.kind, "event": event, "severity": "clear" if event == "end" else c.severity,
                "t_s": t_s, "clock": clock, "machine": c.machine.machine_id,
                "distance_m": round(c.distance_m, 4), "threshold_m": round(c.threshold_m, 4),
                "worker": c.worker.person if c.worker else None, "utility": c.utility, **(c.detail or {}),
                "machine_record": _ref(c.machine.record, c.machine.source),
                "worker_record": _ref(c.worker.record, "workers") if c.worker else None, "reason": None}


class WorkerIndex:
    """Worker states by person, sorted by time, for the nearest-in-time join."""

    def __init__(self, workers: Iterable[WorkerState]) -> None:
        by: dict[str, list[WorkerState]] = {}
        for w in workers:
            if w.t_s is not None:
                by.setdefault(w.person, []).append(w)
        self._by = {p: sorted(v, key=lambda w: w.t_s) for p, v in by.items()}
        self._t = {p: [w.t_s for w in v] for p, v in self._by.items()}

    def add(self, w: WorkerState) -> None:
        if w.t_s is None:
            return
        ts = self._t.setdefault(w.person, [])
        i = bisect.bisect(ts, w.t_s)
        ts.insert(i, w.t_s)
        self._by.setdefault(w.person, []).insert(i, w)

    def nearest(self, t_s: float, tolerance_s: float) -> Iterator[WorkerState]:
        """Each person's record nearest ``t_s`` within ``tolerance_s`` (none for a person farther away)."""
        for p, ts in self._t.items():
            i = bisect.bisect_left(ts, t_s)
            best = min((j for j in (i - 1, i) if 0 <= j < len(ts)), key=lambda j: abs(ts[j] - t_s), default=None)
            if best is not None and abs(ts[best] - t_s) <= tolerance_s:
                yield self._by[p][best]
