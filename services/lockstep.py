"""Lockstep time: the simulator drives ticks; nobody starts tick k+1 before all finished tick k.

Protocol, per lockstep group G (a robot id, or the name of a batch of robots):
- the master (simulator) publishes its tick's sensor messages, then `mrc/G/clock` tick k;
- each participant (controller every tick, stick reader every `period` ticks) reads what it
  needs, publishes its outputs, then `mrc/G/done/<service>` with tick k;
- the master waits for the done of every participant due at k before it steps to k+1.
Messages from one session reach a subscriber in the order they were put (one link, one
priority), so a done arrives after the outputs that preceded it; consumers still check the
tick stamps of what they use, so a broken ordering is an error, not a silent difference.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Mapping

from schemas.errors import MrcError
from schemas.messages import ClockTick, TickDone
from schemas.topics import alive_key
from services.runner import Node, StopFlag, TopicPublisher


class LockstepError(MrcError):
    """A lockstep participant did not finish a tick in time, or the clock stopped."""


class LockstepMaster:
    """The clock side: publish tick k, then wait for every participant due at k."""

    def __init__(
        self,
        node: Node,
        group: str,
        participants: Mapping[str, int],
        dt: float,
        timeout: float = 10.0,
    ) -> None:
        self.group = group
        self.participants = dict(participants)  # service -> period in ticks
        self.dt = dt
        self.timeout = timeout
        self._node = node
        self._cond = threading.Condition()
        self._done: dict[str, int] = {}
        self._clock: TopicPublisher[ClockTick] = node.publisher("clock", robot=group)
        node.subscribe(
            "done",
            TickDone,
            key_expr=f"mrc/{group}/done/*",
            on_message=self._on_done,
        )

    def _on_done(self, msg: TickDone) -> None:
        with self._cond:
            if msg.tick >= self._done.get(msg.service, -1):
                self._done[msg.service] = msg.tick
            self._cond.notify_all()

    def wait_alive(self, stop: StopFlag, timeout: float = 30.0) -> None:
        """Block until every participant's liveliness token is up (they are subscribed)."""
        alive: set[str] = set()
        lock = threading.Lock()

        def on_alive(key: str, up: bool) -> None:
            service = key.rsplit("/", 1)[-1]
            with lock:
                (alive.add if up else alive.discard)(service)

        handle = self._node.bus.watch_alive(f"mrc/{self.group}/alive/*", on_alive)
        try:
            deadline = time.monotonic() + timeout
            while not stop:
                with lock:
                    missing = sorted(set(self.participants) - alive)
                if not missing:
                    return
                if time.monotonic() > deadline:
                    keys = ", ".join(alive_key(s, self.group) for s in missing)
                    raise LockstepError(
                        f"lockstep participants not alive after {timeout} s: {keys}"
                    )
                time.sleep(0.01)
        finally:
            handle.close()

    def tick(self, k: int) -> None:
        """Announce tick k (the master has already published tick k's sensor messages)."""
        self._clock.put(ClockTick(seq=self._clock.next_seq(), t=k * self.dt, tick=k, dt=self.dt))

    def due(self, k: int) -> list[str]:
        return [s for s, period in self.participants.items() if k % period == 0]

    def wait_done(self, k: int, stop: StopFlag) -> None:
        """Block until each participant due at tick k has reported done for it."""
        due = self.due(k)
        deadline = time.monotonic() + self.timeout
        with self._cond:
            while True:
                late = [s for s in due if self._done.get(s, -1) < k]
                if not late or stop:
                    return
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise LockstepError(
                        f"lockstep group {self.group}: no done for tick {k} from "
                        f"{', '.join(late)} within {self.timeout} s"
                    )
                self._cond.wait(min(remaining, 0.1))


class LockstepFollower:
    """The participant side: take clock ticks in order, report each one done."""

    def __init__(self, node: Node, group: str, service: str) -> None:
        self.group = group
        self.service = service
        self._ticks: queue.SimpleQueue[ClockTick] = queue.SimpleQueue()
        self._done: TopicPublisher[TickDone] = node.publisher("done", robot=group, service=service)
        node.subscribe(
            "clock", ClockTick, key_expr=f"mrc/{group}/clock", on_message=self._ticks.put
        )

    def next_tick(self, stop: StopFlag, timeout: float = 0.1) -> ClockTick | None:
        """The next tick, or None if none came within `timeout` (or on stop)."""
        if stop:
            return None
        try:
            return self._ticks.get(timeout=timeout)
        except queue.Empty:
            return None

    def done(self, tick: ClockTick) -> None:
        self._done.put(
            TickDone(seq=self._done.next_seq(), t=tick.t, tick=tick.tick, service=self.service)
        )
