"""The recorder service: `mrc/**` from the bus into MCAP files. The bus holds the samples;
one writer thread takes them in batches, stamps, parses, routes, writes and flushes."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from schemas.errors import MrcError
from schemas.messages import RecordingEvent
from schemas.topics import ALL_KEYS
from services.bus.base import Polled
from services.recorder.defaults import DEFAULT_MAX_BYTES, DEFAULT_MAX_SECONDS
from services.recorder.routing import (
    FileCallback,
    FileEvent,
    Routing,
    RoutingOptions,
    Totals,
)
from services.runner import Node, StopFlag, TopicPublisher

log = logging.getLogger("mrc.recorder")

BATCH = 2000  # messages handled between two housekeeping checks
POLL = 0.001  # s between looks at an empty bus


class RecorderError(MrcError):
    """The recorder's writer thread failed."""


class RecorderSettings(BaseModel):
    """out: directory of the logs; max_bytes / max_seconds: split of the rolling file;
    flush_interval (s) / flush_messages: bound on what a killed recorder loses;
    queue_max: messages the bus holds for the writer; beyond it the oldest are dropped, and
    show in the file as missing by seq."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    out: Path = Path("logs")
    max_bytes: int = Field(default=DEFAULT_MAX_BYTES, gt=0)
    max_seconds: float = Field(default=DEFAULT_MAX_SECONDS, gt=0.0)
    flush_interval: float = Field(default=0.5, gt=0.0)
    flush_messages: int = Field(default=10_000, gt=0)
    queue_max: int = Field(default=1_000_000, gt=0)
    key_expr: str = ALL_KEYS

    def routing(self) -> RoutingOptions:
        return RoutingOptions(
            out=self.out,
            max_bytes=self.max_bytes,
            max_seconds=self.max_seconds,
            flush_interval=self.flush_interval,
            flush_messages=self.flush_messages,
        )


class Recorder:
    """The recorder service: setup subscribes and starts the writer thread; run watches it
    until stop, then lets the writer take what the bus still holds, closes every file
    cleanly and unsubscribes. Each file opened or closed is announced on `recording`
    (`mrc/{robot}/recording`, the trial's robot, or the recorder's own for a rolling file),
    so that whoever ran the trials learns their files from the recorder itself."""

    name = "recorder"
    WATCH = 0.1  # s between looks at the writer thread

    def __init__(
        self,
        settings: RecorderSettings,
        on_file: FileCallback | None = None,
        on_ready: Callable[[], None] | None = None,
    ) -> None:
        self.settings = settings
        self.on_file = on_file
        self.on_ready = on_ready
        self.routing: Routing | None = None
        self._max = settings.queue_max
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._failure: BaseException | None = None
        self._sub: Polled | None = None
        self._node: Node | None = None
        self._announce: dict[str, TopicPublisher[RecordingEvent]] = {}
        self.batch_peak = 0  # most messages the writer took from the bus at once

    def setup(self, node: Node) -> None:
        self._node = node
        self.routing = Routing(self.settings.routing(), self._file)
        # Polled: the bus keeps the samples (without the GIL) and the writer takes them in
        # batches; a Python callback per sample costs CPU that the robot's own processes
        # share on a small machine.
        self._sub = node.bus.polled(self.settings.key_expr, self._max)
        self._thread = threading.Thread(
            target=self._run, args=(self._sub,), name="recorder-writer", daemon=True
        )
        self._thread.start()

    def run(self, node: Node, stop: StopFlag) -> None:
        try:
            if self.on_ready is not None:
                self.on_ready()
            while not stop.event.wait(self.WATCH):
                if self._thread is not None and not self._thread.is_alive():
                    raise RecorderError(f"recorder writer thread stopped: {self._failure}")
        finally:
            self.stop()
            if self._sub is not None:
                self._sub.close()
                self._sub = None
            if self.routing is not None:
                _fill_counters(node, self.routing.totals)
                node.log.info("writer took at most %d message(s) at once", self.batch_peak)

    def stop(self, timeout: float = 60.0) -> None:
        """Let the writer take what the bus holds, close every file and end."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout)
            if self._thread.is_alive():
                log.error("recorder writer did not finish within %.0f s", timeout)
            self._thread = None

    def _file(self, ev: FileEvent) -> None:
        """A file opened or closed (in the writer thread): announce it, then tell on_file."""
        node = self._node
        if node is not None:
            robot = ev.robot or node.robot
            pub = self._announce.get(robot)
            if pub is None:
                pub = self._announce[robot] = node.publisher("recording", robot=robot)
            pub.put(
                RecordingEvent(
                    seq=pub.next_seq(),
                    t=node.now(),
                    kind="opened" if ev.kind == "opened" else "closed",
                    path=str(ev.path.resolve()),
                    run_id=ev.run_id,
                    detail=ev.detail,
                )
            )
        if self.on_file is not None:
            self.on_file(ev)

    # -- writer thread

    def _run(self, sub: Polled) -> None:
        assert self.routing is not None
        r = self.routing
        handle, now = r.handle, time.time_ns
        try:
            while True:
                stopping = self._stop.is_set()  # read first: what came before it is taken
                items = sub.drain(BATCH)
                for key, payload in items:
                    try:
                        handle(now(), key, payload)
                    except Exception:  # a bug on one message must not end the recording
                        self._bug(key)
                self.batch_peak = max(self.batch_peak, len(items))
                r.tick()
                if not items:
                    if stopping:
                        break
                    # Nothing waiting: look again in a millisecond (the stamps' resolution).
                    self._stop.wait(POLL)
        except BaseException as exc:
            self._failure = exc
            log.exception("recorder writer failed")
            raise
        finally:
            r.close_all("shutdown")

    _bugs = 0

    def _bug(self, key: str) -> None:
        self._bugs += 1
        if self._bugs <= 10:
            log.exception("recorder: message on %s not recorded", key)


def _fill_counters(node: Node, totals: Totals) -> None:
    node.counters.received.update(totals.received)
    node.counters.rejected.update(totals.rejected)
    node.log.info(
        "recorded into %d file(s): %d missing by seq, %d dropped, %d publisher restarts, "
        "%d ignored keys",
        totals.files,
        totals.gaps,
        totals.dropped,
        totals.restarts,
        totals.ignored,
    )
