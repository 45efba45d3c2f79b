"""Readiness of launched services: liveliness tokens seen on the router, output lines seen."""

from __future__ import annotations

import re
import threading
from collections.abc import Callable

from schemas.topics import alive_key, alive_wildcard, parse_alive
from services.bus import Bus, BusSettings, Handle, open_bus
from services.launch.plan import Readiness

AliveChange = Callable[[str, str, bool], None]  # (robot, service, present)


class AliveWatcher:
    """Tracks every liveliness token `mrc/*/alive/*` on the bus; calls `on_change` from Zenoh's
    thread on each appearance and disappearance (tokens already there come first)."""

    def __init__(
        self,
        settings: BusSettings,
        on_change: AliveChange,
        bus_factory: Callable[[BusSettings], Bus] = open_bus,
    ) -> None:
        self._lock = threading.Lock()
        self._present: set[tuple[str, str]] = set()
        self._on_change = on_change
        self._bus = bus_factory(settings)
        self._handle: Handle | None = self._bus.watch_alive(alive_wildcard("*"), self._changed)

    def _changed(self, key: str, present: bool) -> None:
        parsed = parse_alive(key)
        if parsed is None:
            return
        with self._lock:
            if present:
                self._present.add(parsed)
            else:
                self._present.discard(parsed)
        self._on_change(parsed[0], parsed[1], present)

    def present(self, robot: str, service: str) -> bool:
        """Is the token of `service` on `robot` there now?"""
        with self._lock:
            return (robot, service) in self._present

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None
            self._bus.close()


class LineMatcher:
    """Readiness by output: the first line matching the regex makes a service ready."""

    def __init__(self, pattern: str) -> None:
        self._re = re.compile(pattern)

    def __call__(self, line: str) -> bool:
        return self._re.search(line) is not None


def describe(readiness: Readiness, robot: str) -> str:
    """What a service is waiting for, for messages: the token key or the line pattern."""
    if readiness.alive is not None:
        return f"liveliness token {alive_key(readiness.alive, robot)}"
    if readiness.line is not None:
        return f"an output line matching /{readiness.line}/"
    return "its start"
