"""The safety join over whole streams: machine records x worker records -> alert records."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator

import numpy as np

from sitepose.core.kinematics import MachineGeometry
from sitepose.errors import InputError
from sitepose.safety.alerts import AlertTracker, WorkerIndex, conditions
from sitepose.safety.records import V1Warner, classify, machine_states, worker_states
from sitepose.safety.site import SiteFile

__all__ = ["alert_stream"]


def alert_stream(machine_records: Iterable[dict], worker_records: Iterable[dict], site: SiteFile,
                 geometry_for: Callable[[str | None], MachineGeometry], warner: V1Warner,
                 world_from_machines: np.ndarray | None = None,
                 world_from_workers: np.ndarray | None = None, stats: dict | None = None) -> Iterator[dict]:
    """Alert records, in machine-stream order, for every machine update joined with the workers nearest in time.

    ``stats`` (a dict) receives counts: updates, machine states without a pose, workers joined, alerts.
    """
    stats = stats if stats is not None else {}
    stats.update(updates=0, no_pose=0, joined=0, alerts=0, unjoined=0)
    workers = WorkerIndex(w for r in worker_records for w in worker_states(r, world_from_workers))
    clocks = {w.clock for ws in workers._by.values() for w in ws}
    placements = {p.id: p for p in site.machines}
    tracker = AlertTracker()
    th = site.thresholds
    kind = None
    for n, rec in enumerate(machine_records):
        if "gap" in rec:
            continue
        kind = kind or classify(rec)
        if kind not in ("markers", "lidar", "keypoints"):
            raise InputError(f"machines: record {n}: not a markers, LiDAR or keypoints record "
                             f"(keys {sorted(rec)[:6]})")
        stats["updates"] += 1
        states = machine_states(rec, warner, geometry_for, placements, world_from_machines, kind)
        t_s = states[0].t_s if states else rec.get("t_s")
        clock = rec.get("clock")
        if clock is not None and clocks - {None} and clock not in clocks:
            theirs = sorted(clocks - {None})
            raise InputError(f"machines: record {n}: clock {clock!r} differs from the workers' {theirs}; "
                             "both streams need the same clock")
        near = list(workers.nearest(t_s, th.join_tolerance_s)) if t_s is not None else []
        stats["joined"] += len(near)
        stats["unjoined"] += int(not near)
        active = []
        for s in states:
            if s.q is None:
                stats["no_pose"] += 1
                continue
            active.extend(conditions(s, near, th, site.utilities))
        for a in tracker.step(t_s, clock, active):
            stats["alerts"] += 1
            yield a
