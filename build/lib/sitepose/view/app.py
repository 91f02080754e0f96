"""Running a view: the sources' tasks, the health ticker and the web server, until interrupted."""

from __future__ import annotations

import asyncio
import ipaddress
import secrets
from pathlib import Path

from aiohttp import web

from sitepose.errors import InputError
from sitepose.safety.site import SiteFile
from sitepose.view.hub import Hub
from sitepose.view.server import make_app
from sitepose.view.sources import Feed, SourceSpec

__all__ = ["ViewRunner", "is_loopback", "needs_token"]


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def needs_token(host: str, token: str | None) -> str | None:
    """The token to use: the one given; a new one for a non-loopback bind without one; None for loopback."""
    if token is not None:
        if len(token) < 16:
            raise InputError(f"--token: must be at least 16 characters, got {len(token)}")
        return token
    return None if is_loopback(host) else secrets.token_urlsafe(24)


def site_summary(site: SiteFile) -> dict:
    """What the page draws from the site file: utilities, marker machines' placement, thresholds."""
    return {"thresholds": site.thresholds.model_dump(), "utilities": [u.model_dump() for u in site.utilities],
            "machines": [m.model_dump() for m in site.machines]}


class ViewRunner:
    """Starts every source's task and the server; ``await runner.start()`` then ``await runner.stop()``."""

    def __init__(self, specs: list[SourceSpec], site: SiteFile, geometry_for, *, host: str = "127.0.0.1",
                 port: int = 8765, token: str | None = None, replay: bool = False, speed: float = 1.0,
                 stepped: bool = False, max_points: int = 30000, history_s: float = 300.0,
                 log_dir: Path | None = None, live_safety: bool = True) -> None:
        self.hub = Hub(history_s, site_summary(site))
        self.feed = Feed(self.hub, site, geometry_for, max_points, live_safety)
        self.specs = specs
        self.host, self.port, self.token = host, port, token
        self.replay, self.speed, self.stepped = replay, speed, stepped
        self.log_dir = log_dir or Path(".sitepose-view")
        self._tasks: list[asyncio.Task] = []
        self._runner: web.AppRunner | None = None

    async def start(self) -> int:
        """Start; returns the bound port (useful with port 0)."""
        # load the machine models (and the modules behind them) before serving: done on the first record, this
        # would hold the event loop, and every other source's records, for as long as the imports take
        await asyncio.to_thread(self._warm)
        app = make_app(self.hub, self.feed, self.token, {s.name: s for s in self.specs})
        self._runner = web.AppRunner(app, access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        self.port = site._server.sockets[0].getsockname()[1]
        for s in self.specs:
            if s.command:
                self._tasks.append(asyncio.create_task(self.feed.run_command(s, self.log_dir)))
            if (self.replay if s.replay is None else s.replay) and s.out:
                self._tasks.append(asyncio.create_task(self.feed.replay(s, self.speed, self.stepped)))
                if s.points or s.frames:
                    self._tasks.append(asyncio.create_task(self.feed.follow(s, records=False)))
            else:
                self._tasks.append(asyncio.create_task(self.feed.follow(s)))
        self._tasks.append(asyncio.create_task(self._health()))
        return self.port

    def _warm(self) -> None:
        kinds = {s.kind for s in self.specs} - {None}
        for kind in kinds or {"markers", "lidar", "keypoints"}:
            if kind in ("markers", "lidar", "keypoints"):
                self.feed.geometry_for(None, kind)
        for p in self.feed.placements.values():
            self.feed.geometry_for(p.machine, "markers")
        if any(s.points for s in self.specs):
            import sitepose.view.sources  # noqa: F401  (the cloud reader's numpy paths)

    async def _health(self) -> None:
        while True:
            self.hub.publish_health()
            await asyncio.sleep(1.0)

    async def stop(self) -> None:
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self._runner is not None:
            await self._runner.cleanup()

    def failed_tasks(self) -> list[str]:
        """One line per source task that ended with an error (e.g. a replayed file that cannot be read)."""
        out = []
        for t in self._tasks:
            if t.done() and not t.cancelled() and t.exception() is not None:
                out.append(str(t.exception()))
        return out
