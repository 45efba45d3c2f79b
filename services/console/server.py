"""The console's web server: the page, its static files, and one WebSocket per page.

aiohttp in a thread of its own with its own event loop, so the service's stick loop and the
bus callbacks never wait on a browser. Each page gets the newest state at most at
`frame_rate` and only after the previous frame was sent (a slow page skips frames rather
than queueing them); what the page sends back are its sticks.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
import secrets
import threading
import uuid
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

from aiohttp import WSMsgType, web

from schemas.errors import MrcError

HEARTBEAT = 10.0  # s between pings; a page that answers none within half of it is gone
log = logging.getLogger("mrc.console")

LOOPBACK = frozenset({"127.0.0.1", "::1", "localhost"})
STATIC = Path(str(resources.files("services.console") / "static"))


class ConsoleError(MrcError):
    """The console cannot serve (a port in use, a bad address)."""


class Hub(Protocol):
    """What the server needs of the service: pages come and go, send sticks, get frames."""

    def join(self, page: str) -> dict[str, Any]: ...  # the page's hello message

    def leave(self, page: str) -> None: ...

    def on_page_message(self, page: str, msg: dict[str, Any]) -> None: ...

    def frame(self, page: str) -> str: ...  # the page's next state message, JSON text


@dataclass(frozen=True)
class Access:
    """Where the console listens and the token a page must carry (None: none needed)."""

    host: str
    port: int
    token: str | None

    @classmethod
    def make(cls, host: str, port: int, token: str | None) -> Access:
        """Beyond loopback a token is required: the given one, else a fresh one."""
        if token is None and host not in LOOPBACK:
            token = secrets.token_urlsafe(12)
        return cls(host, port, token or None)

    def url(self, port: int | None = None) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        if ":" in host:
            host = f"[{host}]"
        query = f"?token={self.token}" if self.token else ""
        return f"http://{host}:{port or self.port}/{query}"

    def allows(self, request: web.Request) -> bool:
        if self.token is None:
            return True
        given = request.query.get("token", "")
        return hmac.compare_digest(given.encode(), self.token.encode())


class ConsoleServer:
    """Serves the page for one hub until `stop()`."""

    def __init__(self, access: Access, hub: Hub, frame_rate: float = 60.0) -> None:
        self.access = access
        self.hub = hub
        self.frame_period = 1.0 / frame_rate
        self.port = access.port  # the bound port (the OS's choice for 0)
        self.bad_messages = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._stopping: asyncio.Event | None = None
        self._error: BaseException | None = None

    # --- lifecycle (caller's thread) ---------------------------------------------------
    def start(self, timeout: float = 10.0) -> None:
        self._thread = threading.Thread(target=self._serve, name="console-web", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise ConsoleError(f"console at {self.access.host}:{self.access.port}: no start")
        if self._error is not None:
            raise ConsoleError(
                f"console cannot listen on {self.access.host}:{self.access.port}: {self._error}"
            ) from self._error

    def stop(self, timeout: float = 5.0) -> None:
        loop, stopping = self._loop, self._stopping
        if loop is not None and stopping is not None and not loop.is_closed():
            loop.call_soon_threadsafe(stopping.set)
        if self._thread is not None:
            self._thread.join(timeout)

    # --- the server's thread -----------------------------------------------------------
    def _serve(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._main())
        except BaseException as exc:  # reported to start(), or logged after it
            self._error = exc
            if self._ready.is_set():
                log.exception("console server failed")
        finally:
            self._ready.set()
            loop.close()

    async def _main(self) -> None:
        self._stopping = asyncio.Event()
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._ws)
        app.router.add_static("/static/", STATIC, show_index=False)
        runner = web.AppRunner(app, handle_signals=False, access_log=None)
        await runner.setup()
        try:
            site = web.TCPSite(runner, self.access.host, self.access.port)
            await site.start()
            for addr in runner.addresses:  # the bound port, when the OS chose it (port 0)
                self.port = int(addr[1])
                break
            self._ready.set()
            await self._stopping.wait()
        finally:
            await runner.cleanup()

    async def _index(self, request: web.Request) -> web.StreamResponse:
        if not self.access.allows(request):
            return web.Response(status=403, text="mrc console: the URL needs its ?token=...\n")
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        if not self.access.allows(request):
            return web.Response(status=403, text="mrc console: the URL needs its ?token=...\n")
        # The heartbeat only finds dead connections (a silent driver's sticks are let go
        # after the stick timeout whatever it says): at 2 s, a browser the real-time services
        # starved answered its ping late, lost its seat and a watching page took it over.
        ws = web.WebSocketResponse(heartbeat=HEARTBEAT, max_msg_size=64 * 1024)
        await ws.prepare(request)
        page = uuid.uuid4().hex[:8]
        sender: asyncio.Task[None] | None = None
        try:
            await ws.send_str(json.dumps(self.hub.join(page)))
            sender = asyncio.create_task(self._frames(ws, page))
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                self._on_text(page, msg.data)
        finally:
            self.hub.leave(page)
            if sender is not None:
                sender.cancel()
        return ws

    def _on_text(self, page: str, text: str) -> None:
        try:
            msg = json.loads(text)
            if not isinstance(msg, dict):
                raise ValueError("not a JSON object")
            self.hub.on_page_message(page, msg)
        except ValueError as exc:  # json errors and StickInputError are ValueErrors
            self.bad_messages += 1
            if self.bad_messages <= 10 or self.bad_messages % 1000 == 0:
                log.warning("page %s: message #%d ignored: %s", page, self.bad_messages, exc)

    async def _frames(self, ws: web.WebSocketResponse, page: str) -> None:
        loop = asyncio.get_running_loop()
        next_at = loop.time()
        while not ws.closed:
            await ws.send_str(self.hub.frame(page))  # waits while the page is slow
            next_at = max(next_at + self.frame_period, loop.time())
            await asyncio.sleep(max(0.0, next_at - loop.time()))
