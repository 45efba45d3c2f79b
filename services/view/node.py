"""The view service: the live system to the Foxglove app over its WebSocket protocol.

The bus keeps the robots' samples (polled, as the recorder takes them); the service's loop
takes them in batches, has `channels.LiveView` validate and map them, and logs each result on
its Foxglove channel, created on first use with the recorder's channel name and schema.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import foxglove
from foxglove.websocket import ChannelView, Client, ServerListener, WebSocketServer
from pydantic import BaseModel, ConfigDict, Field

from schemas.course import Course
from schemas.errors import MrcError
from services.bus.base import Polled
from services.runner import Node, StopFlag
from services.view.channels import (
    MESSAGE_ENCODING,
    SCENE,
    SCHEMA_ENCODING,
    TF,
    ChannelSpec,
    LiveView,
    Verdict,
    key_exprs,
    robot_channels,
)

BATCH = 2000  # samples taken from one subscription between two looks at the others
POLL = 0.002  # s between looks at an empty bus
REJECT_LOG_FIRST = 10  # log every rejection up to this many per topic, then every 1000th


class ViewError(MrcError):
    """The WebSocket server could not start."""


class ViewSettings(BaseModel):
    """host / port: where the WebSocket server listens (port 0: any free one); robots: the
    robots shown (empty: every robot seen); queue_max: samples the bus keeps for the loop
    per subscription (beyond it the oldest are dropped)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    host: str = "127.0.0.1"
    port: int = Field(default=8765, ge=0, le=65535)
    robots: tuple[str, ...] = ()
    queue_max: int = Field(default=65_536, gt=0)


class _Listener(ServerListener):
    """Tells the loop when a client subscribes to the scene: the app keeps no message it
    was not there for, so the course is drawn again for it."""

    def __init__(self, wanted: threading.Event) -> None:
        self.wanted = wanted

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        if channel.topic == SCENE.topic:
            self.wanted.set()


class ViewService:
    """`mrc view`: setup subscribes and starts the server; run forwards until stop."""

    name = "view"

    def __init__(
        self,
        settings: ViewSettings,
        course: Course | None = None,
        on_ready: Callable[[str], None] | None = None,
    ) -> None:
        self.settings = settings
        self.view = LiveView(settings.robots, course)
        self.on_ready = on_ready
        self.url = ""
        self._subs: list[Polled] = []
        self._ctx = foxglove.Context()
        self._server: WebSocketServer | None = None
        self._channels: dict[str, foxglove.Channel] = {}
        self._redraw = threading.Event()

    def setup(self, node: Node) -> None:
        s = self.settings
        try:
            self._server = foxglove.start_server(
                name="mrc",
                host=s.host,
                port=s.port,
                context=self._ctx,
                server_listener=_Listener(self._redraw),
            )
        except Exception as exc:  # the SDK raises its own error types (address in use...)
            raise ViewError(f"cannot serve on {s.host}:{s.port}: {exc}") from exc
        self.url = f"ws://{s.host}:{self._server.port}"
        # Advertised from the start, as a layout expects them (and see robot_channels).
        for spec in (SCENE, TF, *robot_channels(s.robots)):
            self._channel(spec)
        self._subs = [node.bus.polled(expr, s.queue_max) for expr in key_exprs(s.robots)]

    def _channel(self, spec: ChannelSpec) -> foxglove.Channel:
        ch = self._channels.get(spec.topic)
        if ch is None:
            schema = foxglove.Schema(
                name=spec.schema_name, encoding=SCHEMA_ENCODING, data=spec.schema
            )
            ch = foxglove.Channel(
                spec.topic, schema=schema, message_encoding=MESSAGE_ENCODING, context=self._ctx
            )
            self._channels[spec.topic] = ch
        return ch

    def run(self, node: Node, stop: StopFlag) -> None:
        try:
            node.log.info("serving %s", self.url)
            if self.on_ready is not None:
                self.on_ready(self.url)
            self._redraw.set()
            while not stop:
                if self._redraw.is_set():
                    self._redraw.clear()
                    for o in self.view.courses(time.time_ns()):
                        self._send(node, o.channel, o.payload, o.log_ns, o.name)
                if not self.pump(node):
                    stop.event.wait(POLL)
        finally:
            self.close()

    def pump(self, node: Node) -> int:
        """Take and forward what the bus holds; the number of samples taken."""
        taken = 0
        for sub in self._subs:
            items = sub.drain(BATCH)
            taken += len(items)
            for key, payload in items:
                self._apply(node, self.view.handle(time.time_ns(), key, payload))
        return taken

    def _apply(self, node: Node, v: Verdict) -> None:
        if not v.name:
            return
        c = node.counters
        if v.error:
            n = c.bump(c.rejected, v.name)
            if n <= REJECT_LOG_FIRST or n % 1000 == 0:
                node.log.warning("rejected message #%d on %s", n, v.error)
            return
        c.bump(c.received, v.name)
        if v.warning:
            node.log.warning("%s", v.warning)
        for o in v.out:
            self._send(node, o.channel, o.payload, o.log_ns, o.name)

    def _send(self, node: Node, spec: ChannelSpec, payload: bytes, log_ns: int, name: str) -> None:
        self._channel(spec).log(payload, log_time=log_ns)
        node.counters.bump(node.counters.sent, name)

    def close(self) -> None:
        """Unsubscribe, close the channels and stop the server (idempotent)."""
        for sub in self._subs:
            sub.close()
        self._subs = []
        for ch in self._channels.values():
            ch.close()
        self._channels.clear()
        if self._server is not None:
            self._server.stop()
            self._server = None
