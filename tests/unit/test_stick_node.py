"""The stick service on the in-memory bus: a script source published at the stick period with
consecutive seq and its values at each message's t; an explicit zero (deadman off) when the
script is over and when the service stops; as a lockstep follower, a clock tick answered by
its stick messages and then its `done`; with `--source run`, the operator named by the run
start event."""

from __future__ import annotations

import itertools
import threading
from pathlib import Path

import pytest

from schemas.codec import decode_as, encode
from schemas.config import Config
from schemas.messages import ClockTick, RunEvent, StickInput, TickDone, TruthState
from schemas.topics import key
from services.bus import MemoryBus
from services.runner import NodeSettings
from services.stick.node import StickService, StickSettings
from tests.support.nodes import serving
from tests.support.procs import wait_until
from tests.support.trials import short_spec

CFG = Config()
PERIOD = CFG.timing.stick_period  # s
DT = CFG.timing.control_period  # s, one lockstep tick


class Wire:
    """What was put on the subscribed keys, decoded, in the order it was put."""

    def __init__(self, bus: MemoryBus) -> None:
        self._lock = threading.Lock()
        self._items: list[tuple[str, StickInput | TickDone]] = []
        self.bus = bus

    def listen(self, k: str, model: type[StickInput] | type[TickDone]) -> None:
        def on(key_: str, payload: bytes) -> None:
            msg = decode_as(model, payload, key_)
            with self._lock:
                self._items.append((key_, msg))

        self.bus.subscribe(k, on)

    @property
    def items(self) -> list[tuple[str, StickInput | TickDone]]:
        with self._lock:
            return list(self._items)

    def sticks(self, robot: str = "r1") -> list[StickInput]:
        k = key("stick", robot)
        return [m for kk, m in self.items if kk == k and isinstance(m, StickInput)]

    def take(self) -> list[tuple[str, StickInput | TickDone]]:
        with self._lock:
            items, self._items = self._items, []
        return items


def ramp(tmp_path: Path, end: float) -> Path:
    """A script: left from 0 to 1 and right from 0 to -1, linearly over [0, end] s."""
    path = tmp_path / "ramp.csv"
    path.write_text(f"# interpolate: linear\nt,left,right\n0,0,0\n{end},1,-1\n", encoding="utf-8")
    return path


def check_ramp(s: StickInput, end: float) -> None:
    """The ramp's value at the message's own t (before its end), else released."""
    if s.t <= end:
        assert s.left == pytest.approx(s.t / end, abs=1e-12)
        assert s.right == pytest.approx(-s.t / end, abs=1e-12)
        assert s.deadman
    else:
        assert (s.left, s.right, s.deadman) == (0.0, 0.0, False)


def test_script_is_published_at_the_stick_period_and_stop_sends_an_explicit_zero(
    tmp_path: Path,
) -> None:
    end = 100.0  # s: the script is still running when the service stops
    script = ramp(tmp_path, end)
    bus = MemoryBus()
    wire = Wire(bus)
    wire.listen(key("stick", "r1"), StickInput)
    svc = StickService(StickSettings(source=f"script:{script}"), CFG)
    with serving(svc, NodeSettings(name="stick"), bus):
        wait_until(lambda: len(wire.sticks()) >= 15, 60.0, "15 stick messages")
    got = wire.sticks()
    *regular, last = got
    assert [s.seq for s in got] == list(range(len(got)))
    assert all(s.source == f"script:{script}" for s in got)
    for s in regular:
        check_ramp(s, end)
        assert s.left > 0.0  # t > 0: the ramp has moved
    # Fixed-rate deadlines from the start, never early: message k at t >= (k+1) periods.
    assert all(s.t >= (s.seq + 1) * PERIOD for s in regular)
    assert all(b.t > a.t for a, b in itertools.pairwise(got))
    # The service stopped: an explicit zero, deadman off, the next seq.
    assert (last.left, last.right, last.deadman) == (0.0, 0.0, False)


def test_a_finished_script_is_released(tmp_path: Path) -> None:
    end = 0.1  # s
    script = ramp(tmp_path, end)
    bus = MemoryBus()
    wire = Wire(bus)
    wire.listen(key("stick", "r1"), StickInput)
    svc = StickService(StickSettings(source=f"script:{script}"), CFG)
    with serving(svc, NodeSettings(name="stick"), bus):
        wait_until(
            lambda: sum(s.t > end for s in wire.sticks()) >= 3, 60.0, "messages after the end"
        )
    *regular, _ = wire.sticks()
    for s in regular:
        check_ramp(s, end)
    assert not regular[-1].deadman  # still published every period, released


def clock(bus: MemoryBus, group: str, seq: int, tick: int) -> None:
    bus.put(key("clock", group), encode(ClockTick(seq=seq, t=tick * DT, tick=tick, dt=DT)))


def test_lockstep_follower_answers_a_due_tick_with_its_sticks_then_done(
    tmp_path: Path,
) -> None:
    end = 1.0
    script = ramp(tmp_path, end)
    bus = MemoryBus()
    robots = ("r1", "r2")
    wire = Wire(bus)
    for r in robots:
        wire.listen(key("stick", r), StickInput)
    wire.listen(key("done", "g", service="stick"), TickDone)
    svc = StickService(
        StickSettings(robots=robots, group="g", lockstep=True, source=f"script:{script}"), CFG
    )
    every = round(PERIOD / DT)
    assert svc.period_ticks == every == 10
    with serving(svc, NodeSettings(name="stick", robot="g", serves=robots), bus) as served:
        for seq, tick in enumerate((0, 5, 10, 15, 20)):
            clock(bus, "g", seq, tick)
            # The follower works in the clock's callback: it is done when the put returns.
            items = wire.take()
            if tick % every:
                assert items == [], f"tick {tick} is not the stick's"
                continue
            keys = [k for k, _ in items]
            assert keys == [
                key("stick", "r1"),
                key("stick", "r2"),
                key("done", "g", service="stick"),
            ]
            *sticks, (_, done) = items
            assert isinstance(done, TickDone)
            assert (done.tick, done.t, done.service, done.seq) == (
                tick,
                tick * DT,
                "stick",
                tick // every,
            )
            for _, s in sticks:
                assert isinstance(s, StickInput)
                assert (s.t, s.seq) == (tick * DT, tick // every)
                check_ramp(s, end)
        assert not served.errors
    # Stopping releases every robot, stamped with the last tick's time.
    final = wire.take()
    assert [k for k, _ in final] == [key("stick", "r1"), key("stick", "r2")]
    for _, s in final:
        assert isinstance(s, StickInput)
        assert (s.left, s.right, s.deadman, s.t, s.seq) == (0.0, 0.0, False, 20 * DT, 3)


def run_event(robot: str, operator: str, kind: str, seq: int) -> RunEvent:
    start = short_spec(operator=operator, robot=robot, run_id=f"run-{robot}").start_event(
        seq, 0.0, CFG, "test"
    )
    return start.model_copy(update={"kind": kind})


def test_source_run_takes_each_robots_operator_from_its_run_start(tmp_path: Path) -> None:
    end = 1.0
    script = ramp(tmp_path, end)
    bus = MemoryBus()
    robots = ("r1", "r2")
    wire = Wire(bus)
    for r in robots:
        wire.listen(key("stick", r), StickInput)
    svc = StickService(StickSettings(robots=robots, group="g", lockstep=True, source="run"), CFG)
    with serving(svc, NodeSettings(name="stick", robot="g", serves=robots), bus):
        clock(bus, "g", 0, 0)  # no run yet: each robot released once
        clock(bus, "g", 1, 10)  # ... and only once
        before = {r: wire.sticks(r) for r in robots}
        for r in robots:
            (s,) = before[r]
            assert (s.left, s.right, s.deadman, s.source) == (0.0, 0.0, False, "run")
        bus.put(key("run", "r1"), encode(run_event("r1", f"script:{script}", "start", 0)))
        bus.put(key("run", "r2"), encode(run_event("r2", "2", "start", 0)))
        # A synthetic operator watches the robot: the tick's truth comes before its clock.
        truth = TruthState(
            seq=0, t=20 * DT, x=0.0, y=0.0, phi=0.0, v=0.0, omega=0.0, accel=0.0,
            lat_accel=0.0, tilt=0.0, slide=0.0, toppled=False, contact=False, clearance=0.21,
        )  # fmt: skip
        bus.put(key("truth", "r2"), encode(truth))
        clock(bus, "g", 2, 20)
        (s1,) = wire.sticks("r1")[1:]
        (s2,) = wire.sticks("r2")[1:]
        assert s1.source == f"script:{script}"
        check_ramp(s1, end)
        assert s1.t == 20 * DT
        assert s2.source == "operator:2"  # a profile number names a synthetic operator
        assert s2.deadman
        assert -1.0 <= s2.left <= 1.0
        assert -1.0 <= s2.right <= 1.0
        # r1's run ends: released once, then silent; r2 goes on.
        bus.put(key("run", "r1"), encode(run_event("r1", f"script:{script}", "end", 1)))
        bus.put(key("truth", "r2"), encode(truth.model_copy(update={"seq": 1, "t": 30 * DT})))
        clock(bus, "g", 3, 30)
        bus.put(key("truth", "r2"), encode(truth.model_copy(update={"seq": 2, "t": 40 * DT})))
        clock(bus, "g", 4, 40)
        after = wire.sticks("r1")[2:]
        assert [(s.t, s.deadman, s.left, s.right) for s in after] == [(30 * DT, False, 0.0, 0.0)]
        assert [s.t for s in wire.sticks("r2")[1:]] == [20 * DT, 30 * DT, 40 * DT]
