"""Stage records -> the page's messages (pure functions on dicts and arrays).

Message types: ``arm`` (one machine's contract-v2 angles and tip, with the tip's 1-sigma where the stage gives one),
``scene`` (3D: machines' links, targets, d1/d2/d3 segments, workers' skeletons), ``points`` (a decimated cloud; its
float32 xyz and uint8 rgb follow as a binary frame), ``worker`` (REBA/RULA band and worst body part), ``alert`` (a
``sitepose safety`` record) and ``camera`` (the newest overlay image of a source). Records follow output contract
v2; v1 names are read with one warning.
"""

from __future__ import annotations

import numpy as np

from sitepose.core.skeleton import BONES
from sitepose.safety.records import MachineState, V1Warner, classify, machine_states, worker_states

__all__ = ["REBA_PARTS", "RULA_PARTS", "decimate", "messages_for", "points_message", "worst_part"]

# Part scores' maxima (REBA: Hignett & McAtamney 2000; RULA: McAtamney & Corlett 1993).
REBA_PARTS = {"trunk": 5, "neck": 3, "legs": 4, "upper_arm": 6, "lower_arm": 2, "wrist": 3}
RULA_PARTS = {"upper_arm": 6, "lower_arm": 3, "wrist": 4, "neck": 6, "trunk": 6, "legs": 2}
REBA_BANDS = ("negligible", "low", "medium", "high", "very high")


def worst_part(side: dict, maxima: dict) -> dict | None:
    """The body part whose score is the largest share of its maximum (ties: the first in ``maxima``)."""
    parts = [(side[k] / m, k) for k, m in maxima.items() if isinstance(side.get(k), int | float)]
    if not parts:
        return None
    _, name = max(parts, key=lambda p: p[0])
    return {"part": name, "score": side[name], "max": maxima[name]}


def _r(v, nd=4):
    if v is None:
        return None
    a = np.asarray(v, float)
    if not np.all(np.isfinite(a)):
        return None
    return np.round(a, nd).tolist() if a.ndim else round(float(a), nd)


def _arm(s: MachineState, source: str, rec: dict, tip_std_m=None) -> dict:
    msg = {"type": "arm", "source": source, "machine": s.machine_id, "t_s": s.t_s, "clock": s.clock,
           "reason": s.reason}
    if s.q is not None:
        kp = s.keypoints_m()
        msg.update({k: round(v, 3) for k, v in s.angles_deg().items()})
        msg["tip_m"] = _r(kp[3])
        msg["tip_height_m"] = _r(kp[3, 2] - s.base_m[2])
        if tip_std_m is not None:  # the tip's 1-sigma, the norm of the stage's per-axis std (LiDAR's tip_std_m)
            msg["tip_std_m"] = _r(np.linalg.norm(np.asarray(tip_std_m, float)), 3)
    for k in ("tip_height_m", "tip_depth_m"):  # a stage's own ground reference wins (markers' calibration)
        if rec.get(k) is not None:
            msg[k] = rec[k]
    if s.source == "markers":
        msg["quality"] = rec.get("quality")
    return msg


def messages_for(rec: dict, source: str, warner: V1Warner, geometry_for, placements=None, kind=None) -> list[dict]:
    """The page messages of one record of ``source`` (kind detected from the record when None)."""
    kind = kind or classify(rec)
    t_s = rec.get("t_s", rec.get("t_start_s"))
    if "gap" in rec:
        return [{"type": "gap", "source": source, "t_s": t_s, "reason": (rec["gap"] or {}).get("reason")}]
    if kind in ("markers", "lidar", "keypoints"):
        states = machine_states(rec, warner, geometry_for, placements, None, kind)
        # a LiDAR machine's state is named by its excavator's id, else its place in the record
        std = {str(e.get("id", i)): e.get("tip_std_m") for i, e in enumerate(rec.get("excavators") or [])
               if isinstance(e, dict)} if kind == "lidar" else {}
        out = [_arm(s, source, rec, std.get(s.machine_id)) for s in states]
        if kind == "lidar" and not states and rec.get("reason"):
            out.append({"type": "arm", "source": source, "machine": None, "t_s": t_s, "reason": rec["reason"]})
        machines = [{"id": f"{source}:{s.machine_id}", "links_m": _r(s.keypoints_m(), 3)}
                    for s in states if s.q is not None]
        scene = {"type": "scene", "source": source, "t_s": t_s, "machines": machines}
        if kind == "lidar":
            scene["targets"] = [{"id": t.get("id"), "centroid_m": t.get("centroid_m"), "size_m": t.get("size_m"),
                                 "yaw_deg": t.get("yaw_deg")} for t in rec.get("targets") or []]
            scene["distances"] = _distances(rec, states)
        if kind != "markers" or machines:
            out.append(scene)
        return out
    if kind == "workers":
        out = []
        msg = {"type": "worker", "source": source, "t_s": t_s, "person": rec.get("person"),
               "status": rec.get("status")}
        for method, maxima in (("reba", REBA_PARTS), ("rula", RULA_PARTS)):
            d = rec.get(method)
            if d:
                msg[method] = {"score": d.get("score"), "action_level": d.get("action_level"),
                               "risk": d.get("risk") or d.get("action"), "side": d.get("side"),
                               "worst": worst_part(d, maxima)}
        out.append(msg)
        for w in worker_states(rec) if rec.get("xyz_m") is not None else []:
            j = w.joints_m
            if np.isfinite(j).all(1).any():
                out.append({"type": "skeleton", "source": source, "t_s": t_s, "person": w.person,
                            "joints_m": [_r(p, 3) for p in j], "bones": BONES})
        return out
    if kind == "alerts":
        return [{"type": "alert", "source": source, **rec}]
    return [{"type": "unknown", "source": source, "t_s": t_s,
             "reason": f"record not recognised (keys {sorted(rec)[:6]})"}]


def _distances(rec: dict, states: list[MachineState]) -> list[dict]:
    """d1/d2/d3 with their segments where the record lets them be drawn (d1: tip to the target's centre)."""
    tips = {s.machine_id: s.keypoints_m()[3] for s in states if s.q is not None}
    targets = {str(t.get("id")): t for t in rec.get("targets") or []}
    out = []
    for d in rec.get("distances") or []:
        e = str(d.get("excavator"))
        t = targets.get(str(d.get("target")))
        seg = None
        if e in tips and t is not None and t.get("centroid_m") is not None:
            seg = [_r(tips[e], 3), _r(t["centroid_m"], 3)]
        out.append({"excavator": d.get("excavator"), "target": d.get("target"), "d1_m": d.get("d1_m"),
                    "d2_m": d.get("d2_m"), "d3_m": d.get("d3_m"), "segment_m": seg})
    return out


SEGMENT_RGB = np.array([[140, 110, 80], [160, 160, 160], [60, 60, 220], [240, 160, 0], [220, 40, 40],
                        [200, 200, 200]], np.uint8)


def decimate(points_m, max_points: int, colours=None) -> tuple[np.ndarray, np.ndarray | None]:
    """At most ``max_points`` finite points, an even stride through the cloud (keeps its scan order and density
    pattern; deterministic). Returns (points (n, 3) float32, colours (n, 3) uint8 or None)."""
    p = np.asarray(points_m, np.float32)[:, :3]
    keep = np.flatnonzero(np.isfinite(p).all(1))
    if len(keep) > max_points:
        keep = keep[np.linspace(0, len(keep) - 1, max_points).astype(np.int64)]
    c = None if colours is None else np.asarray(colours, np.uint8)[keep]
    return p[keep], c


def points_message(source: str, t_s, points_m, max_points: int, colours=None, segments=None) -> tuple[dict, bytes]:
    """A ``points`` message and its binary payload: the decimated cloud as little-endian float32 xyz (n, 3)
    followed by uint8 rgb (n, 3) (by segment if given, else by height). Sent as a binary WebSocket frame right
    after the message: no base64 to decode in the page."""
    n_total = len(points_m)
    if colours is None and segments is not None:
        colours = SEGMENT_RGB[np.clip(np.asarray(segments, int), 0, len(SEGMENT_RGB) - 1)]
    p, c = decimate(points_m, max_points, colours)
    if c is None:  # height colouring
        z = p[:, 2] if len(p) else np.zeros(0, np.float32)
        lo, hi = (np.percentile(z, [2, 98]) if len(z) else (0.0, 1.0))
        f = np.clip((z - lo) / max(hi - lo, 1e-6), 0, 1)
        c = np.stack([60 + 195 * f, 120 + 80 * (1 - np.abs(2 * f - 1)), 255 - 195 * f], 1).astype(np.uint8)
    payload = np.ascontiguousarray(p, "<f4").tobytes() + np.ascontiguousarray(c, np.uint8).tobytes()
    return {"type": "points", "source": source, "t_s": t_s, "n_total": int(n_total), "n": len(p),
            "bytes": len(payload)}, payload
