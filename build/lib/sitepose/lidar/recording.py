"""A 3D recording of workspace updates as MCAP with Foxglove schemas (JSON encoding), for Foxglove Studio.

Per update: ``/lidar/points`` (foxglove.PointCloud: x, y, z and the segment class), and ``/lidar/scene``
(foxglove.SceneUpdate: each machine's fitted arm as a line strip, its end effector as a sphere, target boxes as
cubes, and the d1 segments). Needs the optional ``mcap`` package (pinned mcap==1.6.0 here).
"""

from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np

from sitepose.errors import InputError
from sitepose.lidar.excavator import keypoints_scan
from sitepose.lidar.machine_model import default_machine

__all__ = ["McapRecorder"]

_IDENTITY = {"position": {"x": 0, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}


def _stamp(t_s: float) -> dict:
    return {"sec": int(t_s), "nsec": round((t_s - int(t_s)) * 1e9)}


def _p(v) -> dict:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _colour(r, g, b, a=1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


class McapRecorder:
    """Write updates to ``path``; use as a context manager."""

    def __init__(self, path, frame_id: str = "scan", geometry=None) -> None:
        try:
            from mcap.writer import Writer
        except ImportError:
            raise InputError("recording: the mcap package is not installed (pip install mcap==1.6.0)") from None
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._w = Writer(self._file)
        self._w.start(profile="", library="sitepose")
        self.frame_id = frame_id
        self.geometry = geometry or default_machine()
        obj = json.dumps({"type": "object"}).encode()
        self._chan = {}
        for topic, schema in (("/lidar/points", "foxglove.PointCloud"), ("/lidar/scene", "foxglove.SceneUpdate")):
            sid = self._w.register_schema(name=schema, encoding="jsonschema", data=obj)
            self._chan[topic] = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid)

    def _write(self, topic: str, t_s: float, msg: dict) -> None:
        ns = int(t_s * 1e9)
        self._w.add_message(self._chan[topic], log_time=ns, publish_time=ns, data=json.dumps(msg).encode())

    def add(self, t_s: float, points_m, result, max_points: int = 200_000) -> None:
        """One update: the cloud with its segments, and the scene entities of ``result`` (a WorkspaceUpdate)."""
        p = np.asarray(points_m, np.float32)[:, :3]
        seg = result.point_segments if result.point_segments is not None else np.zeros(len(p), np.int8)
        keep = np.flatnonzero(np.isfinite(p).all(1))
        if len(keep) > max_points:
            keep = keep[np.linspace(0, len(keep) - 1, max_points).astype(int)]
        rec = np.zeros(len(keep), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("segment", "<f4")])
        rec["x"], rec["y"], rec["z"] = p[keep].T
        rec["segment"] = seg[keep]
        self._write("/lidar/points", t_s, {
            "timestamp": _stamp(t_s), "frame_id": self.frame_id, "pose": _IDENTITY, "point_stride": 16,
            "fields": [{"name": n, "offset": 4 * i, "type": 7} for i, n in enumerate(("x", "y", "z", "segment"))],
            "data": base64.b64encode(rec.tobytes()).decode()})
        entities = []
        planes = (result.clusters or {}).get("planes", [])
        for k, (i, e) in enumerate(result.excavators):
            normal, offset = planes[k] if k < len(planes) else (result.ground.normal, result.ground.offset_m)
            kp = keypoints_scan(e, self.geometry, normal, offset)
            entities.append({
                "timestamp": _stamp(t_s), "frame_id": self.frame_id, "id": f"excavator_{i}", "lifetime": _stamp(0),
                "frame_locked": False, "metadata": [{"key": "tool", "value": e.tool}],
                "lines": [{"type": 0, "pose": _IDENTITY, "thickness": 0.08, "scale_invariant": False,
                           "points": [_p(v) for v in kp], "color": _colour(0.1, 0.1, 0.6), "colors": [],
                           "indices": []}],
                "spheres": [{"pose": {"position": _p(e.end_effector_m), "orientation": _IDENTITY["orientation"]},
                             "size": _p([0.25, 0.25, 0.25]), "color": _colour(1, 0, 1)}]})
        for j, t in result.targets:
            a = np.radians(t.yaw_deg) / 2
            entities.append({
                "timestamp": _stamp(t_s), "frame_id": self.frame_id, "id": f"target_{j}", "lifetime": _stamp(0),
                "frame_locked": False, "metadata": [],
                "cubes": [{"pose": {"position": _p(t.centroid_m),
                                    "orientation": {"x": 0, "y": 0, "z": float(np.sin(a)), "w": float(np.cos(a))}},
                           "size": _p(t.size_m), "color": _colour(0.9, 0.2, 0.2, 0.5)}]})
        ex = dict(result.excavators)
        tg = dict(result.targets)
        lines = [{"type": 1, "pose": _IDENTITY, "thickness": 0.03, "scale_invariant": False,
                  "points": [_p(ex[d["excavator"]].end_effector_m), _p(tg[d["target"]].centroid_m)],
                  "color": _colour(1, 0, 1, 0.8), "colors": [], "indices": []}
                 for d in result.distances if d.get("target") is not None and d["excavator"] in ex
                 and d["target"] in tg and d["d1_m"] is not None and d["d1_m"] < 5]
        if lines:
            entities.append({"timestamp": _stamp(t_s), "frame_id": self.frame_id, "id": "d1", "lifetime": _stamp(0),
                             "frame_locked": False, "metadata": [], "lines": lines})
        self._write("/lidar/scene", t_s, {"deletions": [{"timestamp": _stamp(t_s), "type": 1, "id": ""}],
                                          "entities": entities})

    def close(self) -> None:
        self._w.finish()
        self._file.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
