"""The view's sources: outputs followed live, files replayed (real speed or stepped), stage commands run as
subprocesses, and the safety join run on the live machine and worker streams."""

from __future__ import annotations

import asyncio
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sitepose.errors import InputError
from sitepose.safety.alerts import AlertTracker, WorkerIndex, conditions
from sitepose.safety.records import V1Warner, classify, machine_states, read_records, worker_states
from sitepose.safety.site import SiteFile
from sitepose.view.follow import CLOUD_SUFFIXES, IMAGE_SUFFIXES, FolderFollower, follower_for
from sitepose.view.hub import Hub
from sitepose.view.messages import messages_for, points_message

__all__ = ["Feed", "SourceSpec", "read_cloud", "read_mcap"]

POLL_S = 0.02


@dataclass
class SourceSpec:
    """One source: a stream file (``out``), an optional cloud folder (``points``) and image folder (``frames``)."""

    name: str
    out: str | None
    kind: str | None = None
    points: str | None = None
    frames: str | None = None
    command: list[str] | None = None
    machine: str | None = None
    replay: bool | None = None  # None: as the runner says
    cwd: str | None = None  # the command's working folder
    frame_path: Path | None = field(default=None, repr=False)


def read_cloud(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Points (N, 3) and colours (N, 3) uint8 or None of one cloud file.

    sitepose's own segmented PLY (binary, x y z red green blue segment) is read here directly with numpy, which is
    faster than a general reader; anything else goes through :func:`sitepose.lidar.io.read_points`.
    """
    if path.suffix.lower() == ".ply":
        with open(path, "rb") as fh:
            head = fh.read(1024)
        end = head.find(b"end_header\n")
        if head.startswith(b"ply\nformat binary_little_endian") and end > 0 and b"property uchar segment" in head:
            n = int(head.split(b"element vertex ")[1].split(b"\n")[0])
            dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1"),
                           ("s", "u1")])
            rec = np.fromfile(path, dtype=dt, count=n, offset=end + len(b"end_header\n"))
            return np.stack([rec["x"], rec["y"], rec["z"]], 1), np.stack([rec["r"], rec["g"], rec["b"]], 1)
    from sitepose.lidar.io import read_points

    return np.asarray(read_points(path))[:, :3], None


def read_mcap(path: Path, source: str, max_points: int) -> list:
    """Messages of a sitepose MCAP recording (``scan process --record``): its clouds (message, payload pairs)
    and scene entities."""
    import base64

    try:
        from mcap.reader import make_reader
    except ImportError:
        raise InputError(f"{path}: reading MCAP needs the mcap package (pip install mcap)") from None
    out = []
    try:
        with open(path, "rb") as fh:
            for _schema, channel, message in make_reader(fh).iter_messages():
                msg = json.loads(message.data)
                t_s = message.log_time / 1e9
                if channel.topic == "/lidar/points":
                    raw = np.frombuffer(base64.b64decode(msg["data"]), "<f4").reshape(-1, 4)
                    out.append(points_message(source, t_s, raw[:, :3], max_points, segments=raw[:, 3]))
                elif channel.topic == "/lidar/scene":
                    out.append(_scene_from_entities(msg.get("entities") or [], source, t_s))
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{path}: cannot read as MCAP ({type(exc).__name__}: {exc})") from None
    return out


def _xyz(p: dict) -> list[float]:
    return [p["x"], p["y"], p["z"]]


def _scene_from_entities(entities: list, source: str, t_s: float) -> dict:
    machines, targets, dists = [], [], []
    for e in entities:
        eid = e.get("id", "")
        if eid.startswith("excavator_"):
            pts = (e.get("lines") or [{}])[0].get("points") or []
            machines.append({"id": f"{source}:{eid[10:]}", "links_m": [_xyz(p) for p in pts]})
        elif eid.startswith("target_"):
            for c in e.get("cubes") or []:
                o = c["pose"]["orientation"]
                targets.append({"id": eid[7:], "centroid_m": _xyz(c["pose"]["position"]), "size_m": _xyz(c["size"]),
                                "yaw_deg": float(np.degrees(2 * np.arctan2(o["z"], o["w"])))})
        elif eid == "d1":
            for ln in e.get("lines") or []:
                a, b = (np.array(_xyz(p)) for p in ln["points"])
                dists.append({"d1_m": round(float(np.linalg.norm(b - a)), 3), "d2_m": None, "d3_m": None,
                              "segment_m": [a.tolist(), b.tolist()]})
    return {"type": "scene", "source": source, "t_s": t_s, "machines": machines, "targets": targets,
            "distances": dists}


class Feed:
    """Turns records of the sources into hub messages, and runs the live safety join when the site asks."""

    def __init__(self, hub: Hub, site: SiteFile, geometry_for, max_points: int = 30000,
                 live_safety: bool = True) -> None:
        self.hub = hub
        self.site = site
        self.geometry_for = geometry_for
        self.max_points = max_points
        self.placements = {p.id: p for p in site.machines}
        self.warnings: list[str] | None = None  # None: to stderr
        self._warners: dict[str, V1Warner] = {}
        self.live_safety = live_safety
        self._workers = WorkerIndex([])
        self._trackers: dict[str, AlertTracker] = {}
        self.step_event = asyncio.Event()
        self.paused = False
        self._busy: dict[str, bool] = {}
        self._bg: set[asyncio.Task] = set()

    def _spawn(self, coro, busy_key: str | None = None) -> None:
        if busy_key is not None:
            self._busy[busy_key] = True
        task = asyncio.create_task(coro)
        self._bg.add(task)

        def done(t):
            self._bg.discard(t)
            if busy_key is not None:
                self._busy[busy_key] = False

        task.add_done_callback(done)

    def warner(self, name: str) -> V1Warner:
        """One v1-name warner per source: each v1 name warns once on stderr (``warnings`` in tests)."""
        if name not in self._warners:
            self._warners[name] = V1Warner(name, self.warnings)
        return self._warners[name]

    def record(self, spec: SourceSpec, rec: dict) -> None:
        """Publish one record of ``spec`` (a bad record is counted as that source's failure, never raised)."""
        h = self.hub.source(spec.name, spec.kind)
        try:
            kind = spec.kind or classify(rec)
            if spec.kind is None and kind:
                spec.kind = h.kind = kind
            msgs = messages_for(rec, spec.name, self.warner(spec.name), self.geometry_for, self.placements, kind)
        except (InputError, KeyError, TypeError, ValueError) as exc:
            h.fail(f"bad record: {exc}")
            return
        reason = rec.get("reason") or rec.get("error") or (rec.get("gap") or {}).get("reason")
        if not reason:
            reason = next((m.get("reason") for m in msgs if m.get("reason")), None)
        h.seen(rec.get("t_s", rec.get("t_start_s")), reason)
        for m in msgs:
            self.hub.publish(m)
        if self.live_safety:
            self._safety(spec, rec, kind)

    def _safety(self, spec: SourceSpec, rec: dict, kind: str | None) -> None:
        try:
            if kind == "workers":
                for w in worker_states(rec):
                    self._workers.add(w)
            elif kind in ("markers", "lidar", "keypoints"):
                states = machine_states(rec, self.warner(spec.name), self.geometry_for, self.placements, None, kind)
                t = states[0].t_s if states else None
                if t is None:
                    return
                near = list(self._workers.nearest(t, self.site.thresholds.join_tolerance_s))
                active = [c for s in states for c in conditions(s, near, self.site.thresholds, self.site.utilities)]
                tracker = self._trackers.setdefault(spec.name, AlertTracker())
                for a in tracker.step(t, rec.get("clock"), active):
                    self.hub.publish({"type": "alert", "source": f"{spec.name} (live)", **a})
        except (InputError, ValueError) as exc:
            self.hub.source(spec.name).fail(f"safety: {exc}")

    def _cloud_message(self, spec: SourceSpec, path: Path):
        p, c = read_cloud(path)
        return points_message(spec.name, None, p, self.max_points, colours=c)

    async def cloud(self, spec: SourceSpec, path: Path) -> None:
        """Read, decimate and publish one cloud; the reading runs in a worker thread (numpy releases the GIL),
        so records of the other sources keep flowing while a large cloud is read."""
        try:
            msg, payload = await asyncio.to_thread(self._cloud_message, spec, path)
        except (InputError, OSError, ValueError) as exc:
            self.hub.source(spec.name).fail(f"{path.name}: {exc}")
            return
        self.hub.publish_points({**msg, "file": path.name}, payload)

    def frame(self, spec: SourceSpec, path: Path, n: int) -> None:
        spec.frame_path = path
        self.hub.publish({"type": "camera", "source": spec.name, "url": f"frame/{spec.name}?n={n}",
                          "file": path.name})

    # --- tasks -------------------------------------------------------------------------------------------------

    async def follow(self, spec: SourceSpec, records: bool = True) -> None:
        """Follow a source's outputs as they grow (forever); ``records=False``: only its clouds and frames."""
        self.hub.source(spec.name, spec.kind, spec.out)
        stream = follower_for(spec.out) if spec.out and records else None
        clouds = FolderFollower(spec.points, CLOUD_SUFFIXES) if spec.points else None
        frames = FolderFollower(spec.frames, IMAGE_SUFFIXES) if spec.frames else None
        n_err, n_frames = 0, 0
        while True:
            if stream is not None:
                if isinstance(stream, FolderFollower):
                    for p in stream.poll():
                        if p.suffix.lower() in IMAGE_SUFFIXES:
                            n_frames += 1
                            self.frame(spec, p, n_frames)
                        else:
                            self._spawn(self.cloud(spec, p))
                else:
                    for rec in stream.poll():
                        self.record(spec, rec)
                for e in stream.errors[n_err:]:
                    self.hub.source(spec.name).fail(e)
                n_err = len(stream.errors)
            if clouds is not None and not self._busy.get(spec.name):
                for p in clouds.poll():  # at most one cloud in flight per source: a slow read skips to the newest
                    self._spawn(self.cloud(spec, p), spec.name)
            if frames is not None:
                for p in frames.poll():
                    n_frames += 1
                    self.frame(spec, p, n_frames)
            await asyncio.sleep(POLL_S)

    async def replay(self, spec: SourceSpec, speed: float, stepped: bool) -> None:
        """Replay a written file: at ``speed`` times real time by its records' ``t_s``, or one record per step."""
        path = Path(spec.out)
        self.hub.source(spec.name, spec.kind, spec.out)
        if path.suffix.lower() == ".mcap":
            items = [("msg", m) for m in read_mcap(path, spec.name, self.max_points)]
        else:
            items = [("rec", r) for r in read_records(path)]
        t_prev, wall_prev = None, time.monotonic()
        for what, item in items:
            head = item[0] if isinstance(item, tuple) else item
            t = head.get("t_s", head.get("t_start_s"))
            if stepped:
                await self.step_event.wait()
                self.step_event.clear()
            elif isinstance(t, int | float) and t_prev is not None and t > t_prev:
                wait = (t - t_prev) / speed - (time.monotonic() - wall_prev)
                if wait > 0:
                    await asyncio.sleep(wait)
            while self.paused and not stepped:
                await asyncio.sleep(0.05)
            if isinstance(t, int | float):
                t_prev, wall_prev = t, time.monotonic()
            if what == "rec":
                self.record(spec, item)
            elif isinstance(item, tuple):
                self.hub.publish_points(*item)
            else:
                self.hub.source(spec.name, "lidar").seen(item.get("t_s"))
                self.hub.publish(item)
        self.hub.source(spec.name).process = "replay done"

    async def run_command(self, spec: SourceSpec, log_dir: Path) -> None:
        """Run a source's command (no shell); its stderr goes to ``log_dir/<name>.log``; the exit is its health."""
        h = self.hub.source(spec.name, spec.kind, spec.out)
        log_dir.mkdir(parents=True, exist_ok=True)
        log = log_dir / f"{spec.name}.log"
        with open(log, "wb") as fh:
            try:
                proc = await asyncio.create_subprocess_exec(*spec.command, stdout=fh, stderr=asyncio.subprocess.STDOUT,
                                                            stdin=asyncio.subprocess.DEVNULL, cwd=spec.cwd)
            except OSError as exc:
                h.process = "failed to start"
                h.fail(f"command {spec.command[0]!r}: {exc.strerror or exc}")
                return
            h.process = f"running (pid {proc.pid})"
            try:
                rc = await proc.wait()
            except asyncio.CancelledError:
                proc.terminate()
                try:
                    await asyncio.wait_for(proc.wait(), 5)
                except TimeoutError:
                    proc.kill()
                raise
        h.process = f"exited {rc}"
        if rc != 0:
            last = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()][-1:] or ["(no output)"]
            h.fail(f"command exited with {rc}: {last[0][:200]}")
