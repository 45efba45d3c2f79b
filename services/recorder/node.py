"""The recorder service: `mrc/**` from the bus into MCAP files. The bus callback only stamps
and enqueues; one writer thread parses, routes, writes and flushes."""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from schemas.errors import MrcError
from schemas.topics import ALL_KEYS
from services.bus.base import Handle
from services.recorder.router import (
    DEFAULT_MAX_BYTES,
    DEFAULT_MAX_SECONDS,
    FileCallback,
    Routing,
    RoutingOptions,
    Totals,
)
from services.runner import Node

log = logging.getLogger("mrc.recorder")

Item = tuple[int, str, bytes]
_STOP = (0, "", b"")  # sentinel: the writer thread finishes what precedes it, then stops
BATCH = 2000  # messages handled between two housekeeping checks


class RecorderError(MrcError):
    """The recorder's writer thread failed."""


class RecorderSettings(BaseModel):
    """out: directory of the logs; max_bytes / max_seconds: split of the rolling file;
    flush_interval (s) / flush_messages: bound on what a killed recorder loses;
    queue_max: messages waiting for the writer beyond which new ones are dropped (counted)."""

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
    """A Service for services.runner: setup subscribes and starts the writer thread, step
    watches it, teardown unsubscribes, drains the queue and closes every file cleanly."""

    name = "recorder"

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
        self._q: queue.SimpleQueue[Item] = queue.SimpleQueue()
        self._max = settings.queue_max
        self._drop_lock = threading.Lock()
        self._dropped: dict[str, int] = {}
        self._thread: threading.Thread | None = None
        self._failure: BaseException | None = None
        self._sub: Handle | None = None
        self._ready = False
        self.queue_peak = 0  # most messages seen waiting for the writer

    # -- bus thread: nothing but a timestamp and a put

    def on_sample(self, key: str, payload: bytes) -> None:
        now = time.time_ns()
        if self._q.qsize() >= self._max:
            with self._drop_lock:
                self._dropped[key] = self._dropped.get(key, 0) + 1
            return
        self._q.put((now, key, payload))

    # -- Service

    def setup(self, node: Node) -> None:
        self.routing = Routing(self.settings.routing(), self.on_file)
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._thread.start()
        # Unordered: the callback only timestamps and queues, on zenoh-python's own thread; in
        # the receive task (the ordered path) it would hold up the link's other samples.
        self._sub = node.bus.subscribe(self.settings.key_expr, self.on_sample, ordered=False)

    def step(self, node: Node) -> None:
        if self._thread is not None and not self._thread.is_alive():
            raise RecorderError(f"recorder writer thread stopped: {self._failure}")
        if not self._ready:
            self._ready = True
            if self.on_ready is not None:
                self.on_ready()

    def teardown(self, node: Node) -> None:
        if self._sub is not None:
            self._sub.close()
            self._sub = None
        self.stop()
        if self.routing is not None:
            _fill_counters(node, self.routing.totals)
            node.log.info("writer queue peaked at %d message(s)", self.queue_peak)

    def stop(self, timeout: float = 60.0) -> None:
        """Let the writer finish the queue, close every file and end."""
        if self._thread is not None:
            self._q.put(_STOP)
            self._thread.join(timeout)
            if self._thread.is_alive():
                log.error("recorder writer did not finish within %.0f s", timeout)
            self._thread = None

    # -- writer thread

    def _run(self) -> None:
        assert self.routing is not None
        r = self.routing
        q = self._q
        wait = min(self.settings.flush_interval / 2.0, 0.1)
        try:
            stop = False
            while not stop:
                try:
                    item = q.get(timeout=wait)
                except queue.Empty:
                    item = None
                n = 0
                while item is not None:
                    if item is _STOP:
                        stop = True
                        break
                    self._handle(r, item)
                    n += 1
                    if n >= BATCH:
                        break
                    try:
                        item = q.get_nowait()
                    except queue.Empty:
                        item = None
                self.queue_peak = max(self.queue_peak, q.qsize())
                if self._dropped:
                    with self._drop_lock:
                        dropped, self._dropped = self._dropped, {}
                    for key, count in dropped.items():
                        r.note_dropped(key, count)
                r.tick()
        except BaseException as exc:
            self._failure = exc
            log.exception("recorder writer failed")
            raise
        finally:
            r.close_all("shutdown")

    _bugs = 0

    def _handle(self, r: Routing, item: Item) -> None:
        try:
            r.handle(*item)
        except Exception:  # a bug on one message must not end the recording
            self._bugs += 1
            if self._bugs <= 10:
                log.exception("recorder: message on %s not recorded", item[1])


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
