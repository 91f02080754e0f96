"""Readers of the stages' records: machines (markers, LiDAR, keypoints) and workers, contract v2 with v1 names.

Each machine record becomes a list of :class:`MachineState` (one per machine it holds): the machine's base on
the ground, track heading and joint vector ``q`` (swing relative to the tracks, boom, stick and bucket relative
angles, rad) in the world frame, from which every shape follows by the shared kinematics. A v1 name is read as
its v2 name with one warning per file (docs/contracts.md).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sitepose.core.kinematics import MachineGeometry, forward_kinematics
from sitepose.core.skeleton import JOINTS
from sitepose.core.transforms import RigidTransform
from sitepose.errors import InputError

__all__ = ["MachineState", "V1Warner", "WorkerState", "classify", "machine_states", "read_records",
           "worker_states"]

# v1 -> v2 by stage (contract v2, "One name per quantity").
V1_NAMES = {
    "markers": {"boom_deg": "boom_abs_deg", "stick_deg": "stick_abs_deg", "bucket_deg": "bucket_abs_deg"},
    "lidar": {"boom_deg": "boom_abs_deg", "arm_deg": "stick_rel_deg", "bucket_deg": "bucket_rel_deg",
              "end_effector_m": "tip_m"},
    "keypoints": {"boom_deg": "boom_abs_deg", "stick_deg": "stick_rel_deg", "bucket_deg": "bucket_rel_deg"},
}


class V1Warner:
    """Maps v1 names to v2 and warns once per (file, name) on stderr (or into ``sink``, a list)."""

    def __init__(self, source: str, sink: list | None = None) -> None:
        self.source = source
        self.sink = sink
        self._seen: set[str] = set()

    def v2(self, rec: dict, kind: str) -> dict:
        table = V1_NAMES.get(kind, {})
        out = dict(rec)
        for old, new in table.items():
            if old in rec and new not in rec:
                out[new] = out.pop(old)
                if old not in self._seen:
                    self._seen.add(old)
                    msg = f"warning: {self.source}: {old!r} is a v1 name; read as {new!r}"
                    if self.sink is not None:
                        self.sink.append(msg)
                    else:
                        print(msg, file=sys.stderr)
        return out


def classify(rec: dict) -> str | None:
    """The stage that wrote a record: markers, lidar, keypoints, workers or alerts (None: not recognised)."""
    if "alert" in rec:
        return "alerts"
    if "excavators" in rec:
        return "lidar"
    if "machines" in rec:
        return "keypoints"
    if "reba" in rec or "xyz_m" in rec or "person" in rec:
        return "workers"
    if "links" in rec or "boom_abs_deg" in rec or "boom_deg" in rec or "pins_m" in rec:
        return "markers"
    return None


def read_records(path: str | Path) -> list[dict]:
    """Records of a JSONL stream or of a JSON document (``{"updates": [...]}``, a list, or one record).

    A torn last line (a writer killed mid-line) is skipped; a malformed line elsewhere is an InputError naming it.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read: {exc}") from None
    if path.suffix.lower() == ".json":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: not valid JSON at line {exc.lineno}") from None
        if isinstance(doc, dict) and isinstance(doc.get("updates"), list):
            return doc["updates"]
        return doc if isinstance(doc, list) else [doc]
    lines = text.split("\n")
    out = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            if i >= len(lines) - 2 and not text.endswith("\n"):
                break  # torn last line
            raise InputError(f"{path}: line {i + 1}: not valid JSON") from None
        if not isinstance(rec, dict):
            raise InputError(f"{path}: line {i + 1}: expected a JSON object, got {type(rec).__name__}")
        out.append(rec)
    return out


def _rz(yaw_rad: float) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class MachineState:
    """One machine at one time, world frame; ``reason`` says why it has no pose (then ``q`` is None)."""

    source: str
    machine_id: str
    t_s: float | None
    clock: str | None
    geometry: MachineGeometry
    base_m: np.ndarray
    track_yaw_rad: float
    q: np.ndarray | None
    record: dict = field(repr=False)
    reason: str | None = None
    swing_radius_m: float | None = None

    @property
    def world_from_machine(self) -> RigidTransform:
        return RigidTransform(_rz(self.track_yaw_rad), np.asarray(self.base_m, float), "world", "machine")

    def keypoints_m(self) -> np.ndarray:
        """Boom foot, boom-stick, stick-bucket pins and bucket tip (4, 3), world frame (computed once)."""
        kp = self.__dict__.get("_kp")
        if kp is None:  # the rotation is built here, not through RigidTransform's checks: this runs per record
            kp = forward_kinematics(self.geometry, self.q) @ _rz(self.track_yaw_rad).T + np.asarray(self.base_m, float)
            object.__setattr__(self, "_kp", kp)
        return kp

    def angles_deg(self) -> dict:
        """Contract-v2 arm angles of this state."""
        if self.q is None:
            return {}
        boom, stick_rel, bucket_rel = np.degrees(self.q[1:])
        return {"swing_deg": float(np.degrees(self.q[0] + self.track_yaw_rad)), "boom_abs_deg": float(boom),
                "stick_abs_deg": float(boom + stick_rel), "bucket_abs_deg": float(boom + stick_rel + bucket_rel),
                "stick_rel_deg": float(stick_rel), "bucket_rel_deg": float(bucket_rel)}


def _num(v) -> float | None:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v) else None


def machine_states(rec: dict, warner: V1Warner, geometry_for, placements: dict | None = None,
                   world_from_source: np.ndarray | None = None, kind: str | None = None) -> list[MachineState]:
    """Every machine of one record as world-frame states.

    Parameters
    ----------
    rec : a record of ``markers track``, ``scan process`` (one update) or ``keypoints predict``.
    geometry_for : callable (machine name or None, stage kind) -> MachineGeometry (None: the stage's default).
    placements : ``{id: MachinePlacement}`` for marker records (angles only); the first is used by default.
    world_from_source : 4x4 applied to LiDAR and keypoint positions (identity when None).
    """
    kind = kind or classify(rec)
    t_s, clock = _num(rec.get("t_s", rec.get("t_start_s"))), rec.get("clock")
    w = np.eye(4) if world_from_source is None else np.asarray(world_from_source, float)
    yaw_w = float(np.arctan2(w[1, 0], w[0, 0]))

    def to_world(p):
        return w[:3, :3] @ np.asarray(p, float) + w[:3, 3]

    out = []
    if kind == "markers":
        r = warner.v2(rec, "markers")
        places = placements or {}
        pl = next(iter(places.values()), None)
        geom = geometry_for(pl.machine if pl else None, "markers")
        base = np.asarray(pl.base_m if pl else [0.0, 0, 0], float)
        yaw = np.radians(pl.heading_deg) if pl else 0.0
        swing = np.radians(pl.swing_deg) if pl else 0.0
        a = [_num(r.get(k)) for k in ("boom_abs_deg", "stick_abs_deg", "bucket_abs_deg")]
        if a[2] is None and a[1] is not None:  # bucket unmeasured: carried at the stick's inclination
            links = r.get("links") or {}
            a[2] = _num((links.get("bucket") or {}).get("estimate_deg"))
        reason = rec.get("reason") or (None if None not in a else
                                       "no angle for " + ", ".join(n for n, v in zip(("boom", "stick", "bucket"), a)
                                                                   if v is None))
        q = None if reason else np.array([swing, *np.radians([a[0], a[1] - a[0], a[2] - a[1]])])
        out.append(MachineState("markers", pl.id if pl else "machine", t_s, clock, geom, base, float(yaw), q, rec,
                                reason, pl.swing_radius_m if pl else None))
    elif kind == "lidar":
        for e in rec.get("excavators") or []:
            e2 = warner.v2(e, "lidar")
            vals = [_num(e2.get(k)) for k in ("swing_deg", "track_yaw_deg", "boom_abs_deg", "stick_rel_deg",
                                              "bucket_rel_deg")]
            base = e2.get("base_m")
            reason = e2.get("reason") or (None if None not in vals and base and None not in base
                                          else "no pose in the record")
            geom = geometry_for(e2.get("machine"), "lidar")
            if reason:
                out.append(MachineState("lidar", str(e2.get("id", len(out))), t_s, clock, geom, np.zeros(3), 0.0,
                                        None, rec, reason))
                continue
            swing, track, boom, stick, bucket = np.radians(vals)
            out.append(MachineState("lidar", str(e2.get("id", len(out))), t_s, clock, geom, to_world(base),
                                    float(track + yaw_w), np.array([swing - track, boom, stick, bucket]), rec))
    elif kind == "keypoints":
        for i, m in enumerate(rec.get("machines") or []):
            fit = warner.v2(m.get("fit") or {}, "keypoints")
            vals = [_num(fit.get(k)) for k in ("heading_deg", "boom_abs_deg", "stick_rel_deg", "bucket_rel_deg")]
            pos = fit.get("position_m")
            geom = geometry_for(None, "keypoints")
            if fit.get("reason") or None in vals or not pos or fit.get("success") is False:
                out.append(MachineState("keypoints", str(i), t_s, clock, geom, np.zeros(3), 0.0, None, rec,
                                        fit.get("reason") or "no 3D fit (keypoints predict --camera)"))
                continue
            h, boom, stick, bucket = np.radians(vals)
            out.append(MachineState("keypoints", str(i), t_s, clock, geom, to_world(pos), float(yaw_w),
                                    np.array([h, boom, stick, bucket]), rec))
    return out


@dataclass(frozen=True)
class WorkerState:
    """One worker's 18 joints (18, 3) world frame (NaN where not observed) at one time."""

    person: str
    t_s: float | None
    clock: str | None
    joints_m: np.ndarray
    record: dict = field(repr=False)


def worker_states(rec: dict, world_from_source: np.ndarray | None = None) -> list[WorkerState]:
    """Workers of one ``ergo video`` record (``xyz_m``, one person a line); records without joints give none."""
    xyz = rec.get("xyz_m")
    if xyz is None:
        return []
    j = np.array([[np.nan if v is None else v for v in row] for row in xyz], float)
    if j.shape != (len(JOINTS), 3):
        raise InputError(f"xyz_m: expected 18 joints x 3, got {j.shape}")
    if world_from_source is not None:
        w = np.asarray(world_from_source, float)
        j = j @ w[:3, :3].T + w[:3, 3]
    return [WorkerState(str(rec.get("person", 0)), _num(rec.get("t_s")), rec.get("clock"), j, rec)]
