"""The view's state: the latest message of each kind and source, the arm history, each source's health, and the
connected clients, to which every message is pushed once serialised."""

from __future__ import annotations

import asyncio
import json
import time
from collections import deque

import numpy as np

from sitepose.core.poses import jsonable

__all__ = ["Health", "Hub"]


class Health:
    """One source's health: records, last update (wall time), rate over the last 10 s, last failure reason."""

    def __init__(self, name: str, kind: str | None, path: str | None) -> None:
        self.name, self.kind, self.path = name, kind, path
        self.records = 0
        self.failures = 0
        self.last_wall_s: float | None = None
        self.last_t_s: float | None = None
        self.last_reason: str | None = None
        self.process: str | None = None
        self._times: deque[float] = deque(maxlen=2000)

    def seen(self, t_s=None, reason: str | None = None) -> None:
        now = time.time()
        self.records += 1
        self.last_wall_s = now
        self.last_t_s = t_s if isinstance(t_s, int | float) else self.last_t_s
        self._times.append(now)
        if reason:
            self.failures += 1
            self.last_reason = str(reason)

    def fail(self, reason: str) -> None:
        self.failures += 1
        self.last_reason = reason

    def to_dict(self) -> dict:
        now = time.time()
        recent = [t for t in self._times if now - t <= 10.0]
        rate = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) >= 2 and recent[-1] > recent[0] else 0.0
        return {"name": self.name, "kind": self.kind, "path": self.path, "records": self.records,
                "failures": self.failures, "last_wall_s": self.last_wall_s, "last_t_s": self.last_t_s,
                "rate_hz": round(rate, 2), "last_reason": self.last_reason, "process": self.process}


class Hub:
    """Holds what a new client needs and pushes every published message to every client."""

    def __init__(self, history_s: float = 300.0, site: dict | None = None, queue_size: int = 256) -> None:
        self.history_s = history_s
        self.site = site or {}
        self.queue_size = queue_size
        self.clients: set[asyncio.Queue] = set()
        self.latest: dict[tuple, str | tuple[str, bytes]] = {}
        self.arm_history: dict[tuple, deque] = {}
        self.alerts: deque[str] = deque(maxlen=200)
        self.health: dict[str, Health] = {}
        self.dropped = 0
        self.published = 0

    def source(self, name: str, kind: str | None = None, path: str | None = None) -> Health:
        if name not in self.health:
            self.health[name] = Health(name, kind, path)
        elif kind and not self.health[name].kind:
            self.health[name].kind = kind
        return self.health[name]

    @staticmethod
    def _key(msg: dict) -> tuple:
        return (msg["type"], msg.get("source"), msg.get("machine"), msg.get("person"))

    def publish(self, msg: dict) -> None:
        """Record ``msg`` (for clients that join later) and queue it, serialised once, for every client."""
        msg = {**msg, "sent_wall_s": time.time()}
        text = json.dumps(jsonable(msg), allow_nan=False)
        self.published += 1
        typ = msg["type"]
        if typ == "alert":
            self.alerts.append(text)
        else:
            self.latest[self._key(msg)] = text
        if typ == "arm":
            h = self.arm_history.setdefault((msg.get("source"), msg.get("machine")), deque())
            h.append(_history_row(msg))
            t = msg.get("t_s")
            while h and isinstance(t, int | float) and h[0]["t_s"] is not None and t - h[0]["t_s"] > self.history_s:
                h.popleft()
        self._push(text, droppable=False)

    def publish_points(self, msg: dict, payload: bytes) -> None:
        """A cloud: its message, then its payload as one binary frame (queued together, dropped together)."""
        item = (json.dumps(jsonable({**msg, "sent_wall_s": time.time()}), allow_nan=False), payload)
        self.published += 1
        self.latest[self._key(msg)] = item
        self._push(item, droppable=True)

    def publish_health(self) -> None:
        self._push(json.dumps({"type": "health", "sources": [h.to_dict() for h in self.health.values()],
                               "wall_s": time.time()}), droppable=True)

    def _push(self, text, droppable: bool) -> None:
        for q in list(self.clients):
            if q.full():
                if droppable:  # a slow client loses a cloud or a health line, never a record
                    self.dropped += 1
                    continue
                try:
                    q.get_nowait()
                    self.dropped += 1
                except asyncio.QueueEmpty:
                    pass
            q.put_nowait(text)

    def snapshot(self) -> list:
        """Messages that bring a new client up to date: site, history, latest of each kind, recent alerts."""
        hello = {"type": "hello", "site": self.site, "history_s": self.history_s,
                 "history": [{"source": k[0], "machine": k[1], "rows": list(v)} for k, v in self.arm_history.items()],
                 "sources": [h.to_dict() for h in self.health.values()]}
        return [json.dumps(jsonable(hello), allow_nan=False), *self.alerts, *self.latest.values()]

    def subscribe(self) -> asyncio.Queue:
        q: asyncio.Queue = asyncio.Queue(self.queue_size)
        self.clients.add(q)
        return q

    def unsubscribe(self, q: asyncio.Queue) -> None:
        self.clients.discard(q)


def _history_row(msg: dict) -> dict:
    keys = ("t_s", "boom_abs_deg", "stick_abs_deg", "bucket_abs_deg", "tip_height_m")
    return {k: (None if isinstance(msg.get(k), float) and not np.isfinite(msg[k]) else msg.get(k)) for k in keys}
