"""The bus interface: raw-bytes publish/subscribe and liveliness, plus delivery helpers."""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable
from typing import Protocol

Callback = Callable[[str, bytes], None]
AliveCallback = Callable[[str, bool], None]


class Handle(Protocol):
    """Something declared on the bus that can be undeclared."""

    def close(self) -> None: ...


class Publisher(Protocol):
    """A declared publisher on one key expression."""

    key: str

    def put(self, payload: bytes) -> None: ...

    def close(self) -> None: ...


class Heard(Protocol):
    """A polled subscription: the keys of samples since the last `drain`."""

    def drain(self) -> list[str]: ...

    def close(self) -> None: ...


class Polled(Protocol):
    """A polled subscription: the samples since the last `drain`, oldest first."""

    def drain(self, limit: int) -> list[tuple[str, bytes]]:
        """Up to `limit` (key, payload) samples, without waiting."""
        ...

    def close(self) -> None: ...


class Bus(Protocol):
    """What services need from a bus. Keys are concrete key expressions from schemas.topics."""

    def publisher(self, key: str, *, express: bool = False) -> Publisher: ...

    def put(self, key: str, payload: bytes) -> None: ...

    def subscribe(self, key_expr: str, callback: Callback) -> Handle:
        """`callback(key, payload)` for each sample, in arrival order with the session's other
        callbacks (for many samples that need no answer, `polled` is cheaper)."""
        ...

    def heard(self, key_expr: str, capacity: int) -> Heard:
        """Which keys matching `key_expr` had samples, polled: no callback per sample (the
        newest `capacity` samples are kept by the bus, older ones dropped)."""
        ...

    def polled(self, key_expr: str, capacity: int) -> Polled:
        """Samples matching `key_expr`, polled: nothing runs per sample in Python until
        `drain` (the bus keeps the newest `capacity`, dropping older ones). The cheapest
        intake at high rates: no thread hand-off or GIL take-over per sample."""
        ...

    def token(self, key: str) -> Handle: ...

    def watch_alive(self, key_expr: str, callback: AliveCallback) -> Handle: ...

    def close(self) -> None: ...


class Latest:
    """Latest-value delivery: keeps only the newest payload per key (a callback target)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._value: tuple[str, bytes] | None = None
        self._fresh = False
        self.received = 0

    def __call__(self, key: str, payload: bytes) -> None:
        with self._lock:
            self._value = (key, payload)
            self._fresh = True
            self.received += 1

    def get(self) -> tuple[str, bytes] | None:
        """The newest (key, payload), or None before the first."""
        with self._lock:
            return self._value

    def take(self) -> tuple[str, bytes] | None:
        """The newest (key, payload) if it arrived since the last take, else None."""
        with self._lock:
            if not self._fresh:
                return None
            self._fresh = False
            return self._value


class Queued:
    """Queued delivery: every payload in order, up to `maxlen`; older ones dropped and counted."""

    def __init__(self, maxlen: int = 10_000) -> None:
        self._cond = threading.Condition()
        self._items: collections.deque[tuple[str, bytes]] = collections.deque()
        self._maxlen = maxlen
        self.dropped = 0
        self.received = 0

    def __call__(self, key: str, payload: bytes) -> None:
        with self._cond:
            if len(self._items) >= self._maxlen:
                self._items.popleft()
                self.dropped += 1
            self._items.append((key, payload))
            self.received += 1
            self._cond.notify_all()

    def get(self, timeout: float | None = None) -> tuple[str, bytes] | None:
        """The oldest queued item, waiting up to `timeout` s; None on timeout."""
        with self._cond:
            if not self._items and not self._cond.wait_for(lambda: bool(self._items), timeout):
                return None
            return self._items.popleft()

    def drain(self) -> list[tuple[str, bytes]]:
        """Every queued item, oldest first, without waiting."""
        with self._cond:
            items = list(self._items)
            self._items.clear()
            return items

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)
