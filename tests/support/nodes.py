"""Test support for services on the in-memory bus: run a service as run_node would, in a
thread, and collect one topic's decoded messages."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Generic, TypeVar

from schemas.codec import decode_as
from schemas.messages import Message
from schemas.topics import key
from services.bus import MemoryBus
from services.runner import Node, NodeSettings, Service, StopFlag

M = TypeVar("M", bound=Message)


class Inbox(Generic[M]):
    """Every message of one topic of one robot, decoded, with its arrival time."""

    def __init__(self, bus: MemoryBus, name: str, model: type[M], robot: str = "r1") -> None:
        self.model = model
        self._lock = threading.Lock()
        self._msgs: list[tuple[M, float]] = []
        bus.subscribe(key(name, robot), self._on)

    def _on(self, k: str, payload: bytes) -> None:
        msg = decode_as(self.model, payload, k)
        with self._lock:
            self._msgs.append((msg, time.monotonic()))

    @property
    def msgs(self) -> list[M]:
        with self._lock:
            return [m for m, _ in self._msgs]

    @property
    def timed(self) -> list[tuple[M, float]]:
        with self._lock:
            return list(self._msgs)

    def __len__(self) -> int:
        with self._lock:
            return len(self._msgs)


@dataclass
class Served:
    """A service running in a thread on its node; `node` for its counters."""

    node: Node
    stop: StopFlag
    thread: threading.Thread
    errors: list[BaseException] = field(default_factory=list)


@contextmanager
def serving(service: Service, settings: NodeSettings, bus: MemoryBus) -> Iterator[Served]:
    """What run_node does (setup, the liveliness token, run, close), with run in a thread
    and the test's StopFlag, set at the end; whatever run raised is raised here."""
    node = Node(settings, bus)
    service.setup(node)
    node.token()
    stop = StopFlag()
    served = Served(node, stop, threading.Thread())

    def target() -> None:
        try:
            service.run(node, stop)
        except BaseException as exc:
            served.errors.append(exc)

    served.thread = threading.Thread(target=target, name=settings.name, daemon=True)
    served.thread.start()
    try:
        yield served
    finally:
        stop.set()
        served.thread.join(30.0)
        node.close()
    assert not served.thread.is_alive(), "run() did not return after stop"
    if served.errors:
        raise served.errors[0]
