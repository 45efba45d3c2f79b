"""The stick reader service: a source (gamepad, keyboard, script, synthetic operator) -> `stick`.

Publishes at the stick period, and an explicit zero (deadman released) when the source lets
go, finishes or the service stops. Synthetic operators watch `truth`, as a person watches
the robot; a batch of them steps together. With `--source run` each robot's operator comes
from its `run` start event (an experiment).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict

from schemas.config import Config
from schemas.course import Course, load_course
from schemas.messages import RUN_ENDS, ClockTick, Condition, RunEvent, StickInput, TruthState
from services.lockstep_clock import LockstepError, LockstepFollower
from services.operator.batch import Operators, operator_number
from services.runner import Node, Rate, StopFlag, TopicPublisher
from services.stick.source import RELEASED, StickSample, StickSource, StickSourceError
from services.trial import TrialSpec


class StickSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    robots: tuple[str, ...] = ("r1",)
    group: str = "r1"
    lockstep: bool = False
    source: str = "operator:1"  # operator[:N] | script:FILE | keyboard | gamepad[:DEVICE] | run
    course: str = "corridor"  # what a synthetic operator drives, unless a run start says
    seed: int = 0
    condition: Condition = "a3"  # what a synthetic operator is told, unless a run start says


def open_source(spec: str) -> StickSource:
    """A human-driven source from its spec (operators are handled as a batch elsewhere)."""
    kind, _, arg = spec.partition(":")
    if kind == "script":
        from services.stick.script import load_script

        return load_script(arg)
    if kind == "keyboard":
        from services.stick.keyboard import KeyboardSource

        return KeyboardSource()
    if kind == "gamepad":
        from services.stick.gamepad import GamepadSource

        return GamepadSource(arg or None)
    raise StickSourceError(
        f"--source {spec!r}: use operator[:N], script:FILE, keyboard, gamepad[:DEVICE], console "
        "or run"
    )


@dataclass
class _Robot:
    name: str
    pub: TopicPublisher[StickInput]
    spec: str  # source spec
    label: str
    truth: TruthState | None = None
    active: bool = True
    released_sent: bool = False


class StickService:
    name = "stick"

    def __init__(self, settings: StickSettings, cfg: Config) -> None:
        self.s = settings
        self.cfg = cfg
        self._lock = threading.Lock()
        self._robots: dict[str, _Robot] = {}
        self._specs: dict[str, TrialSpec] = {}
        self._sources: dict[str, StickSource] = {}
        self._operators: Operators | None = None
        self._dirty = True
        self._last_t = 0.0  # lockstep: the last tick's time, to stamp the final release
        self.follower: LockstepFollower | None = None
        self._node: Node | None = None
        self.period_ticks = max(1, round(cfg.timing.stick_period / cfg.timing.control_period))

    def setup(self, node: Node) -> None:
        self._node = node
        for r in self.s.robots:
            self._robots[r] = _Robot(
                name=r,
                pub=node.publisher("stick", robot=r),
                spec=self.s.source,
                label=self.s.source,
                active=self.s.source != "run",
            )
        wanted = self.s.robots
        node.subscribe_robots("truth", TruthState, self._on_truth, wanted)
        node.subscribe_robots("run", RunEvent, self._on_run, wanted)
        if self.s.lockstep:
            self.follower = LockstepFollower(
                node, self.s.group, self.name, self._on_tick, period=self.period_ticks
            )
        with self._lock:
            # Sources and operators open before going up: a bad source is refused here, and
            # the first period does not pay for building them.
            if self._dirty:
                self._rebuild()

    def _on_truth(self, robot: str, msg: TruthState) -> None:
        with self._lock:
            self._robots[robot].truth = msg

    def _on_run(self, robot: str, msg: RunEvent) -> None:
        with self._lock:
            r = self._robots[robot]
            if msg.kind == "start":
                self._specs[robot] = TrialSpec.from_event(robot, msg, self.cfg.robot.body_radius)
                if self.s.source == "run":
                    r.spec = (
                        msg.operator if not msg.operator.isdigit() else f"operator:{msg.operator}"
                    )
                    r.label = r.spec
                r.active, r.released_sent, r.truth = True, False, None
                self._dirty = True
                if self.follower is None and self._node is not None:
                    # Real time: stamp from the run's start, as the simulator does (their
                    # clocks then agree to within the start event's latency).
                    self._node.epoch = time.monotonic()
            elif msg.kind in RUN_ENDS:
                r.active = False

    # --- sources -----------------------------------------------------------------------
    def _rebuild(self) -> None:
        """(Re)open each robot's source; operators of one course form one batch."""
        for src in self._sources.values():
            src.close()
        self._sources.clear()
        rows: list[tuple[int, int, list[int], Condition]] = []
        course: Course | None = None
        for i, r in enumerate(self._robots.values()):
            if r.spec == "run":
                continue  # released until its run start names its operator
            n = operator_number(r.spec)
            spec = self._specs.get(r.name)
            if n is None:
                self._sources[r.name] = open_source(r.spec)
                continue
            if spec is not None:
                course = spec.course
                rows.append((i, n, spec.seed_for("operator"), spec.condition))
            else:
                course = course or load_course(self.s.course, self.cfg.robot.body_radius)
                rows.append((i, n, [self.s.seed, n, 2], self.s.condition))
        self._operators = Operators(self.cfg, course, rows) if rows and course else None
        self._dirty = False

    def _samples(self, t: float) -> list[StickSample]:
        with self._lock:
            if self._dirty:
                self._rebuild()
            robots = list(self._robots.values())
            truths = [r.truth for r in robots]
        out = [RELEASED] * len(robots)
        if self._operators is not None:
            idx = self._operators.index
            left, right = self._operators.step(t, [truths[i] for i in idx])
            for j, i in enumerate(idx):
                seen = truths[i] is not None
                out[i] = StickSample(float(left[j]), float(right[j]), seen) if seen else RELEASED
        for i, r in enumerate(robots):
            src = self._sources.get(r.name)
            if src is not None:
                out[i] = RELEASED if src.finished(t) else src.read(t)
        return out

    def publish(self, t: float) -> None:
        for r, sample in zip(self._robots.values(), self._samples(t), strict=True):
            if not r.active:
                if not r.released_sent:
                    self._put(r, t, RELEASED)
                    r.released_sent = True
                continue
            self._put(r, t, sample if sample.deadman else RELEASED)

    def _put(self, r: _Robot, t: float, s: StickSample) -> None:
        r.pub.put(
            StickInput(
                seq=r.pub.next_seq(),
                t=t,
                left=s.left,
                right=s.right,
                deadman=s.deadman,
                source=r.label,
            )
        )

    def release_all(self, t: float) -> None:
        """An explicit zero on every robot (the service is stopping)."""
        for r in self._robots.values():
            self._put(r, t, RELEASED)

    # --- loops -------------------------------------------------------------------------
    def run(self, node: Node, stop: StopFlag) -> None:
        try:
            if self.follower is not None:
                self._run_lockstep(node, stop)
            else:
                self._run_realtime(node, stop)
        finally:
            self.release_all(self._last_t if self.follower is not None else node.now())
            for src in self._sources.values():
                src.close()

    def _run_realtime(self, node: Node, stop: StopFlag) -> None:
        rate = Rate(self.cfg.timing.stick_period)
        while not stop:
            if not rate.sleep():
                node.counters.deadline_misses += 1
            self.publish(node.now())
            node.counters.ticks += 1

    def _check_truth(self, t: float) -> None:
        """Lockstep: the operators must see the tick's truth (it precedes the clock; the bus
        delivers in order, so a missing one is an error, not something to wait for)."""
        with self._lock:
            late = [
                r.name
                for r in self._robots.values()
                if r.active
                and r.spec != "run"
                and operator_number(r.spec) is not None
                and (r.truth is None or r.truth.t < t - 1e-9)
            ]
        if late:
            raise LockstepError(f"stick: no truth for t = {t:.3f} s from {', '.join(late)}")

    def _on_tick(self, tick: ClockTick) -> None:
        # In the bus thread: the tick's truth came before its clock on the same link.
        self._check_truth(tick.t)
        self._last_t = tick.t
        self.publish(tick.t)

    def _run_lockstep(self, node: Node, stop: StopFlag) -> None:
        assert self.follower is not None
        self.follower.wait(stop)
        node.counters.ticks += self.follower.ticks
