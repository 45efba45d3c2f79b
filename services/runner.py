"""The service runner all services share: settings, session, token, loop, clean stop."""

from __future__ import annotations

import gc
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from types import FrameType
from typing import Generic, Literal, Protocol, TypeVar

from pydantic import BaseModel, ConfigDict, Field

from schemas import messages as m
from schemas.codec import decode_as, encode
from schemas.errors import DecodeError
from schemas.topics import DEFAULT_ROBOT, Topic, alive_key, robot_of, topic
from services.bus.base import Bus, Handle, Publisher, Queued
from services.bus.settings import BusSettings
from services.priority import MAX_PRIORITY, realtime

M = TypeVar("M", bound=m.Message)
Delivery = Literal["queue", "latest"]


class NodeSettings(BaseModel):
    """What every service is given: its name, the robot id and how to reach the bus."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    robot: str = DEFAULT_ROBOT  # the robot id, or the group name of a service of several
    serves: tuple[str, ...] = ()  # the robots a service of several serves (a token each)
    bus: BusSettings = BusSettings()
    epoch: float | None = Field(
        default=None, description="monotonic time (s) at which the run began; default: start"
    )
    rt_priority: int = Field(
        default=0, ge=0, le=MAX_PRIORITY, description="SCHED_FIFO priority; 0: normal"
    )


@dataclass
class Counters:
    """Messages sent, received and rejected (failed validation), per topic name."""

    sent: dict[str, int] = field(default_factory=dict)
    received: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    deadline_misses: int = 0
    ticks: int = 0

    def bump(self, which: dict[str, int], name: str) -> int:
        which[name] = which.get(name, 0) + 1
        return which[name]

    def summary(self) -> str:
        def fmt(d: dict[str, int]) -> str:
            return ", ".join(f"{k}={v}" for k, v in sorted(d.items())) or "none"

        return (
            f"sent: {fmt(self.sent)}; received: {fmt(self.received)}; "
            f"rejected: {fmt(self.rejected)}; ticks {self.ticks}, "
            f"deadline misses {self.deadline_misses}"
        )


class TopicPublisher(Generic[M]):
    """Publishes one topic's messages, numbering `seq` from 0 for this publisher."""

    def __init__(self, node: Node, name: str, pub: Publisher) -> None:
        self.name = name
        self.seq = 0
        self._node = node
        self._pub = pub

    def next_seq(self) -> int:
        """The seq the next message must carry."""
        return self.seq

    def put(self, msg: M) -> None:
        self._pub.put(encode(msg))
        self.seq += 1
        self._node.counters.bump(self._node.counters.sent, self.name)


class Subscription(Generic[M]):
    """A decoded subscription: in the main thread, `drain()` gives new valid messages."""

    def __init__(self, name: str, delivery: Delivery) -> None:
        self.name = name
        self.delivery = delivery
        self.latest: M | None = None
        self._inbox: Queued = Queued()
        self._lock = threading.Lock()
        self._items: list[M] = []
        self.handle: Handle | None = None

    def _push(self, msg: M) -> None:
        with self._lock:
            if self.delivery == "latest":
                self._items = [msg]
            else:
                self._items.append(msg)

    def drain(self) -> list[M]:
        """Valid messages received since the last drain (only the newest for 'latest')."""
        with self._lock:
            items, self._items = self._items, []
        if items:
            self.latest = items[-1]
        return items


class Node:
    """One service's presence on the bus: typed publish and subscribe, counters, liveliness."""

    REJECT_LOG_FIRST = 10  # log every rejection up to this many per topic, then every 1000th

    def __init__(self, settings: NodeSettings, bus: Bus) -> None:
        self.settings = settings
        self.name = settings.name
        self.robot = settings.robot
        self.bus = bus
        self.counters = Counters()
        self.log = logging.getLogger(f"mrc.{settings.name}")
        self._handles: list[Handle] = []
        self._wake = threading.Event()
        self.epoch = settings.epoch if settings.epoch is not None else time.monotonic()

    def now(self) -> float:
        """Run time in s on the wall clock (monotonic since the run's epoch)."""
        return time.monotonic() - self.epoch

    def publisher(
        self, name: str, *, express: bool = False, robot: str | None = None, **parts: str
    ) -> TopicPublisher[M]:
        """A publisher of topic `name` for this node's robot (or `robot`, for batch nodes)."""
        key = topic(name).key(robot or self.robot, **parts)
        pub = self.bus.publisher(key, express=express)
        self._handles.append(pub)
        return TopicPublisher(self, name, pub)

    def subscribe(
        self,
        name: str,
        model: type[M],
        delivery: Delivery = "queue",
        key_expr: str | None = None,
        on_message: Callable[[M], None] | None = None,
    ) -> Subscription[M]:
        """Subscribe to topic `name` (this robot's key unless `key_expr`); bad payloads dropped.

        `on_message` runs in the bus's thread, for a service that must react at once.
        """
        t = self._checked(name, model)
        sub: Subscription[M] = Subscription(name, delivery)
        expr = key_expr or t.wildcard(self.robot)
        accept = self._decoder(name, model)

        def on_payload(key: str, payload: bytes) -> None:
            msg = accept(key, payload)
            if msg is None:
                return
            sub._push(msg)
            if on_message is not None:
                on_message(msg)
            self._wake.set()

        sub.handle = self.bus.subscribe(expr, on_payload)
        self._handles.append(sub.handle)
        return sub

    def subscribe_robots(
        self,
        name: str,
        model: type[M],
        on_message: Callable[[str, M], None],
        robots: Callable[[str], bool] | Collection[str] | None = None,
    ) -> Handle:
        """Subscribe to topic `name` of several robots; `on_message(robot, msg)` in the bus
        thread. For services that serve several robots at once.

        `robots`: a collection of robot ids (one key each, so other robots' traffic is
        filtered by Zenoh and never reaches Python), a predicate over robot ids applied to
        every robot's messages, or None for every robot.
        """
        t = self._checked(name, model)
        wanted = robots if callable(robots) else None
        accept = self._decoder(name, model)

        def on_payload(key: str, payload: bytes) -> None:
            robot = robot_of(key)
            if wanted is not None and not wanted(robot):
                return
            msg = accept(key, payload)
            if msg is None:
                return
            on_message(robot, msg)
            self._wake.set()

        if robots is None or callable(robots):
            handle = self.bus.subscribe(t.wildcard("*"), on_payload)
            self._handles.append(handle)
            return handle
        handles = [self.bus.subscribe(t.wildcard(r), on_payload) for r in robots]
        self._handles.extend(handles)
        return _Handles(handles)

    @staticmethod
    def _checked(name: str, model: type[M]) -> Topic:
        t = topic(name)
        if t.model is not model and not issubclass(model, t.model):
            raise TypeError(f"topic '{name}' carries {t.model.__name__}, not {model.__name__}")
        return t

    def _decoder(self, name: str, model: type[M]) -> Callable[[str, bytes], M | None]:
        """Validate a payload of topic `name`: the message, counted as received, or None,
        counted and logged as rejected."""

        def decode(key: str, payload: bytes) -> M | None:
            try:
                msg = decode_as(model, payload, key)
            except DecodeError as exc:
                self._reject(name, exc)
                return None
            self.counters.bump(self.counters.received, name)
            return msg

        return decode

    def _reject(self, name: str, exc: DecodeError) -> None:
        n = self.counters.bump(self.counters.rejected, name)
        if n <= self.REJECT_LOG_FIRST or n % 1000 == 0:
            self.log.warning("rejected message #%d on %s", n, exc)

    def token(self) -> Handle:
        """Declare this service's liveliness token `mrc/{robot}/alive/{name}`, and one per
        robot it serves: whoever watches a robot (the safety monitor) then knows which
        robots lose a service when this process goes, not only which group."""
        keys = dict.fromkeys(alive_key(self.name, r) for r in (self.robot, *self.settings.serves))
        handles = [self.bus.token(k) for k in keys]
        self._handles.extend(handles)
        return _Handles(handles)

    def wait_for_message(self, timeout: float) -> bool:
        """Block up to `timeout` s until any subscription receives a valid message."""
        got = self._wake.wait(timeout)
        self._wake.clear()
        return got

    def close(self) -> None:
        for h in reversed(self._handles):
            h.close()
        self._handles.clear()


class _Handles:
    """Several declarations closed as one."""

    def __init__(self, handles: list[Handle]) -> None:
        self._handles = handles

    def close(self) -> None:
        for h in self._handles:
            h.close()


class Service(Protocol):
    """The one shape of every service: `setup(node)` declares its publishers and
    subscriptions (before its liveliness token, so whoever waits for the token finds it
    listening); `run(node, stop)` runs until `stop` is set or its work is done, and cleans up
    what it started before it returns."""

    name: str

    def setup(self, node: Node) -> None: ...

    def run(self, node: Node, stop: StopFlag) -> None: ...


class StopFlag:
    """Set by SIGINT / SIGTERM (or by code); loops poll it."""

    def __init__(self) -> None:
        self.event = threading.Event()

    def install(self) -> None:
        def handler(signum: int, frame: FrameType | None) -> None:
            self.event.set()

        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, handler)
            signal.signal(signal.SIGTERM, handler)

    def set(self) -> None:
        self.event.set()

    def __bool__(self) -> bool:
        return self.event.is_set()


class Rate:
    """Absolute deadlines every `period` s for a fixed-rate loop. A wake more than a period
    late counts as a missed deadline and re-anchors the schedule instead of bursting."""

    def __init__(self, period: float) -> None:
        self.period = period
        self.deadline = time.monotonic()

    def reset(self) -> None:
        """Start the schedule again from now."""
        self.deadline = time.monotonic()

    def sleep(self) -> bool:
        """Wait for the next deadline; False when it had already passed by over a period."""
        self.deadline += self.period
        delay = self.deadline - time.monotonic()
        if delay > 0:
            sleep_until(self.deadline)
            return True
        if delay < -self.period:
            self.deadline = time.monotonic()
            return False
        return True


SLEEP_OVERSHOOT = 80e-6  # s: about what time.sleep oversleeps on Linux (normal priority)
SPIN_BELOW = 100e-6  # s: closer to the deadline than this, spin instead of sleeping


def _real_time() -> bool:
    """Whether this thread runs under SCHED_FIFO (or SCHED_RR)."""
    get = getattr(os, "sched_getscheduler", None)
    if get is None:
        return False
    return get(0) in (getattr(os, "SCHED_FIFO", -1), getattr(os, "SCHED_RR", -1))


def sleep_until(deadline: float) -> None:
    """Sleep to just short of `deadline`, then spin the rest, at normal priority; under
    SCHED_FIFO sleep all of it. A real-time thread has no timer slack and is woken at
    once, so its spin steadied nothing, yet it cost a 1 kHz simulator a third of its
    loop's CPU on two cores the real-time services already keep busy."""
    if _real_time():
        remaining = deadline - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)
        return
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return
        if remaining > SPIN_BELOW:
            time.sleep(remaining - SLEEP_OVERSHOOT)


def run_node(
    service: Service,
    settings: NodeSettings,
    bus_factory: Callable[[BusSettings], Bus],
    stop: StopFlag | None = None,
) -> Counters:
    """Run `service` as its own node until SIGINT/SIGTERM (or `stop`) or its work is done:
    real-time priority, the bus, setup, the liveliness token, run, then a clean close."""
    stop = stop if stop is not None else StopFlag()  # an unset flag is falsy
    stop.install()
    realtime(settings.rt_priority, settings.name)  # before the bus starts its threads
    bus = bus_factory(settings.bus)
    node = Node(settings, bus)
    try:
        service.setup(node)
        # Start-up's objects (modules, schemas) out of the collector's reach: a full
        # collection over them would cost a 1 kHz loop several periods.
        gc.freeze()
        node.token()
        node.log.info("%s up (group %s)", service.name, settings.robot)
        service.run(node, stop)
    finally:
        node.log.info(
            "%s stopping; %s; cpu %.2f s",
            service.name,
            node.counters.summary(),
            time.process_time(),
        )
        node.close()
        bus.close()
    return node.counters
