"""Replay a log onto the bus: the recorded payloads, with their log-time spacing divided by a
rate, optionally only some topics and under another robot id (`mrc replay`)."""

from __future__ import annotations

import struct
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader

from schemas.errors import LogError, UnknownTopicError
from schemas.topics import TOPICS, parse_key, parts_of
from services.bus.base import Bus, Publisher


@dataclass
class ReplaySummary:
    """What a replay sent: per topic name, how long it took and over what log span."""

    path: Path
    sent: dict[str, int] = field(default_factory=dict)
    skipped: int = 0  # messages on channels filtered out or not in the registry
    wall_s: float = 0.0
    log_span_s: float = 0.0

    @property
    def messages(self) -> int:
        return sum(self.sent.values())

    def text(self) -> str:
        per = ", ".join(f"{k}: {v}" for k, v in sorted(self.sent.items())) or "nothing"
        speed = f"{self.log_span_s / self.wall_s:.2f}x" if self.wall_s > 0 else "-"
        return (
            f"replayed {self.messages} messages from {self.path} ({per}); "
            f"skipped {self.skipped}; {self.wall_s:.3f} s for {self.log_span_s:.3f} s of log "
            f"({speed} real time)"
        )


def topic_filter(names: Iterable[str] | None) -> set[str] | None:
    """Topic names from `--topics` values (repeatable, comma-separated); None = all."""
    if not names:
        return None
    wanted = {n.strip() for v in names for n in v.split(",") if n.strip()}
    unknown = sorted(wanted - set(TOPICS))
    if unknown:
        raise UnknownTopicError(
            f"unknown topic(s) {', '.join(unknown)} (known: {', '.join(TOPICS)})"
        )
    return wanted


def _target(key: str, topics: set[str] | None, robot: str | None) -> tuple[str, str] | None:
    """(topic name, key to publish on) for a recorded channel, or None to skip it."""
    try:
        old_robot, t = parse_key(key)
    except UnknownTopicError:
        return None
    if topics is not None and t.name not in topics:
        return None
    if robot is None or robot == old_robot:
        return t.name, key
    return t.name, t.key(robot, **parts_of(key, t))


def replay(
    path: Path,
    bus: Bus,
    rate: float = 1.0,
    topics: set[str] | None = None,
    robot: str | None = None,
    stop: Callable[[], bool] = lambda: False,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> ReplaySummary:
    """Publish the messages of `path` in log-time order; `rate` 0 = as fast as possible."""
    if rate < 0:
        raise LogError(str(path), f"rate must be >= 0, got {rate}")
    summary = ReplaySummary(path)
    try:
        f = open(path, "rb")  # noqa: SIM115  (closed in finally)
    except OSError as exc:
        raise LogError(str(path), f"cannot open: {exc.strerror or exc}") from exc
    start = clock()
    pacer = _Pacer(rate, start, clock, sleep)
    sender = _Sender(bus, summary, topics, robot)
    try:
        reader = make_reader(f)
        for _schema, channel, msg in reader.iter_messages(log_time_order=True):
            if stop():
                break
            route = sender.route(channel.id, channel.topic)
            if route is None:
                summary.skipped += 1
                continue
            pacer.wait(msg.log_time)
            sender.put(route, msg.data)
    except (McapError, ValueError, OSError, EOFError, struct.error) as exc:
        raise LogError(
            str(path), f"cannot read as a finished MCAP log ({exc}); try `mrc log recover`"
        ) from exc
    finally:
        f.close()
        sender.close()
    summary.wall_s = clock() - start
    if pacer.first is not None and pacer.last is not None:
        summary.log_span_s = (pacer.last - pacer.first) / 1e9
    return summary


class _Pacer:
    """Keeps the log-time spacing of the sent messages, divided by `rate` (0: no waiting)."""

    def __init__(
        self,
        rate: float,
        start: float,
        clock: Callable[[], float],
        sleep: Callable[[float], None],
    ) -> None:
        self.rate = rate
        self.start = start
        self.clock = clock
        self.sleep = sleep
        self.first: int | None = None  # log time (ns) of the first message sent
        self.last: int | None = None

    def wait(self, log_time: int) -> None:
        """Until the moment the message logged at `log_time` is due."""
        if self.first is None:
            self.first = log_time
        self.last = log_time
        if self.rate > 0:
            delay = self.start + (log_time - self.first) / 1e9 / self.rate - self.clock()
            if delay > 0:
                self.sleep(delay)


class _Sender:
    """Where each recorded channel goes (topic filter, robot renaming) and the publishers."""

    def __init__(
        self, bus: Bus, summary: ReplaySummary, topics: set[str] | None, robot: str | None
    ) -> None:
        self.bus = bus
        self.summary = summary
        self.topics = topics
        self.robot = robot
        self.pubs: dict[str, Publisher] = {}
        self.routes: dict[int, tuple[str, str] | None] = {}

    def route(self, channel_id: int, topic: str) -> tuple[str, str] | None:
        """(topic name, key to publish on) for a channel, or None to skip its messages."""
        if channel_id not in self.routes:
            self.routes[channel_id] = _target(topic, self.topics, self.robot)
        return self.routes[channel_id]

    def put(self, route: tuple[str, str], data: bytes) -> None:
        name, key = route
        pub = self.pubs.get(key)
        if pub is None:
            pub = self.pubs[key] = self.bus.publisher(key)
        pub.put(data)
        self.summary.sent[name] = self.summary.sent.get(name, 0) + 1

    def close(self) -> None:
        for p in self.pubs.values():
            p.close()
