"""An in-memory bus for unit tests: same interface, synchronous delivery, Zenoh key matching."""

from __future__ import annotations

import collections
import threading
from dataclasses import dataclass, field

import zenoh

from services.bus.base import AliveCallback, Callback


def matches(key_expr: str, key: str) -> bool:
    """Does concrete `key` match key expression `key_expr` (`*`, `**`)?"""
    return bool(zenoh.KeyExpr(key_expr).intersects(zenoh.KeyExpr(key)))


@dataclass
class _Sub:
    key_expr: str
    callback: Callback
    bus: MemoryBus

    def close(self) -> None:
        self.bus._remove_sub(self)


@dataclass
class _Watch:
    key_expr: str
    callback: AliveCallback
    bus: MemoryBus

    def close(self) -> None:
        self.bus._remove_watch(self)


@dataclass
class _Token:
    key: str
    bus: MemoryBus
    closed: bool = False

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.bus._drop_token(self.key)


@dataclass
class _Polled:
    key_expr: str
    samples: collections.deque[tuple[str, bytes]]
    bus: MemoryBus

    def drain(self, limit: int) -> list[tuple[str, bytes]]:
        with self.bus._lock:
            n = min(limit, len(self.samples))
            return [self.samples.popleft() for _ in range(n)]

    def close(self) -> None:
        self.bus._remove_polled(self)


@dataclass
class _Heard:
    """Which keys were heard: the keys of a polled subscription's samples."""

    polled: _Polled

    def drain(self) -> list[str]:
        return [k for k, _ in self.polled.drain(len(self.polled.samples))]

    def close(self) -> None:
        self.polled.close()


@dataclass
class _Publisher:
    key: str
    bus: MemoryBus

    def put(self, payload: bytes) -> None:
        self.bus.put(self.key, payload)

    def close(self) -> None:
        pass


@dataclass
class MemoryBus:
    """Delivers each put to every matching subscriber, in the caller's thread, in the order
    of the puts (a put from inside a callback is delivered after the current one)."""

    subs: list[_Sub] = field(default_factory=list)
    polls: list[_Polled] = field(default_factory=list)
    watches: list[_Watch] = field(default_factory=list)
    tokens: dict[str, int] = field(default_factory=dict)
    _lock: threading.RLock = field(default_factory=threading.RLock)
    _delivering: threading.local = field(default_factory=threading.local)

    def publisher(self, key: str, *, express: bool = False) -> _Publisher:
        return _Publisher(key, self)

    def put(self, key: str, payload: bytes) -> None:
        with self._lock:
            targets = [s for s in self.subs if matches(s.key_expr, key)]
            for p in self.polls:
                if matches(p.key_expr, key):
                    p.samples.append((key, bytes(payload)))
        # A callback that puts (a lockstep done that steps the master) must not have its
        # message overtake the one being delivered: as on a real bus, every subscriber sees
        # messages in the order they were put. Puts made while this thread delivers wait
        # their turn.
        pending: collections.deque[tuple[list[_Sub], str, bytes]] | None = getattr(
            self._delivering, "pending", None
        )
        item = (targets, key, bytes(payload))
        if pending is not None:
            pending.append(item)
            return
        pending = self._delivering.pending = collections.deque([item])
        try:
            while pending:
                subs, k, data = pending.popleft()
                for sub in subs:
                    sub.callback(k, data)
        finally:
            self._delivering.pending = None

    def heard(self, key_expr: str, capacity: int) -> _Heard:
        return _Heard(self.polled(key_expr, capacity))

    def polled(self, key_expr: str, capacity: int) -> _Polled:
        p = _Polled(key_expr, collections.deque(maxlen=capacity), self)
        with self._lock:
            self.polls.append(p)
        return p

    def _remove_polled(self, p: _Polled) -> None:
        with self._lock:
            if p in self.polls:
                self.polls.remove(p)

    def subscribe(self, key_expr: str, callback: Callback) -> _Sub:
        sub = _Sub(key_expr, callback, self)
        with self._lock:
            self.subs.append(sub)
        return sub

    def token(self, key: str) -> _Token:
        with self._lock:
            self.tokens[key] = self.tokens.get(key, 0) + 1
            first = self.tokens[key] == 1
            watches = [w for w in self.watches if matches(w.key_expr, key)]
        if first:
            for w in watches:
                w.callback(key, True)
        return _Token(key, self)

    def watch_alive(self, key_expr: str, callback: AliveCallback) -> _Watch:
        w = _Watch(key_expr, callback, self)
        with self._lock:
            self.watches.append(w)
            present = [k for k in self.tokens if matches(key_expr, k)]
        for k in present:
            callback(k, True)
        return w

    def close(self) -> None:
        with self._lock:
            self.subs.clear()
            self.watches.clear()

    def _drop_token(self, key: str) -> None:
        with self._lock:
            self.tokens[key] -= 1
            gone = self.tokens[key] == 0
            if gone:
                del self.tokens[key]
            watches = [w for w in self.watches if matches(w.key_expr, key)]
        if gone:
            for w in watches:
                w.callback(key, False)

    def _remove_sub(self, sub: _Sub) -> None:
        with self._lock:
            if sub in self.subs:
                self.subs.remove(sub)

    def _remove_watch(self, w: _Watch) -> None:
        with self._lock:
            if w in self.watches:
                self.watches.remove(w)
