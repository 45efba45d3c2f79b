"""The safety monitor service: collisions, tumbles, slips, stale inputs, lost services, e-stop.

The rules are `services.safety.rules` (the offline report uses the same). Each occurrence is
a `safety` event on the robot's key, with a start and an end. When the controller or the
simulator (the sensors) is lost, or the sensor or motor topics go stale during a trial, it
asserts an e-stop (a `safety` estop start) and releases it when they are back.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass, field

from pydantic import BaseModel, ConfigDict

from schemas.config import Config
from schemas.messages import RUN_ENDS, RunEvent, SafetyEvent, TruthState
from schemas.topics import alive_wildcard, parse_alive, robot_of, topic
from services.bus.base import Heard
from services.runner import Node, StopFlag, TopicPublisher
from services.safety.rules import Occurrence, Phase, SafetyRules, StaleWatch

STALE_TOPICS = ("stick", "encoders", "ir", "motor", "truth")
ESTOP_ON_STALE = frozenset({"encoders", "ir", "motor"})
ESTOP_ON_LOST = frozenset({"controller", "simulator"})
# Samples a stale topic's ring keeps between checks: 20 ms of 1 kHz traffic from 200 robots.
HEARD_CAPACITY = 4096


# Stale checks missed in a row before the monitor takes itself, not the robot, to be silent.
MISSED_CHECKS = 5


class SafetySettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    robots: tuple[str, ...] = ()  # empty: every robot seen on the bus
    stale_timeout: float | None = None  # s; default cfg.timing.stale_timeout
    check_period: float = 0.02  # s between stale checks
    # Stale topics are judged on the wall clock: right in real time, wrong in lockstep
    # (simulated time may pause or race), where the experiment driver turns them off.
    stale: bool = True


@dataclass
class _Robot:
    name: str
    pub: TopicPublisher[SafetyEvent]
    rules: SafetyRules
    stale: StaleWatch
    in_trial: bool = True
    estop_reasons: set[str] = field(default_factory=set)
    clock: tuple[float, float] | None = None  # (t of the latest truth, monotonic arrival)

    def now(self, fallback: float) -> float:
        """The robot's run time (the simulator's or driver's clock, whose truth stamps are
        in it): the latest truth's t, plus the wall time since it arrived. `fallback` (the
        monitor's own run time) until a truth has come."""
        if self.clock is None:
            return fallback
        t, at = self.clock
        return t + (time.monotonic() - at)


class SafetyMonitor:
    name = "safety"

    def __init__(self, settings: SafetySettings, cfg: Config) -> None:
        self.s = settings
        self.cfg = cfg
        self._lock = threading.Lock()
        self._robots: dict[str, _Robot] = {}
        self._node: Node | None = None
        self._live: dict[str, set[str]] = {}  # service -> groups/robots whose token is up
        self._heard: list[tuple[str, Heard]] = []  # stale topic -> its polled subscription

    def setup(self, node: Node) -> None:
        self._node = node
        wanted = (lambda r: r in self.s.robots) if self.s.robots else None
        node.subscribe_robots("truth", TruthState, self._on_truth, wanted)
        node.subscribe_robots("run", RunEvent, self._on_run, wanted)
        # Staleness needs only whether a topic was heard since the last check, not every
        # sample: polled ring channels cost nothing per message (encoders and motor come at
        # 1 kHz per robot; a callback each was a sixth of a core).
        self._heard = [
            (name, node.bus.heard(topic(name).wildcard("*"), HEARD_CAPACITY))
            for name in (STALE_TOPICS if self.s.stale else ())
            if name != "truth"
        ]
        node.bus.watch_alive(alive_wildcard("*"), self._on_alive)

    def _robot(self, name: str) -> _Robot:
        r = self._robots.get(name)
        if r is None:
            assert self._node is not None
            timeout = self.s.stale_timeout or self.cfg.timing.stale_timeout
            r = _Robot(
                name=name,
                pub=self._node.publisher("safety", robot=name),
                rules=SafetyRules(self.cfg),
                stale=StaleWatch(dict.fromkeys(STALE_TOPICS, timeout), self._max_gap),
            )
            self._robots[name] = r
        return r

    def _emit(self, r: _Robot, occ: list[Occurrence]) -> None:
        for o in occ:
            r.pub.put(o.event(r.pub.next_seq()))

    def _on_truth(self, robot: str, msg: TruthState) -> None:
        with self._lock:
            r = self._robot(robot)
            arrived = time.monotonic()
            r.clock = (msg.t, arrived)
            r.stale.seen("truth", arrived)
            self._emit(r, r.rules.feed(msg))

    def _take_heard(self, now_wall: float) -> None:
        """Mark what was heard since the last check as seen now (caller holds the lock)."""
        for name, heard in self._heard:
            for robot in {robot_of(k) for k in heard.drain()}:
                if not self.s.robots or robot in self.s.robots:
                    self._robot(robot).stale.seen(name, now_wall)

    def _on_run(self, robot: str, msg: RunEvent) -> None:
        with self._lock:
            r = self._robot(robot)
            if msg.kind == "start":
                r.rules = SafetyRules(self.cfg)
                r.stale = StaleWatch(dict(r.stale.timeouts), self._max_gap)
                r.in_trial, r.clock = True, None  # a new run: the simulator's clock restarts
            elif msg.kind in RUN_ENDS:
                r.in_trial = False  # a finished robot going quiet is not stale

    def _on_alive(self, key: str, up: bool) -> None:
        parsed = parse_alive(key)
        if parsed is None:
            return
        group, service = parsed
        if service not in ESTOP_ON_LOST:
            return
        with self._lock:
            live = self._live.setdefault(service, set())
            (live.add if up else live.discard)(group)
            targets = [r for r in self._robots.values() if group in (r.name, "*")]
            if not targets and self.s.robots == ():
                # A group's token (a service of several robots): its robots are those with no
                # token of that service of their own, which a service of several declares per
                # robot; a robot whose own token is up is served by a process still there.
                targets = [r for r in self._robots.values() if r.name not in live]
            own = self._node.now() if self._node else 0.0
            for r in targets:
                now = r.now(own)
                kind_detail = f"{service} {'back' if up else 'lost'} (group {group})"
                self._emit(
                    r, [Occurrence("service_lost", "end" if up else "start", now, kind_detail)]
                )
                self._set_estop(r, f"lost:{service}", not up, now)

    def _set_estop(self, r: _Robot, reason: str, on: bool, now: float) -> None:
        was = bool(r.estop_reasons)
        (r.estop_reasons.add if on else r.estop_reasons.discard)(reason)
        if bool(r.estop_reasons) != was:
            phase: Phase = "start" if r.estop_reasons else "end"
            detail = ", ".join(sorted(r.estop_reasons)) or f"cleared ({reason})"
            self._emit(r, [Occurrence("estop", phase, now, detail)])

    def check(self, now_wall: float, now: float) -> None:
        with self._lock:
            self._take_heard(now_wall)
            for r in self._robots.values():
                if not r.in_trial or not self.s.stale:
                    continue
                occ = r.stale.check(now_wall)
                t = r.now(now)
                self._emit(r, [dataclasses.replace(o, t=t) for o in occ])
                for name in ESTOP_ON_STALE:
                    self._set_estop(r, f"stale:{name}", name in r.stale.stale, t)

    @property
    def _max_gap(self) -> float:
        # Checks this far apart: the monitor itself was starved (StaleWatch.max_gap).
        return MISSED_CHECKS * self.s.check_period

    def run(self, node: Node, stop: StopFlag) -> None:
        last = time.monotonic()
        while not stop:
            stop.event.wait(self.s.check_period)
            now = time.monotonic()
            if now - last > self._max_gap:
                node.counters.deadline_misses += 1
            last = now
            self.check(now, node.now())
