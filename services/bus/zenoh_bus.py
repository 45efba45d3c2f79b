"""The Zenoh implementation of the bus."""

from __future__ import annotations

import logging
import sys
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from schemas.errors import BusError
from services.bus.base import AliveCallback, Callback
from services.bus.settings import BusSettings, zenoh_config

log = logging.getLogger(__name__)


class _Handle:
    def __init__(self, obj: zenoh.Subscriber[Any] | zenoh.LivelinessToken) -> None:
        self._obj: zenoh.Subscriber[Any] | zenoh.LivelinessToken | None = obj

    def close(self) -> None:
        if self._obj is not None:
            try:
                self._obj.undeclare()
            except zenoh.ZError as exc:  # the session may already be closed
                log.debug("undeclare: %s", exc)
            self._obj = None


class _Ring(_Handle):
    """A subscriber on a ring channel: Zenoh keeps the newest samples, nothing runs per
    sample in Python; a thread of ours takes them."""

    def __init__(self, session: zenoh.Session, key_expr: str, capacity: int) -> None:
        super().__init__(session.declare_subscriber(key_expr, zenoh.handlers.RingChannel(capacity)))

    def _take(self, limit: int) -> list[zenoh.Sample]:
        out: list[zenoh.Sample] = []
        sub = self._obj
        if not isinstance(sub, zenoh.Subscriber):
            return out
        for _ in range(limit):
            sample = sub.try_recv()
            if sample is None:
                break
            out.append(sample)
        return out


class _Polled(_Ring):
    def drain(self, limit: int) -> list[tuple[str, bytes]]:
        return [(str(s.key_expr), s.payload.to_bytes()) for s in self._take(limit)]


class _Heard(_Ring):
    """Which keys were heard: no payload is copied."""

    def drain(self) -> list[str]:
        return [str(s.key_expr) for s in self._take(sys.maxsize)]


class _Publisher:
    """A declared publisher. Puts (often from a receive callback) and the undeclare (from
    the thread that closes the node) are serialised: zenoh-python refuses to undeclare a
    publisher that another thread is putting on ('Already borrowed', which aborted a
    service that was stopped while busy). A put after close is dropped."""

    def __init__(self, session: zenoh.Session, key: str, express: bool) -> None:
        self.key = key
        self._lock = threading.Lock()
        # BLOCK: a robot's messages are not dropped silently when a queue fills.
        self._pub: zenoh.Publisher | None = session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            express=express,
        )

    def put(self, payload: bytes) -> None:
        with self._lock:
            if self._pub is not None:
                self._pub.put(payload)

    def close(self) -> None:
        with self._lock:
            pub, self._pub = self._pub, None
            if pub is None:
                return
            try:
                pub.undeclare()
            except zenoh.ZError as exc:
                log.debug("undeclare publisher %s: %s", self.key, exc)


class ZenohBus:
    """A Zenoh session behind the Bus interface.

    Ordered callbacks run directly in Zenoh's receive task, in the order the samples arrived
    on the link: zenoh-python would otherwise run each subscriber's callback on its own
    thread, and a message could be handled before one that arrived earlier on another key
    (lockstep relies on that order). Running them there rather than handing them to a
    thread of ours saves a thread wake-up per message, the largest cost of a lockstep tick
    after the round trip itself. Callbacks must therefore be short and must not wait for
    another message: the link's next sample waits for them.
    """

    def __init__(self, settings: BusSettings) -> None:
        self.settings = settings
        # Zenoh's own log (a link closed, a lease expired) on stderr, in the service's log:
        # errors by default, more with RUST_LOG (e.g. RUST_LOG=zenoh=warn).
        zenoh.try_init_log_from_env()
        try:
            self.session = zenoh.open(zenoh_config(settings))
        except zenoh.ZError as exc:
            where = ", ".join(settings.connect) or "(no endpoint)"
            raise BusError(f"cannot open a Zenoh session to {where}: {exc}") from exc
        self._closed = False

    @staticmethod
    def _direct(fn: Callable[[zenoh.Sample], None]) -> zenoh.handlers.Callback[zenoh.Sample]:
        """`fn` as a callback run in Zenoh's receive task, in arrival order."""
        return zenoh.handlers.Callback(fn, indirect=False)

    def publisher(self, key: str, *, express: bool = False) -> _Publisher:
        return _Publisher(self.session, key, express)

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def subscribe(self, key_expr: str, callback: Callback) -> _Handle:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                callback(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:  # a callback's bug must not stop the receive task
                log.exception("subscriber callback on %s failed", sample.key_expr)

        return _Handle(self.session.declare_subscriber(key_expr, self._direct(on_sample)))

    def heard(self, key_expr: str, capacity: int) -> _Heard:
        return _Heard(self.session, key_expr, capacity)

    def polled(self, key_expr: str, capacity: int) -> _Polled:
        return _Polled(self.session, key_expr, capacity)

    def token(self, key: str) -> _Handle:
        return _Handle(self.session.liveliness().declare_token(key))

    def watch_alive(self, key_expr: str, callback: AliveCallback) -> _Handle:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                log.exception("liveliness callback on %s failed", sample.key_expr)

        sub = self.session.liveliness().declare_subscriber(
            key_expr, self._direct(on_sample), history=True
        )
        return _Handle(sub)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.session.close()
