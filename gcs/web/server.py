"""The web view's HTTP server (aiohttp): the page, its assets, and the WebSocket ``/ws``.

Routes: ``/`` (the page), ``/static/*`` (its script and style, shipped in the package: no CDN),
``/ws`` (a snapshot on connect, then an update every 1/``rate_hz`` s; the page sends actions
and playback controls) and ``/api/snapshot`` (the snapshot as JSON, for scripts).

Messages from the page (JSON): ``{"type": "goal", "position": [x, y, z]}`` (m world ENU),
``{"type": "land"}``, and for a replay ``play`` / ``pause`` / ``{"type": "speed", "value": x}``
/ ``{"type": "seek", "t": s}``. Answers: ``{"type": "goal_reply", "accepted", "reason",
"position"}``, ``{"type": "land_reply", "ok", "detail"}``, ``{"type": "error", "detail"}``.

A WebSocket whose ``Origin`` is another site is refused: a page elsewhere that the operator's
browser opens cannot send goals through this server (cross-site WebSocket hijacking). There is
no other authentication: bind loopback, or put the operator's own authenticating proxy in front.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import json
import logging
import math
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

from gcs.web.model import ViewModel
from gcs.web.source import ActionRefused, Source

__all__ = ["STATIC_DIR", "WebAddressInUse", "WebServer", "WebServerError"]

log = logging.getLogger(__name__)

STATIC_DIR = Path(str(resources.files("gcs.web") / "static"))
_MAX_MESSAGE = 16 * 1024  # bytes; the page's messages are tiny


class WebServerError(RuntimeError):
    """The web server cannot start; the message names the address and says why."""


class WebAddressInUse(WebServerError):
    """The HTTP address is taken by another process."""


class WebServer:
    """Serves ``source``'s model on ``host``:``port`` (0: any free port, see :attr:`url`)."""

    def __init__(self, source: Source, *, host: str = "127.0.0.1", port: int = 8765,
                 rate_hz: float = 10.0, send_timeout_s: float = 2.0) -> None:
        self.source = source
        self.model: ViewModel = source.model
        self.host = host
        self.port = port
        self.period_s = 1.0 / rate_hz
        self.send_timeout_s = send_timeout_s
        self.clients: set[web.WebSocketResponse] = set()
        self._runner: web.AppRunner | None = None
        self._ticker: asyncio.Task[None] | None = None
        self._tasks: set[asyncio.Task[Any]] = set()
        self.url = ""

    # ---- life cycle ---------------------------------------------------------------------------
    async def start(self) -> str:
        """Start the source and the server; returns the page's URL. Raises
        :class:`WebAddressInUse` or :class:`WebServerError`."""
        app = web.Application(client_max_size=_MAX_MESSAGE)
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._ws)
        app.router.add_get("/api/snapshot", self._snapshot)
        app.router.add_static("/static", STATIC_DIR, show_index=False)
        runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await runner.setup()
        site = web.TCPSite(runner, self.host, self.port, reuse_address=True)
        where = f"{self.host}:{self.port}"
        try:
            await site.start()
        except OSError as e:
            await runner.cleanup()
            if e.errno == errno.EADDRINUSE:
                raise WebAddressInUse(f"the web view's address {where} is already in use"
                                      ) from None
            raise WebServerError(f"cannot serve the web view on {where}: "
                                 f"{e.strerror or e}") from None
        self._runner = runner
        port = self.port
        for addr in runner.addresses:
            if isinstance(addr, tuple) and len(addr) >= 2:
                port = int(addr[1])
                break
        self.port = port
        host = f"[{self.host}]" if ":" in self.host else self.host
        self.url = f"http://{host}:{port}"
        try:
            await self.source.start()
        except BaseException:
            await runner.cleanup()
            raise
        self._ticker = asyncio.ensure_future(self._tick_loop())
        return self.url

    async def close(self) -> None:
        if self._ticker is not None:
            self._ticker.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._ticker
        for t in list(self._tasks):
            t.cancel()
        for ws in list(self.clients):
            with contextlib.suppress(Exception):
                await ws.close()
        self.clients.clear()
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None
        await self.source.close()

    async def __aenter__(self) -> WebServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ---- periodic updates ---------------------------------------------------------------------
    async def _tick_loop(self) -> None:
        while True:
            try:
                self.source.tick()
                update = self.model.take_update()
                if self.clients:
                    await self._broadcast(json.dumps(update, allow_nan=False, default=str))
            except Exception as e:  # never let one bad update stop the page
                log.warning("web view update failed: %r", e)
            await asyncio.sleep(self.period_s)

    async def _broadcast(self, text: str) -> None:
        for ws in list(self.clients):
            await self._send(ws, text)

    async def _send(self, ws: web.WebSocketResponse, text: str) -> None:
        try:
            await asyncio.wait_for(ws.send_str(text), self.send_timeout_s)
        except Exception:  # gone, or too slow to keep up: it reconnects for a new snapshot
            self.clients.discard(ws)
            with contextlib.suppress(Exception):
                await ws.close()

    def _snapshot_text(self) -> str:
        return json.dumps(self.model.snapshot(), allow_nan=False, default=str)

    # ---- handlers -----------------------------------------------------------------------------
    async def _index(self, _request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC_DIR / "index.html",
                                headers={"Cache-Control": "no-cache"})

    async def _snapshot(self, _request: web.Request) -> web.Response:
        return web.Response(text=self._snapshot_text(), content_type="application/json")

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        origin = request.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc != request.host:
            return web.Response(status=403, text="cross-origin WebSocket refused")
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=_MAX_MESSAGE)
        await ws.prepare(request)
        await self._send(ws, self._snapshot_text())
        self.clients.add(ws)
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                await self._on_message(ws, msg.data)
        finally:
            self.clients.discard(ws)
        return ws

    async def _on_message(self, ws: web.WebSocketResponse, text: str) -> None:
        try:
            msg = json.loads(text)
        except ValueError:
            await self._reply(ws, {"type": "error", "detail": "not JSON"})
            return
        if not isinstance(msg, dict):
            await self._reply(ws, {"type": "error", "detail": "expected an object"})
            return
        kind = msg.get("type")
        if kind in ("goal", "land"):
            # The planner's answer can take seconds; the page keeps getting updates meanwhile.
            task = asyncio.ensure_future(self._action(ws, kind, msg))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)
            return
        try:
            rebuilt = self.source.control(msg)
        except ActionRefused as e:
            await self._reply(ws, {"type": "error", "detail": str(e)})
            return
        self.source.tick()
        if rebuilt:
            self.model.take_update()  # its appends are in the snapshot
            await self._broadcast(self._snapshot_text())
        else:
            await self._broadcast(json.dumps(self.model.take_update(), default=str))

    async def _action(self, ws: web.WebSocketResponse, kind: str, msg: dict[str, Any]) -> None:
        if kind == "goal":
            pos = msg.get("position")
            ok = (isinstance(pos, list) and len(pos) == 3 and all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                for v in pos))
            if not ok:
                await self._reply(ws, {"type": "goal_reply", "accepted": False,
                                       "reason": "expected a position [x, y, z] in m",
                                       "position": None})
                return
            try:
                answer = await self.source.goal(*map(float, pos))  # type: ignore[union-attr]
            except ActionRefused as e:
                answer = {"accepted": False, "reason": str(e), "position": pos, "error": True}
            await self._reply(ws, {"type": "goal_reply", **answer})
            if answer.get("accepted"):
                self.model.add_event("goal_sent", None,
                                     f"[{', '.join(f'{v:.2f}' for v in pos)}] accepted")
            return
        try:
            answer = await self.source.land()
        except ActionRefused as e:
            answer = {"ok": False, "detail": str(e)}
        await self._reply(ws, {"type": "land_reply", **answer})
        if answer.get("ok"):
            self.model.add_event("land_sent", None, "land request sent from the web view")

    async def _reply(self, ws: web.WebSocketResponse, payload: dict[str, Any]) -> None:
        await self._send(ws, json.dumps(payload, default=str))
