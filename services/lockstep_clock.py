"""Lockstep time: the simulator drives ticks; nobody starts tick k+1 before all finished tick k.

Protocol, per lockstep group G (a robot id, or the name of a batch of robots):
- the master (simulator) publishes its tick's sensor messages, then, on ticks where a clock
  participant is due, `mrc/G/clock` tick k;
- each clock participant (the stick reader every `period` ticks) reads what it needs,
  publishes its outputs, then `mrc/G/done/<service>` with tick k;
- data participants need no clock: the controller's tick is the arrival of every robot's
  encoders stamped t_k, and its motor commands stamped t_k are its done;
- the master waits for every done and every input due at k before it steps to k+1.
Both sides do a tick's work in the bus callback that completes it (the last done, the clock
message), not in a thread woken for it: a tick then costs one round trip through the router
and no thread hand-offs.
Messages from one session reach a subscriber in the order they were put (one link, one
priority), so a done arrives after the outputs that preceded it; consumers still check the
tick stamps of what they use, so a broken ordering is an error, not a silent difference.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping

from schemas.errors import MrcError
from schemas.messages import ClockTick, TickDone
from schemas.topics import alive_key, alive_wildcard, parse_alive, topic
from services.runner import Node, StopFlag, TopicPublisher

log = logging.getLogger(__name__)


class LockstepError(MrcError):
    """A lockstep participant did not finish a tick in time, or the clock stopped."""


class _Alive:
    """The services of a group whose liveliness tokens are up (a watch_alive callback)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._names: set[str] = set()

    def __call__(self, key: str, up: bool) -> None:
        parsed = parse_alive(key)
        if parsed is not None:
            with self._lock:
                (self._names.add if up else self._names.discard)(parsed[1])

    def names(self) -> set[str]:
        with self._lock:
            return set(self._names)


class LockstepMaster:
    """The clock side: publish tick k, then wait for every participant due at k.

    `run(advance)` drives the ticks: `advance(k)` publishes tick k's sensor messages and says
    whether to go on; it runs in the bus thread that delivered the last done of tick k−1.
    """

    def __init__(
        self,
        node: Node,
        group: str,
        participants: Mapping[str, int],
        dt: float,
        timeout: float = 10.0,
        inputs_ready: Callable[[int], bool] | None = None,
        data_participants: tuple[str, ...] = (),
        stall_timeout: float = 120.0,
    ) -> None:
        self.group = group
        # Data participants: a tick is also complete only when `inputs_ready(k)` (the
        # simulator: every motor command of tick k is in); they answer by `poke()`.
        self.inputs_ready = inputs_ready
        self.data_participants = data_participants
        self.participants = dict(participants)  # service -> period in ticks
        self.dt = dt
        self.timeout = timeout  # s without a tick before a participant that is gone fails it
        self.stall_timeout = max(stall_timeout, timeout)  # ... one still alive
        self._node = node
        self._lock = threading.Lock()
        self._done: dict[str, int] = {}
        self._k = -1  # the tick in progress
        self._advance: Callable[[int], bool] | None = None
        self._ticks = 0  # steps taken (progress for the timeout)
        self._finished = threading.Event()
        self._error: BaseException | None = None
        self._clock: TopicPublisher[ClockTick] = node.publisher("clock", robot=group)
        node.subscribe(
            "done",
            TickDone,
            delivery="latest",
            key_expr=topic("done").wildcard(group),
            on_message=self._on_done,
        )

    def wait_alive(self, stop: StopFlag, timeout: float = 30.0) -> None:
        """Block until every participant's liveliness token is up (they are subscribed)."""
        alive = _Alive()
        handle = self._node.bus.watch_alive(alive_wildcard(self.group), alive)
        try:
            deadline = time.monotonic() + timeout
            while not stop:
                missing = sorted({*self.participants, *self.data_participants} - alive.names())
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

    def due(self, k: int) -> list[str]:
        return [s for s, period in self.participants.items() if k % period == 0]

    def _complete(self, k: int) -> bool:
        if self.inputs_ready is not None and not self.inputs_ready(k):
            return False
        return all(self._done.get(s, -1) >= k for s in self.due(k))

    def _tick(self, k: int) -> None:
        self._clock.put(ClockTick(seq=self._clock.next_seq(), t=k * self.dt, tick=k, dt=self.dt))

    def _step(self, k: int) -> None:
        """Tick k: the caller's sensor messages, then the clock; or finish."""
        assert self._advance is not None
        try:
            while True:
                if not self._advance(k):
                    self._finished.set()
                    break
                due = self.due(k)
                if due:
                    self._tick(k)  # the clock only where a clock participant is due
                if due or self.inputs_ready is not None:
                    break
                with self._lock:  # nobody is due at k: go on at once
                    k = self._k = k + 1
        except BaseException as exc:
            self._error = exc
            self._finished.set()
        self._ticks += 1  # progress, read by run(): no thread is woken per tick

    def _on_done(self, msg: TickDone) -> None:
        with self._lock:
            if msg.tick > self._done.get(msg.service, -1):
                self._done[msg.service] = msg.tick
        self.poke()

    def poke(self) -> None:
        """Re-check whether the tick in progress is complete (a data input arrived)."""
        with self._lock:
            k = self._k
            if k < 0 or self._finished.is_set() or not self._complete(k):
                return
            self._k = k + 1
        self._step(k + 1)

    def run(self, advance: Callable[[int], bool], stop: StopFlag) -> None:
        """Tick from 0 until `advance` says stop, `stop` is set, or a participant is late:
        gone (its liveliness token dropped) for `timeout` s, or alive but silent for
        `stall_timeout` s. Lockstep has no real-time need: a participant that is only slow
        (a loaded machine, real-time neighbours holding the cores) is waited for."""
        alive = _Alive()
        handle = self._node.bus.watch_alive(alive_wildcard(self.group), alive)
        try:
            self._run(advance, stop, alive)
        finally:
            handle.close()

    def _run(self, advance: Callable[[int], bool], stop: StopFlag, alive: _Alive) -> None:
        self._advance = advance
        with self._lock:
            self._k = 0
        self._step(0)
        seen, since, warned = -1, time.monotonic(), False
        while not self._finished.wait(0.05):
            if stop:
                self._finished.set()
                break
            if self._ticks != seen:
                seen, since, warned = self._ticks, time.monotonic(), False
                continue
            idle = time.monotonic() - since
            if idle <= self.timeout:
                continue
            with self._lock:
                k = self._k
                late = [s for s in self.due(k) if self._done.get(s, -1) < k]
                if self.inputs_ready is not None and not self.inputs_ready(k):
                    late += self.data_participants
            up = alive.names()
            gone = [s for s in late if s not in up]
            if gone or idle > self.stall_timeout:
                limit, why = (self.timeout, "gone") if gone else (self.stall_timeout, "alive")
                raise LockstepError(
                    f"lockstep group {self.group}: no done for tick {k} from "
                    f"{', '.join(gone or late)} within {limit} s ({why})"
                )
            if not warned:
                log.warning(
                    "lockstep group %s: waiting %.0f s for tick %d from %s (alive)",
                    self.group,
                    idle,
                    k,
                    ", ".join(late),
                )
                warned = True
        if self._error is not None:
            raise self._error


class LockstepFollower:
    """The participant side: `on_tick` runs for each due clock tick in the bus thread, then
    the done is sent. An exception stops the participant (no done: the master reports it)."""

    def __init__(
        self,
        node: Node,
        group: str,
        service: str,
        on_tick: Callable[[ClockTick], None],
        period: int = 1,
    ) -> None:
        self.group = group
        self.service = service
        self.period = period
        self.ticks = 0
        self._on_tick = on_tick
        self._error: BaseException | None = None
        self._failed = threading.Event()
        self._done: TopicPublisher[TickDone] = node.publisher("done", robot=group, service=service)
        node.subscribe(
            "clock",
            ClockTick,
            delivery="latest",
            key_expr=topic("clock").key(group),
            on_message=self._handle,
        )

    def _handle(self, tick: ClockTick) -> None:
        if self._error is not None or tick.tick % self.period != 0:
            return
        try:
            self._on_tick(tick)
        except BaseException as exc:
            self._error = exc
            self._failed.set()
            return
        self.ticks += 1
        self._done.put(
            TickDone(seq=self._done.next_seq(), t=tick.t, tick=tick.tick, service=self.service)
        )

    def wait(self, stop: StopFlag) -> None:
        """Block until `stop`; raise what a tick raised."""
        while not stop and not self._failed.wait(0.1):
            pass
        if self._error is not None:
            raise self._error
