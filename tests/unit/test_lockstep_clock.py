"""LockstepMaster and LockstepFollower on one in-memory bus: a tick advances only once every
participant due at k has sent its done; a participant of period 10 is clocked every 10th
tick; a late participant, or one whose on_tick raised, makes run() raise naming it and the
tick; wait_alive names the missing tokens' keys."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import pytest

from schemas.codec import encode
from schemas.messages import ClockTick, TickDone
from schemas.topics import alive_key, key
from services.bus import MemoryBus
from services.lockstep_clock import LockstepError, LockstepFollower, LockstepMaster
from services.runner import Node, NodeSettings, StopFlag
from tests.support.procs import wait_until

GROUP = "g"
DT = 0.001  # s


@dataclass
class Running:
    """master.run(advance) in a thread: the ticks advance saw, and what run raised."""

    stop: StopFlag
    thread: threading.Thread
    advanced: list[int] = field(default_factory=list)
    errors: list[BaseException] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def ticks(self) -> list[int]:
        with self.lock:
            return list(self.advanced)


@contextmanager
def running(master: LockstepMaster, last: int | None = None) -> Iterator[Running]:
    """Run `master` until tick `last` (advance says stop there), or until the end."""
    stop = StopFlag()
    r = Running(stop, threading.Thread())

    def advance(k: int) -> bool:
        with r.lock:
            r.advanced.append(k)
        return last is None or k < last

    def target() -> None:
        try:
            master.run(advance, stop)
        except BaseException as exc:
            r.errors.append(exc)

    r.thread = threading.Thread(target=target, name="master", daemon=True)
    r.thread.start()
    try:
        yield r
    finally:
        stop.set()
        r.thread.join(30.0)
    assert not r.thread.is_alive(), "run() did not return"


def node(bus: MemoryBus, name: str) -> Node:
    return Node(NodeSettings(name=name, robot=GROUP), bus)


def recording_follower(
    bus: MemoryBus, name: str, period: int = 1, fail_at: int | None = None
) -> tuple[LockstepFollower, list[int]]:
    seen: list[int] = []

    def on_tick(tick: ClockTick) -> None:
        if fail_at is not None and tick.tick >= fail_at:
            raise RuntimeError(f"{name} broke at tick {tick.tick}")
        seen.append(tick.tick)

    return LockstepFollower(node(bus, name), GROUP, name, on_tick, period=period), seen


class Clocks:
    """The clock messages of the group, as a participant of our own sees them."""

    def __init__(self, bus: MemoryBus) -> None:
        self._lock = threading.Lock()
        self._ticks: list[int] = []
        bus.subscribe(key("clock", GROUP), self._on)

    def _on(self, k: str, payload: bytes) -> None:
        tick = ClockTick.model_validate_json(payload)
        with self._lock:
            self._ticks.append(tick.tick)

    @property
    def ticks(self) -> list[int]:
        with self._lock:
            return list(self._ticks)


def done(bus: MemoryBus, service: str, tick: int, seq: int) -> None:
    msg = TickDone(seq=seq, t=tick * DT, tick=tick, service=service)
    bus.put(key("done", GROUP, service=service), encode(msg))


def test_a_tick_advances_only_when_every_participant_due_has_sent_done() -> None:
    bus = MemoryBus()
    master = LockstepMaster(node(bus, "sim"), GROUP, {"auto": 1, "manual": 1}, DT, timeout=60.0)
    _, auto = recording_follower(bus, "auto")
    clocks = Clocks(bus)  # "manual" is this test: it answers when it chooses
    with running(master) as run:
        wait_until(lambda: clocks.ticks == [0], 30.0, "tick 0's clock")
        assert run.ticks() == [0]
        assert auto == [0]  # the follower is done with tick 0; the tick is not complete
        for k in range(5):
            assert run.ticks() == list(range(k + 1))
            if k:
                done(bus, "manual", k - 1, 2 * k)  # a tick already done: no step
                assert run.ticks() == list(range(k + 1))
            # The last done completes tick k: the master steps to k+1 in this put.
            done(bus, "manual", k, 2 * k + 1)
            assert run.ticks() == list(range(k + 2))
            assert clocks.ticks == list(range(k + 2))
        assert not run.errors
    assert auto == list(range(6))


def test_a_participant_of_period_10_is_clocked_every_tenth_tick() -> None:
    bus = MemoryBus()
    last = 31  # advance says stop at tick 31
    master = LockstepMaster(node(bus, "sim"), GROUP, {"fast": 1, "slow": 10}, DT, timeout=60.0)
    fast_f, fast = recording_follower(bus, "fast")
    slow_f, slow = recording_follower(bus, "slow", period=10)
    with running(master, last) as run:
        wait_until(lambda: not run.thread.is_alive(), 60.0, "the run to finish")
    assert not run.errors
    assert run.ticks() == list(range(last + 1))
    assert fast == list(range(last))
    assert slow == [0, 10, 20, 30]
    assert (fast_f.ticks, slow_f.ticks) == (last, 4)
    assert master.due(20) == ["fast", "slow"]
    assert master.due(21) == ["fast"]


def test_nobody_due_means_no_clock_and_no_wait() -> None:
    """Ticks at which no participant is due go on at once, without a clock message."""
    bus = MemoryBus()
    master = LockstepMaster(node(bus, "sim"), GROUP, {"slow": 10}, DT, timeout=60.0)
    clocks = Clocks(bus)
    _, slow = recording_follower(bus, "slow", period=10)
    with running(master, 25) as run:
        wait_until(lambda: not run.thread.is_alive(), 60.0, "the run to finish")
    assert not run.errors
    assert run.ticks() == list(range(26))
    assert clocks.ticks == slow == [0, 10, 20]


def test_every_subscriber_sees_the_clock_in_the_order_it_was_put() -> None:
    bus = MemoryBus()
    master = LockstepMaster(node(bus, "sim"), GROUP, {"f": 1}, DT, timeout=60.0)
    recording_follower(bus, "f")  # subscribed first: its done steps the master in the put
    clocks = Clocks(bus)
    with running(master, 3) as run:
        wait_until(lambda: not run.thread.is_alive(), 60.0, "the run to finish")
    assert not run.errors
    assert clocks.ticks == [0, 1, 2]  # MemoryBus gives [2, 1, 0]


def test_a_late_participant_makes_run_raise_naming_it_and_the_tick() -> None:
    bus = MemoryBus()
    timeout = 0.3  # s
    master = LockstepMaster(node(bus, "sim"), GROUP, {"prompt": 1, "late": 1}, DT, timeout)
    recording_follower(bus, "prompt")

    def late(k: str, payload: bytes) -> None:
        # "late" answers ticks 0-2 at once (in the clock's callback, so that no pause of this
        # test's thread can make an earlier tick late), then falls silent.
        tick = ClockTick.model_validate_json(payload).tick
        if tick < 3:
            done(bus, "late", tick, tick)

    bus.subscribe(key("clock", GROUP), late)
    with running(master) as run:
        wait_until(lambda: not run.thread.is_alive(), 60.0, "run() to give up")
    (err,) = run.errors
    assert isinstance(err, LockstepError)
    text = str(err)
    assert "no done for tick 3 from late within 0.3 s" in text
    assert "prompt" not in text
    assert run.ticks() == [0, 1, 2, 3]


def test_an_exception_in_on_tick_stops_the_follower_and_the_master_reports_it() -> None:
    bus = MemoryBus()
    master = LockstepMaster(node(bus, "sim"), GROUP, {"good": 1, "bad": 1}, DT, timeout=0.3)
    _, good = recording_follower(bus, "good")
    bad_f, bad = recording_follower(bus, "bad", fail_at=2)
    failed: list[BaseException] = []
    stop = StopFlag()

    def wait_bad() -> None:
        try:
            bad_f.wait(stop)
        except BaseException as exc:
            failed.append(exc)

    waiter = threading.Thread(target=wait_bad, daemon=True)
    waiter.start()
    with running(master) as run:
        wait_until(lambda: not run.thread.is_alive(), 60.0, "run() to give up")
    stop.set()
    waiter.join(30.0)
    assert not waiter.is_alive()
    # The follower's wait raises what on_tick raised; it sent no done for tick 2 ...
    (exc,) = failed
    assert isinstance(exc, RuntimeError)
    assert str(exc) == "bad broke at tick 2"
    assert (bad, bad_f.ticks) == ([0, 1], 2)
    # ... so the master names it and the tick.
    (err,) = run.errors
    assert isinstance(err, LockstepError)
    assert "no done for tick 2 from bad" in str(err)
    assert good == [0, 1, 2]


def test_an_exception_in_advance_is_raised_by_run() -> None:
    bus = MemoryBus()
    master = LockstepMaster(node(bus, "sim"), GROUP, {"f": 1}, DT, timeout=60.0)
    recording_follower(bus, "f")

    def advance(k: int) -> bool:
        if k == 3:
            raise ValueError("the plant blew up at tick 3")
        return True

    with pytest.raises(ValueError, match="tick 3"):
        master.run(advance, StopFlag())


def test_wait_alive_names_the_missing_tokens() -> None:
    bus = MemoryBus()
    master = LockstepMaster(
        node(bus, "sim"),
        GROUP,
        {"stick": 10, "other": 1},
        DT,
        data_participants=("controller",),
    )
    stick = node(bus, "stick")
    stick.token()
    with pytest.raises(LockstepError) as info:
        master.wait_alive(StopFlag(), timeout=0.2)
    text = str(info.value)
    assert alive_key("other", GROUP) in text
    assert alive_key("controller", GROUP) in text
    assert alive_key("stick", GROUP) not in text
    # Once every token is up, it returns.
    handles = [bus.token(alive_key(s, GROUP)) for s in ("other", "controller")]
    master.wait_alive(StopFlag(), timeout=30.0)
    for h in handles:
        h.close()
    stick.close()


def test_wait_alive_returns_when_stopped() -> None:
    bus = MemoryBus()
    master = LockstepMaster(node(bus, "sim"), GROUP, {"nobody": 1}, DT)
    stop = StopFlag()
    stop.set()
    master.wait_alive(stop, timeout=0.1)  # no error: a stop is not a missing token


def test_a_slow_participant_that_is_alive_is_waited_for() -> None:
    """Past `timeout`, a participant whose liveliness token is up is only slow (a loaded
    machine): the master waits for its done and goes on; it gives up on it only after
    `stall_timeout`, and at once (after `timeout`) once its token has dropped."""
    bus = MemoryBus()
    master = LockstepMaster(
        node(bus, "sim"), GROUP, {"slow": 1}, DT, timeout=0.2, stall_timeout=60.0
    )
    token = bus.token(alive_key("slow", GROUP))
    clocks = Clocks(bus)
    with running(master, last=5) as run:
        wait_until(lambda: clocks.ticks == [0], 30.0, "tick 0")
        # Silent for over twice the timeout: one that is gone would have failed the run.
        quiet = time.monotonic() + 0.5
        while time.monotonic() < quiet:
            assert not run.errors, run.errors
            assert run.thread.is_alive()
            time.sleep(0.01)
        assert clocks.ticks == [0]
        for k in range(3):
            done(bus, "slow", k, k)
        wait_until(lambda: clocks.ticks == [0, 1, 2, 3], 30.0, "ticks 1-3 after the late done")
        token.close()  # it dies before answering tick 3
        wait_until(lambda: not run.thread.is_alive(), 30.0, "run() to give up")
    (err,) = run.errors
    assert isinstance(err, LockstepError)
    assert "no done for tick 3 from slow within 0.2 s (gone)" in str(err)


def test_a_participant_alive_but_silent_past_the_stall_timeout_fails_the_run() -> None:
    bus = MemoryBus()
    master = LockstepMaster(
        node(bus, "sim"), GROUP, {"hung": 1}, DT, timeout=0.1, stall_timeout=0.4
    )
    token = bus.token(alive_key("hung", GROUP))
    with running(master) as run:
        wait_until(lambda: not run.thread.is_alive(), 30.0, "run() to give up")
    token.close()
    (err,) = run.errors
    assert isinstance(err, LockstepError)
    assert "no done for tick 0 from hung within 0.4 s (alive)" in str(err)
