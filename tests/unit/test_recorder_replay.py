"""Replay on the in-memory bus with a fake clock: spacing / rate, topic filter, robot remap."""

from __future__ import annotations

from pathlib import Path

import pytest

from schemas import messages as m
from schemas.codec import encode
from schemas.errors import LogError, UnknownTopicError
from services.bus import MemoryBus, Queued
from services.recorder.routing import Routing, RoutingOptions
from services.replay import replay, topic_filter

MS = 1_000_000


class FakeTime:
    def __init__(self) -> None:
        self.now = 100.0
        self.sleeps: list[float] = []

    def clock(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.now += s


def make_log(tmp_path: Path) -> Path:
    r = Routing(RoutingOptions(out=tmp_path))
    for i in range(5):  # stick every 100 ms of log time, motor in between
        r.handle(100 * MS * i, "mrc/r1/stick", encode(m.StickInput(seq=i, t=0.0, left=0, right=0)))
        cmd = m.MotorCommand(seq=i, t=0.0, torque_l=0.0, torque_r=0.0)
        r.handle(100 * MS * i + 50 * MS, "mrc/r1/motor", encode(cmd))
    r.handle(
        500 * MS, "mrc/r1/done/controller", encode(m.TickDone(seq=0, t=0, tick=0, service="c"))
    )
    r.close_all()
    (path,) = tmp_path.iterdir()
    return path


@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_spacing_divided_by_rate(tmp_path: Path, rate: float) -> None:
    path = make_log(tmp_path)
    bus = MemoryBus()
    q = Queued()
    bus.subscribe("mrc/**", q)
    ft = FakeTime()
    s = replay(path, bus, rate=rate, clock=ft.clock, sleep=ft.sleep)
    items = q.drain()
    assert [k for k, _ in items[:3]] == ["mrc/r1/stick", "mrc/r1/motor", "mrc/r1/stick"]
    assert len(items) == 11
    assert s.sent == {"stick": 5, "motor": 5, "done": 1}
    assert s.log_span_s == pytest.approx(0.5)
    assert s.wall_s == pytest.approx(0.5 / rate)
    assert ft.sleeps == pytest.approx([0.05 / rate] * 10)


def test_flat_out_filter_and_remap(tmp_path: Path) -> None:
    path = make_log(tmp_path)
    bus = MemoryBus()
    q = Queued()
    bus.subscribe("mrc/**", q)
    ft = FakeTime()
    s = replay(path, bus, rate=0, topics=topic_filter(["stick,done"]), robot="r7",
               clock=ft.clock, sleep=ft.sleep)  # fmt: skip
    assert ft.sleeps == []
    keys = [k for k, _ in q.drain()]
    assert keys == ["mrc/r7/stick"] * 5 + ["mrc/r7/done/controller"]
    assert s.skipped == 5
    assert "replayed 6 messages" in s.text()


def test_payloads_are_the_recorded_bytes(tmp_path: Path) -> None:
    path = make_log(tmp_path)
    bus = MemoryBus()
    q = Queued()
    bus.subscribe("mrc/r1/stick", q)
    replay(path, bus, rate=0)
    assert [p for _, p in q.drain()] == [
        encode(m.StickInput(seq=i, t=0.0, left=0, right=0)) for i in range(5)
    ]


def test_refusals(tmp_path: Path) -> None:
    with pytest.raises(UnknownTopicError, match="sticks"):
        topic_filter(["sticks"])
    path = make_log(tmp_path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-40])
    with pytest.raises(LogError, match=r"cut\.mcap: .*mrc log recover"):
        replay(cut, MemoryBus(), rate=0)
