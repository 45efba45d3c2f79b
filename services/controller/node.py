"""The controller service: `stick`, `encoders`, `ir` in; `motor`, `reference`, `odom` out.

In lockstep it needs no clock: a tick is the arrival of every robot's encoders stamped t_k,
and its motor commands for t_k are what the simulator waits for.

Every control period it runs the reference model and the wheel servo for each robot it
serves. Stick input older than the stick timeout counts as released; an e-stop (a `safety`
estop event) lets go of the sticks and brakes within v̇max.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict

from schemas.config import Config
from schemas.messages import (
    RUN_ENDS,
    Condition,
    EncoderReading,
    IrScan,
    MotorCommand,
    Odometry,
    ReferenceState,
    RunEvent,
    SafetyEvent,
    StickInput,
)
from services.controller.core import ControllerBatch, ControlStep, elapsed
from services.runner import Node, StopFlag, TopicPublisher


class ControllerSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    robots: tuple[str, ...] = ("r1",)
    group: str = "r1"
    lockstep: bool = False
    condition: Condition = "a3"  # a run start event may set another per robot
    await_runs: bool = False  # lockstep experiments: act only on robots with a run


@dataclass
class _Robot:
    name: str
    motor: TopicPublisher[MotorCommand]
    reference: TopicPublisher[ReferenceState]
    odom: TopicPublisher[Odometry]
    condition: Condition
    sticks: deque[StickInput] = field(default_factory=deque)
    stick: StickInput | None = None
    stick_at: float = -1e9  # monotonic receive time of `stick`
    encoders: EncoderReading | None = None
    fresh: bool = False  # a reading not yet used by a control step
    ir: IrScan | None = None
    estop: bool = False
    active: bool = True


class ControllerService:
    name = "controller"

    def __init__(self, settings: ControllerSettings, cfg: Config) -> None:
        self.s = settings
        self.cfg = cfg
        self.dt = cfg.timing.control_period
        self.publish_every = max(1, round(cfg.timing.reference_period / self.dt))
        self._lock = threading.Lock()
        self._robots: dict[str, _Robot] = {}
        self._poses: dict[str, tuple[float, float, float]] = {}
        self._dirty = True
        self._new_encoders = threading.Event()
        self.batch: ControllerBatch | None = None
        self._lockstep = False
        self.deadline_misses = 0  # real time: control periods more than 2 dt apart
        self.ticks = 0
        self._error: BaseException | None = None
        self._failed = threading.Event()
        self._n_ir = 4 * cfg.reference.m

    def setup(self, node: Node) -> None:
        for r in self.s.robots:
            self._robots[r] = _Robot(
                name=r,
                motor=node.publisher("motor", robot=r),
                reference=node.publisher("reference", robot=r),
                odom=node.publisher("odom", robot=r),
                condition=self.s.condition,
                active=not self.s.await_runs,
            )
        wanted = self.s.robots
        node.subscribe_robots("stick", StickInput, self._on_stick, wanted)
        node.subscribe_robots("encoders", EncoderReading, self._on_encoders, wanted)
        node.subscribe_robots("ir", IrScan, self._on_ir, wanted)
        node.subscribe_robots("run", RunEvent, self._on_run, wanted)
        node.subscribe_robots("safety", SafetyEvent, self._on_safety, wanted)
        if self.s.lockstep:
            self._lockstep = True

    # --- inputs (bus thread) -----------------------------------------------------------
    def _on_stick(self, robot: str, msg: StickInput) -> None:
        with self._lock:
            r = self._robots[robot]
            if self.s.lockstep:
                r.sticks.append(msg)
            else:
                r.stick, r.stick_at = msg, time.monotonic()

    def _take_due(self) -> tuple[float, int] | None:
        """Stamp and seq of a complete set of new readings (every active robot's), else None."""
        active = [r for r in self._robots.values() if r.active]
        if not active or not all(r.fresh and r.encoders is not None for r in active):
            return None
        for r in active:
            r.fresh = False
        first = active[0].encoders
        assert first is not None
        return max(r.encoders.t for r in active if r.encoders is not None), first.seq

    def _on_encoders(self, robot: str, msg: EncoderReading) -> None:
        # A control period is a new reading from every active robot (the simulator or driver
        # sends them together every period). Lockstep: step here, in the bus thread, once per
        # reading. Real time: the control thread takes only the newest set, so a backlog never
        # builds up between the encoders and the motors (a late command is worse than a
        # skipped period: the servo's loop would see tens of ms of delay).
        with self._lock:
            r0 = self._robots[robot]
            r0.encoders, r0.fresh = msg, True
            due = self._take_due() if self._lockstep else None
        if not self._lockstep:
            self._new_encoders.set()
            return
        if due is None:
            return
        t = due[0]
        try:
            self.control(t, round(t / self.dt), self.dt)
            self.ticks += 1
        except BaseException as exc:
            self._error = exc
            self._failed.set()

    def _on_ir(self, robot: str, msg: IrScan) -> None:
        if len(msg.ranges) != self._n_ir:
            return  # another sensor layout: ignored rather than misread
        with self._lock:
            self._robots[robot].ir = msg

    def _on_run(self, robot: str, msg: RunEvent) -> None:
        with self._lock:
            r = self._robots[robot]
            if msg.kind == "start":
                r.condition, r.active = msg.condition, True
                r.sticks.clear()
                r.stick, r.encoders, r.ir, r.fresh = None, None, None, False
                try:
                    from schemas.course import load_course_text

                    c = load_course_text(msg.course_text, "run start", self.cfg.robot.body_radius)
                    self._poses[robot] = (c.start.x, c.start.y, c.start.phi)
                except Exception:
                    self._poses.pop(robot, None)
                self._dirty = True
            elif msg.kind in RUN_ENDS:
                r.active = False

    def _on_safety(self, robot: str, msg: SafetyEvent) -> None:
        if msg.kind == "estop":
            with self._lock:
                self._robots[robot].estop = msg.phase != "end"

    # --- one control period --------------------------------------------------------------
    def _inputs(
        self, t: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[bool]]:
        robots = list(self._robots.values())
        b = len(robots)
        sticks = np.zeros((b, 2))
        ranges = np.full((b, self._n_ir), np.nan)
        counts = np.zeros((b, 2), dtype=np.int64)
        estop = np.zeros(b, dtype=np.bool_)
        applied = np.full((b, 2), np.nan)
        have = []
        timeout = self.cfg.timing.stick_timeout
        now = time.monotonic()
        for i, r in enumerate(robots):
            if self.s.lockstep:
                # Apply stick messages stamped before this tick, in order: deterministic.
                while r.sticks and r.sticks[0].t < t - 1e-9:
                    r.stick = r.sticks.popleft()
                fresh = r.stick is not None and t - r.stick.t <= timeout + 1e-9
            else:
                fresh = r.stick is not None and now - r.stick_at <= timeout
            if fresh and r.stick is not None and r.stick.deadman:
                sticks[i] = (r.stick.left, r.stick.right)
            if r.ir is not None:
                ranges[i] = [np.nan if v is None else v for v in r.ir.ranges]
            if r.encoders is not None:
                counts[i] = (r.encoders.count_l, r.encoders.count_r)
                e = r.encoders
                if e.torque_l is not None and e.torque_r is not None:
                    applied[i] = (e.torque_l, e.torque_r)
            estop[i] = r.estop
            have.append(r.encoders is not None and r.active)
        return sticks, ranges, counts, estop, applied, have

    def control(self, t: float, k: int, dt: float) -> None:
        with self._lock:
            if self._dirty or self.batch is None:
                conds = [r.condition for r in self._robots.values()]
                poses = [self._poses.get(r, (0.0, 0.0, 0.0)) for r in self._robots]
                self.batch = ControllerBatch(self.cfg, conds, poses)
                self._dirty = False
            sticks, ranges, counts, estop, applied, have = self._inputs(t)
        step = self.batch.step(sticks, ranges, counts, dt, estop, applied=applied)
        self._publish(step, t, k, have, estop)

    def _run_realtime(self, stop: StopFlag) -> None:
        last_seq: int | None = None
        while not stop:
            if not self._new_encoders.wait(0.1):
                continue
            self._new_encoders.clear()
            with self._lock:
                due = self._take_due()
            if due is None:
                continue
            t, seq = due
            # Readings come one per period: the periods since the last set used are the seq
            # difference (more than one when this loop fell behind: counted), and the step
            # covers all of them; after a break longer than the watchdog, tracking starts
            # again. Their stamps are wall-clock time, which a late driver does not advance
            # evenly.
            periods = 1 if last_seq is None else seq - last_seq
            last_seq = seq
            if periods <= 0:
                continue  # the driver restarted (seq from 0): the next reading steps
            if periods > 1:
                self.deadline_misses += 1
            dt, resync = elapsed(periods, self.dt, self.cfg.plant.watchdog)
            if resync and self.batch is not None:
                with self._lock:
                    self.batch.resync()
            self.control(t, self.ticks, dt)
            self.ticks += 1

    def _publish(
        self, step: ControlStep, t: float, k: int, have: list[bool], estop: np.ndarray
    ) -> None:
        due = k % self.publish_every == 0
        ref, od = step.ref, step.odom
        for i, r in enumerate(self._robots.values()):
            if not have[i]:
                continue
            r.motor.put(
                MotorCommand(
                    seq=r.motor.next_seq(),
                    t=t,
                    torque_l=float(step.torque[i, 0]),
                    torque_r=float(step.torque[i, 1]),
                    estop=bool(estop[i]),
                )
            )
            if not due:
                continue
            r.reference.put(
                ReferenceState(
                    seq=r.reference.next_seq(),
                    t=t,
                    u_l=float(ref.u_l[i]),
                    u_r=float(ref.u_r[i]),
                    v=float(ref.v[i]),
                    omega=float(ref.omega[i]),
                    v_dot=float(ref.v_dot[i]),
                    omega_dot=float(ref.omega_dot[i]),
                    mass=float(ref.mass[i]),
                    steer=float(ref.steer[i]),
                    brake=float(ref.brake[i]),
                    governor=float(ref.governor[i]),
                    d_l=None if np.isnan(ref.d_l[i]) else float(ref.d_l[i]),
                    d_r=None if np.isnan(ref.d_r[i]) else float(ref.d_r[i]),
                    wheel_l=float(ref.wheel_l[i]),
                    wheel_r=float(ref.wheel_r[i]),
                    avoidance=bool(self.batch.modes.avoidance[i]) if self.batch else False,
                    tumble_limit=bool(self.batch.modes.tumble[i]) if self.batch else False,
                    condition=r.condition,
                )
            )
            r.odom.put(
                Odometry(
                    seq=r.odom.next_seq(),
                    t=t,
                    x=float(od.x[i]),
                    y=float(od.y[i]),
                    phi=float(od.phi[i]),
                    v=float(od.v[i]),
                    omega=float(od.omega[i]),
                )
            )

    # --- loops -------------------------------------------------------------------------
    def run(self, node: Node, stop: StopFlag) -> None:
        if self._lockstep:
            # The work happens in the encoders callback; here we only wait for stop or failure.
            while not stop and not self._failed.wait(0.1):
                pass
        else:
            self._run_realtime(stop)
        node.counters.ticks += self.ticks
        node.counters.deadline_misses += self.deadline_misses
        if self._error is not None:
            raise self._error
