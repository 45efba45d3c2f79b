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
    pubs: dict[str, Publisher] = {}
    routes: dict[int, tuple[str, str] | None] = {}
    first: int | None = None
    last: int | None = None
    try:
        f = open(path, "rb")  # noqa: SIM115  (closed in finally)
    except OSError as exc:
        raise LogError(str(path), f"cannot open: {exc.strerror or exc}") from exc
    start = clock()
    try:
        reader = make_reader(f)
        for _schema, channel, msg in reader.iter_messages(log_time_order=True):
            if stop():
                break
            if channel.id not in routes:
                routes[channel.id] = _target(channel.topic, topics, robot)
            route = routes[channel.id]
            if route is None:
                summary.skipped += 1
                continue
            name, key = route
            if first is None:
                first = msg.log_time
            last = msg.log_time
            if rate > 0:
                delay = start + (msg.log_time - first) / 1e9 / rate - clock()
                if delay > 0:
                    sleep(delay)
            pub = pubs.get(key)
            if pub is None:
                pub = pubs[key] = bus.publisher(key)
            pub.put(msg.data)
            summary.sent[name] = summary.sent.get(name, 0) + 1
    except (McapError, ValueError, OSError, EOFError, struct.error) as exc:
        raise LogError(
            str(path), f"cannot read as a finished MCAP log ({exc}); try `mrc log recover`"
        ) from exc
    finally:
        f.close()
        for p in pubs.values():
            p.close()
    summary.wall_s = clock() - start
    if first is not None and last is not None:
        summary.log_span_s = (last - first) / 1e9
    return summary
