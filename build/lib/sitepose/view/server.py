"""The view's web server (aiohttp): the page, its own static files, the newest camera frame of each source, and
one WebSocket per client on which every update is pushed.

Security: with a token, every request and socket must carry it (``?token=``, the cookie the page sets from it, or
``Authorization: Bearer``), else 401; WebSocket upgrades from another origin are refused (403) so a web page
the operator happens to open cannot read the site; only the files listed at start in ``static/`` and the
frames the server itself picked are served (no client-given path ever reaches the file system).
"""

from __future__ import annotations

import asyncio
import hmac
import json
from importlib import resources
from pathlib import Path

from aiohttp import WSMsgType, web

from sitepose.view.hub import Hub

__all__ = ["COOKIE", "make_app"]

COOKIE = "sitepose_view_token"
_TYPES = {".html": "text/html", ".js": "text/javascript", ".css": "text/css", ".png": "image/png",
          ".svg": "image/svg+xml", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}
_OPS = ("step", "play", "pause", "ping")


async def _send(ws: web.WebSocketResponse, item) -> None:
    """A text message, or a (text, binary payload) pair sent as two frames in order."""
    if isinstance(item, tuple):
        await ws.send_str(item[0])
        await ws.send_bytes(item[1])
    else:
        await ws.send_str(item)


def _reply(q: asyncio.Queue, text: str) -> None:
    if not q.full():
        q.put_nowait(text)


def _static_files() -> dict[str, bytes]:
    root = resources.files("sitepose.view") / "static"
    return {p.name: p.read_bytes() for p in root.iterdir() if p.is_file() and Path(p.name).suffix in _TYPES}


def make_app(hub: Hub, feed=None, token: str | None = None, sources: dict | None = None) -> web.Application:
    """The aiohttp application. ``sources`` maps a source name to its spec (for ``/frame/<name>``)."""
    files = _static_files()
    sources = sources or {}

    def authorised(request: web.Request) -> bool:
        if token is None:
            return True
        given = request.query.get("token") or request.cookies.get(COOKIE) or ""
        auth = request.headers.get("Authorization", "")
        if auth.startswith("Bearer "):
            given = given or auth[7:]
        return hmac.compare_digest(given.encode(), token.encode())

    @web.middleware
    async def guard(request: web.Request, handler):
        if not authorised(request):
            return web.Response(status=401, text="401: a token is needed (open the URL the server printed)\n")
        resp = await handler(request)
        resp.headers["X-Content-Type-Options"] = "nosniff"
        resp.headers["Cache-Control"] = "no-store"
        resp.headers["Content-Security-Policy"] = ("default-src 'self'; img-src 'self' data:; "
                                                   "connect-src 'self'; style-src 'self'; script-src 'self'")
        return resp

    async def index(request: web.Request) -> web.Response:
        resp = web.Response(body=files["index.html"], content_type="text/html")
        if token is not None and request.query.get("token"):
            resp.set_cookie(COOKIE, token, httponly=True, samesite="Strict")
        return resp

    async def static(request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in files:
            raise web.HTTPNotFound()
        return web.Response(body=files[name], content_type=_TYPES[Path(name).suffix])

    async def frame(request: web.Request) -> web.Response:
        spec = sources.get(request.match_info["source"])
        path = getattr(spec, "frame_path", None)
        if path is None:
            raise web.HTTPNotFound()
        try:
            body = await asyncio.to_thread(Path(path).read_bytes)
        except OSError:
            raise web.HTTPNotFound() from None
        return web.Response(body=body, content_type=_TYPES.get(Path(path).suffix.lower(), "application/octet-stream"))

    async def state(request: web.Request) -> web.Response:
        return web.json_response({"sources": [h.to_dict() for h in hub.health.values()], "clients": len(hub.clients),
                                  "published": hub.published, "dropped": hub.dropped})

    async def socket(request: web.Request) -> web.WebSocketResponse:
        origin = request.headers.get("Origin")
        if origin is not None and origin.split("://", 1)[-1] != request.host:
            raise web.HTTPForbidden(text="403: WebSocket from another origin\n")
        ws = web.WebSocketResponse(heartbeat=20, max_msg_size=4096)
        await ws.prepare(request)
        q = hub.subscribe()
        for item in hub.snapshot():
            await _send(ws, item)
        # from here on only the pump writes to the socket; replies go through the client's queue

        async def pump():
            # everything queued while the last send was in flight goes out together: text messages as one JSON
            # array frame (joined, not re-serialised), each cloud as its message then its binary frame
            while True:
                items = [await q.get()]
                while not q.empty() and len(items) < 500:
                    items.append(q.get_nowait())
                texts = []
                for item in items:
                    if isinstance(item, tuple):
                        if texts:
                            await ws.send_str("[" + ",".join(texts) + "]")
                            texts = []
                        await _send(ws, item)
                    else:
                        texts.append(item)
                if texts:
                    await ws.send_str(texts[0] if len(texts) == 1 else "[" + ",".join(texts) + "]")

        sender = asyncio.create_task(pump())
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    _reply(q, json.dumps({"type": "error", "error": "expected a JSON text message"}))
                    continue
                try:
                    data = json.loads(msg.data)
                    op = data["op"] if isinstance(data, dict) else None
                except (json.JSONDecodeError, KeyError):
                    op = None
                if op not in _OPS:
                    _reply(q, json.dumps({"type": "error",
                                             "error": f"malformed message; expected {{\"op\": one of {list(_OPS)}}}"}))
                    continue
                if feed is not None:
                    if op == "step":
                        feed.step_event.set()
                    elif op in ("play", "pause"):
                        feed.paused = op == "pause"
                _reply(q, json.dumps({"type": "ack", "op": op}))
        finally:
            sender.cancel()
            hub.unsubscribe(q)
        return ws

    app = web.Application(middlewares=[guard], client_max_size=4096)
    app.router.add_get("/", index)
    app.router.add_get("/static/{name}", static)
    app.router.add_get("/frame/{source}", frame)
    app.router.add_get("/api/state", state)
    app.router.add_get("/ws", socket)
    return app
