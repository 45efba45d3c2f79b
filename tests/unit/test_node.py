"""The node layer on the in-memory bus: typed publish, rejection of bad payloads, liveliness."""

from __future__ import annotations

import logging
import time

import pytest

from schemas import messages as m
from schemas.codec import encode
from services.bus import Latest, MemoryBus, Queued
from services.runner import Node, NodeSettings, Rate


def make_node(bus: MemoryBus, name: str = "test") -> Node:
    return Node(NodeSettings(name=name), bus)


def test_publish_numbers_seq_and_counts() -> None:
    bus = MemoryBus()
    q = Queued()
    bus.subscribe("mrc/r1/stick", q)
    node = make_node(bus)
    pub = node.publisher("stick")
    for i in range(3):
        pub.put(m.StickInput(seq=pub.next_seq(), t=i * 0.01, left=0.1, right=0.2))
    items = q.drain()
    assert [k for k, _ in items] == ["mrc/r1/stick"] * 3
    assert node.counters.sent == {"stick": 3}
    assert pub.next_seq() == 3


@pytest.mark.parametrize(
    ("payload", "field"),
    [
        (b"\xff\xfe not json", "<payload>"),
        (b'{"seq":0,"t":0,"left":0,"right":0,"turbo":true}', "turbo"),
        (b'{"seq":0,"t":0,"left":NaN,"right":0}', "left"),
        (b'{"seq":0,"t":0,"left":1.5,"right":0}', "left"),
    ],
)
def test_bad_payload_is_counted_logged_and_skipped(
    payload: bytes, field: str, caplog: pytest.LogCaptureFixture
) -> None:
    bus = MemoryBus()
    node = make_node(bus, "controller")
    sub = node.subscribe("stick", m.StickInput)
    good = m.StickInput(seq=0, t=0.0, left=0.3, right=0.3)
    with caplog.at_level(logging.WARNING):
        bus.put("mrc/r1/stick", payload)
        bus.put("mrc/r1/stick", encode(good))
    assert sub.drain() == [good]
    assert node.counters.rejected == {"stick": 1}
    assert node.counters.received == {"stick": 1}
    assert any(field in r.getMessage() and "mrc/r1/stick" in r.getMessage() for r in caplog.records)


def test_latest_delivery_keeps_newest() -> None:
    bus = MemoryBus()
    node = make_node(bus)
    sub = node.subscribe("stick", m.StickInput, delivery="latest")
    for i in range(5):
        bus.put("mrc/r1/stick", encode(m.StickInput(seq=i, t=0.0, left=0, right=0)))
    got = sub.drain()
    assert [g.seq for g in got] == [4]
    assert sub.latest is not None
    assert sub.latest.seq == 4
    assert sub.drain() == []


def test_other_robot_not_delivered() -> None:
    bus = MemoryBus()
    node = make_node(bus)
    sub = node.subscribe("stick", m.StickInput)
    bus.put("mrc/r2/stick", encode(m.StickInput(seq=0, t=0.0, left=0, right=0)))
    assert sub.drain() == []


def test_wrong_model_for_topic() -> None:
    with pytest.raises(TypeError, match="StickInput"):
        make_node(MemoryBus()).subscribe("stick", m.MotorCommand)


def test_liveliness_token_and_watch() -> None:
    bus = MemoryBus()
    seen: list[tuple[str, bool]] = []
    bus.watch_alive("mrc/r1/alive/*", lambda k, alive: seen.append((k, alive)))
    node = make_node(bus, "controller")
    node.token()
    node.close()
    assert seen == [("mrc/r1/alive/controller", True), ("mrc/r1/alive/controller", False)]


def test_latest_and_queued_helpers() -> None:
    lat = Latest()
    assert lat.take() is None
    lat("k", b"1")
    lat("k", b"2")
    assert lat.take() == ("k", b"2")
    assert lat.take() is None
    assert lat.get() == ("k", b"2")
    q = Queued(maxlen=2)
    for i in range(3):
        q("k", bytes([i]))
    assert q.dropped == 1
    assert q.get(0.0) == ("k", b"\x01")
    assert len(q) == 1


def test_rate_keeps_absolute_deadlines_and_counts_a_late_wake() -> None:
    rate = Rate(0.002)
    for _ in range(10):
        before = rate.deadline
        on_time = rate.sleep()
        assert time.monotonic() >= rate.deadline  # never early
        if on_time:  # the next deadline is the last one plus a period, not now plus one
            assert rate.deadline == before + 0.002
    rate.deadline = time.monotonic() - 0.01  # the loop stalled for five periods
    assert not rate.sleep()  # a miss, re-anchored on now rather than five quick ticks
    assert rate.deadline >= time.monotonic() - 0.002
