"""The simulator service: takes `motor`, gives `encoders`, `ir`, `truth`; the lockstep clock.

It stands where a robot's hardware driver would. A motor command older than the watchdog
(or an e-stop) makes it brake the wheels, as a motor driver would. It ends each trial at the
goal line or the course's time limit with a `run` goal / timeout event.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict

from schemas.config import Config
from schemas.course import course_path, load_course
from schemas.messages import (
    EncoderReading,
    IrScan,
    MotorCommand,
    RunEvent,
    RunKind,
    SafetyEvent,
    TruthState,
)
from services.lockstep_clock import LockstepError, LockstepMaster
from services.runner import Node, Rate, StopFlag, TopicPublisher
from services.simulator.core import SimulatorBatch, TruthRows
from services.simulator.plant import wheel_speeds
from services.trial import TrialSpec


class SimulatorSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    robots: tuple[str, ...] = ("r1",)
    group: str = "r1"
    lockstep: bool = False
    course: str = "corridor"  # name or path; a run start event brings its own
    seed: int = 0
    await_runs: bool = False  # wait for a run start of every robot before moving
    # Lockstep: clock participants (service -> period in ticks) and data participants (the
    # controller: its motor commands of tick k complete the tick).
    participants: dict[str, int] = {"stick": 10}
    data_participants: tuple[str, ...] = ("controller",)
    exit_when_done: bool = False  # stop once every robot's trial has ended
    tick_timeout: float = 10.0


@dataclass
class _Robot:
    name: str
    spec: TrialSpec
    encoders: TopicPublisher[EncoderReading]
    ir: TopicPublisher[IrScan]
    truth: TopicPublisher[TruthState]
    run: TopicPublisher[RunEvent]
    motor: MotorCommand | None = None
    motor_at: float = -1e9  # monotonic receive time
    estop: bool = False
    active: bool = True
    ended: str = ""


class SimulatorService:
    name = "simulator"

    def __init__(self, settings: SimulatorSettings, cfg: Config) -> None:
        self.s = settings
        self.cfg = cfg
        self.dt = cfg.timing.control_period
        self.truth_every = max(1, round(cfg.timing.truth_period / self.dt))
        self._lock = threading.Lock()
        self._robots: dict[str, _Robot] = {}
        self._pending: dict[str, TrialSpec] = {}
        self._started_at: float | None = None  # monotonic arrival of the last run start
        self._restart = threading.Event()
        self.batch: SimulatorBatch | None = None
        self._applied: np.ndarray | None = None  # (B, 2) N m over the last period
        self._ir_angles: list[float] = []  # rad, the same in every scan
        self.master: LockstepMaster | None = None

    # --- setup -------------------------------------------------------------------------
    def _static_spec(self, robot: str) -> TrialSpec:
        path = course_path(self.s.course)
        return TrialSpec(
            run_id="",
            robot=robot,
            operator="",
            condition="a3",
            course_name=self.s.course,
            course_text=path.read_text(encoding="utf-8"),
            seed=self.s.seed,
            body_radius=self.cfg.robot.body_radius,
        )

    def setup(self, node: Node) -> None:
        load_course(self.s.course, self.cfg.robot.body_radius)  # refuse a bad course at start
        for r in self.s.robots:
            self._robots[r] = _Robot(
                name=r,
                spec=self._static_spec(r),
                encoders=node.publisher("encoders", robot=r),
                ir=node.publisher("ir", robot=r),
                truth=node.publisher("truth", robot=r),
                run=node.publisher("run", robot=r),
                active=not self.s.await_runs,
            )
        wanted = self.s.robots
        node.subscribe_robots("motor", MotorCommand, self._on_motor, wanted)
        node.subscribe_robots("run", RunEvent, self._on_run, wanted)
        node.subscribe_robots("safety", SafetyEvent, self._on_safety, wanted)
        if self.s.lockstep:
            self.master = LockstepMaster(
                node,
                self.s.group,
                self.s.participants,
                self.dt,
                self.s.tick_timeout,
                inputs_ready=self._motors_in if self.s.data_participants else None,
                data_participants=self.s.data_participants,
            )

    def _on_motor(self, robot: str, msg: MotorCommand) -> None:
        with self._lock:
            r = self._robots[robot]
            r.motor, r.motor_at = msg, time.monotonic()
        if self.master is not None:
            self.master.poke()

    def _motors_in(self, k: int) -> bool:
        """Lockstep: every active robot's motor command for tick k has come."""
        t = k * self.dt - 1e-9
        with self._lock:
            return all(
                r.motor is not None and r.motor.t >= t for r in self._robots.values() if r.active
            )

    def _on_run(self, robot: str, msg: RunEvent) -> None:
        if msg.kind != "start":
            return
        spec = TrialSpec.from_event(robot, msg, self.cfg.robot.body_radius)
        spec.course  # noqa: B018  (parse now: a bad course is refused here, not mid-loop)
        with self._lock:
            self._pending[robot] = spec
            # The run's clock starts when its start event arrives, as the stick reader's and
            # the console's do, not when the batch is built (tens of ms later under load).
            self._started_at = time.monotonic()
        self._restart.set()

    def _on_safety(self, robot: str, msg: SafetyEvent) -> None:
        if msg.kind == "estop":
            with self._lock:
                self._robots[robot].estop = msg.phase != "end"

    # --- trial state -------------------------------------------------------------------
    def _take_pending(self, node: Node, require_all: bool) -> bool:
        """Adopt pending run starts; (re)build the batch. False while robots are missing."""
        with self._lock:
            if require_all and set(self._pending) != set(self._robots):
                return False
            if not self._pending and self.batch is not None:
                return True
            for name, spec in self._pending.items():
                r = self._robots[name]
                r.spec, r.active, r.ended, r.motor = spec, True, "", None
            self._pending.clear()
            self._restart.clear()
            started = self._started_at
        specs = [r.spec for r in self._robots.values()]
        course = specs[0].course
        if any(s.course_text != specs[0].course_text for s in specs):
            raise LockstepError("one simulator serves one course: its robots' runs differ")
        self.batch = SimulatorBatch(self.cfg, course, [s.seed_for("ir") for s in specs])
        self._ir_angles = [float(a) for a in self.batch.ir_params.angles]
        self._applied = None
        node.epoch = started if started is not None else time.monotonic()
        return True

    def _physics(self, torque: np.ndarray, brake: np.ndarray) -> None:
        """One control period of physics; remember what the motors really applied."""
        assert self.batch is not None
        b = self.batch
        lim = b.plant.torque_limit
        wheels = wheel_speeds(b.plant, b.state.v, b.state.omega)
        commanded = np.clip(np.nan_to_num(torque, nan=0.0, posinf=0.0, neginf=0.0), -lim, lim)
        braking = -b.plant.brake_torque * np.sign(wheels)
        self._applied = np.where(brake[:, None], braking, commanded)
        b.physics(torque, brake, self.dt)

    def _commands(self, t: float, wall: float) -> tuple[np.ndarray, np.ndarray]:
        """Torques (B, 2) and brakes (B,) from the latest motor commands."""
        robots = list(self._robots.values())
        torque = np.zeros((len(robots), 2))
        brake = np.zeros(len(robots), dtype=np.bool_)
        watchdog = self.cfg.plant.watchdog
        with self._lock:
            for i, r in enumerate(robots):
                m = r.motor
                if self.s.lockstep:
                    stale = m is None or t - m.t > watchdog + 1e-9
                else:
                    stale = m is None or wall - r.motor_at > watchdog
                if stale or r.estop or (m is not None and m.estop):
                    brake[i] = True
                elif m is not None:
                    torque[i] = (m.torque_l, m.torque_r)
        return torque, brake

    def _publish(self, k: int, t: float) -> None:
        """Tick k's sensor messages: IR when due, truth every few ticks (and a trial's end),
        then encoders, whose arrival is the controller's tick: what it needs comes first."""
        assert self.batch is not None
        b = self.batch
        robots = list(self._robots.values())
        if b.ir_due():
            scan = b.ir()
            angles = self._ir_angles
            for i, r in enumerate(robots):
                if r.active:
                    ranges = [None if np.isnan(v) else float(v) for v in scan[i]]
                    r.ir.put(IrScan(seq=r.ir.next_seq(), t=t, ranges=ranges, angles=angles))
        if k % self.truth_every == 0:
            self._publish_truth(b.truth(), t)
        counts = b.encoders()
        applied = self._applied if self._applied is not None else np.zeros((len(robots), 2))
        for i, r in enumerate(robots):
            if r.active:
                r.encoders.put(
                    EncoderReading(
                        seq=r.encoders.next_seq(),
                        t=t,
                        count_l=int(counts[i, 0]),
                        count_r=int(counts[i, 1]),
                        torque_l=float(applied[i, 0]),
                        torque_r=float(applied[i, 1]),
                    )
                )

    def _publish_truth(self, rows: TruthRows, t: float) -> None:
        assert self.batch is not None
        limit = self.batch.course.time_limit
        for i, r in enumerate(self._robots.values()):
            if not r.active:
                continue
            fields = rows.fields(i)
            r.truth.put(TruthState(seq=r.truth.next_seq(), t=t, **fields))
            x, y = float(fields["x"]), float(fields["y"])
            if not r.spec.run_id:
                continue  # no trial: nothing ends
            crossed = self.batch.goal_time(i, t, x, y)
            if crossed is not None:
                self._end(r, "goal", t, f"goal line crossed at t = {crossed:.3f} s")
            elif t >= limit - 1e-9:
                self._end(r, "timeout", t, f"time limit {limit:g} s reached")

    def _end(self, r: _Robot, kind: RunKind, t: float, detail: str) -> None:
        r.run.put(r.spec.event(kind, r.run.next_seq(), t, detail))
        r.active, r.ended = False, kind

    def all_ended(self) -> bool:
        return all(r.ended for r in self._robots.values())

    # --- loops -------------------------------------------------------------------------
    def run(self, node: Node, stop: StopFlag) -> None:
        if self.s.lockstep:
            self._run_lockstep(node, stop)
        else:
            self._run_realtime(node, stop)

    def _wait_runs(self, node: Node, stop: StopFlag) -> bool:
        while not stop:
            if self._take_pending(node, require_all=self.s.await_runs):
                return True
            self._restart.wait(0.05)
        return False

    def _run_lockstep(self, node: Node, stop: StopFlag) -> None:
        assert self.master is not None
        self.master.wait_alive(stop)
        if not self._wait_runs(node, stop):
            return

        def advance(k: int) -> bool:
            t = k * self.dt
            if k > 0:
                torque, brake = self._commands(t, 0.0)
                self._physics(torque, brake)
            self._publish(k, t)
            node.counters.ticks += 1
            if self.s.exit_when_done and self.all_ended():
                node.log.info("every trial ended at t = %.3f s (tick %d)", t, k)
                return False
            return True

        self.master.run(advance, stop)

    def _run_realtime(self, node: Node, stop: StopFlag) -> None:
        if not self._wait_runs(node, stop):
            return
        k = 0
        rate = Rate(self.dt)
        while not stop:
            if self._restart.is_set():
                self._take_pending(node, require_all=False)
                k = 0
                rate.reset()
            if not rate.sleep():
                node.counters.deadline_misses += 1
            if k > 0:
                torque, brake = self._commands(node.now(), time.monotonic())
                self._physics(torque, brake)
            self._publish(k, node.now())
            node.counters.ticks += 1
            k += 1
            if self.s.exit_when_done and self.all_ended():
                return
