"""The in-process runner: the lockstep schedule of the distributed services, without a bus.

It steps the same batches the nodes step (SimulatorBatch, ControllerBatch, the operators),
in the same order per tick, so its trials equal the distributed lockstep run's (a test
compares them). Per tick k (t = k·dt):
  simulator: physics with motor k−1 (k > 0), encoders, IR when due, truth every few ticks,
             goal / time-limit check on the truth it publishes;
  controller: sticks stamped before t, latest IR, encoders k -> motor k;
  stick reader (every stick period): operators watch truth k -> sticks stamped t.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from schemas.config import Config
from services.controller.core import ControllerBatch, ControlStep
from services.operator.batch import Operators, operator_number
from services.simulator.carried_object import ObjectState
from services.simulator.core import SimulatorBatch, TruthRows
from services.simulator.plant import PlantState
from services.stick.script import StickScript, load_script
from services.trial import TrialSpec

TruthSink = Callable[[int, float, TruthRows], None]
# Every tick, after the controller: tick, t, the plant and object as physics left them at t
# (accel = dv/dt of the last physics step, from motor k−1), and the controller's step k.
TickSink = Callable[[int, float, PlantState, ObjectState, ControlStep], None]


@dataclass
class TrialOutcome:
    spec: TrialSpec
    ended: str = ""  # goal | timeout
    end_t: float | None = None
    goal_t: float | None = None  # interpolated crossing time
    truth: list[dict[str, float | bool]] = field(default_factory=list)


def run_inprocess(
    cfg: Config,
    specs: Sequence[TrialSpec],
    keep_truth: bool = False,
    on_truth: TruthSink | None = None,
    on_tick: TickSink | None = None,
) -> list[TrialOutcome]:
    """Run `specs` (one course, synthetic operators) side by side to their ends.

    `on_tick` (optional, for instrumentation) sees every tick of every robot, also of those
    whose trial has ended but whose batch still runs.
    """
    if not specs:
        return []
    course = specs[0].course
    numbers = _synthetic_operators(specs)
    b = len(specs)
    dt = cfg.timing.control_period
    truth_every = max(1, round(cfg.timing.truth_period / dt))
    stick_every = max(1, round(cfg.timing.stick_period / dt))

    sim = SimulatorBatch(cfg, course, [s.seed_for("ir") for s in specs])
    start = (course.start.x, course.start.y, course.start.phi)
    ctrl = ControllerBatch(cfg, [s.condition for s in specs], [start] * b)
    synthetic = [i for i, n in enumerate(numbers) if n is not None]
    ops = (
        Operators(
            cfg,
            course,
            [
                (i, int(numbers[i] or 0), specs[i].seed_for("operator"), specs[i].condition)
                for i in synthetic
            ],
        )
        if synthetic
        else None
    )
    scripts = _scripts(specs, numbers)
    ending = _Ending([TrialOutcome(spec=s) for s in specs], course.time_limit, keep_truth)
    latch = _StickLatch(b, cfg.timing.stick_timeout)

    ranges = np.full((b, 4 * cfg.reference.m), np.nan)
    torque = np.zeros((b, 2))
    brake = np.zeros(b, dtype=np.bool_)
    k = 0
    while ending.running:
        t = k * dt
        if k > 0:
            sim.physics(torque, brake, dt)
        counts = sim.encoders()
        if sim.ir_due():
            ranges = sim.ir()
        rows: TruthRows | None = None
        if k % truth_every == 0:
            rows = sim.truth()
            if on_truth is not None:
                on_truth(k, t, rows)
            ending.judge(sim, t, rows)
        if not ending.running:
            break
        step = ctrl.step(latch.applied(t), ranges, counts, dt)
        torque = step.torque
        if on_tick is not None:
            on_tick(k, t, sim.state, sim.obj, step)
        if k % stick_every == 0 and rows is not None:
            sticks = np.zeros((b, 2))
            if ops is not None:
                obs = np.stack([rows.x, rows.y, rows.phi, rows.v, rows.omega], axis=1)
                left, right = ops.step_arrays(t, obs[synthetic])
                sticks[synthetic, 0], sticks[synthetic, 1] = left, right
            for i, src in scripts.items():
                sample = src.read(t)  # released (deadman off): zero, as the controller does
                if sample.deadman:
                    sticks[i] = (sample.left, sample.right)
            latch.publish(t, sticks)
        k += 1
    return ending.outcomes


def _synthetic_operators(specs: Sequence[TrialSpec]) -> list[int | None]:
    """The operators' profile numbers (None for a stick script); ValueError unless the
    trials share a course and every operator is a synthetic one or a script."""
    if any(s.course_text != specs[0].course_text for s in specs):
        raise ValueError("run_inprocess: every trial of a batch must use the same course")
    numbers = [operator_number(s.operator) for s in specs]
    for s, n in zip(specs, numbers, strict=True):
        if n is None and not s.operator.startswith("script:"):
            raise ValueError(
                f"run_inprocess drives synthetic operators and stick scripts only, not "
                f"{s.operator!r} (run {s.run_id})"
            )
    return numbers


def _scripts(specs: Sequence[TrialSpec], numbers: Sequence[int | None]) -> dict[int, StickScript]:
    """The stick script of each trial driven by one, loaded once per file."""
    loaded: dict[str, StickScript] = {}
    out: dict[int, StickScript] = {}
    for i, (s, n) in enumerate(zip(specs, numbers, strict=True)):
        if n is None:
            path = s.operator.partition(":")[2]
            if path not in loaded:
                loaded[path] = load_script(path)
            out[i] = loaded[path]
    return out


class _Ending:
    """Which trials go on: each ends at the truth that crosses the goal or reaches the limit."""

    def __init__(self, outcomes: list[TrialOutcome], limit: float, keep_truth: bool) -> None:
        self.outcomes = outcomes
        self.limit = limit
        self.keep_truth = keep_truth
        self.active = np.ones(len(outcomes), dtype=np.bool_)
        self.running = len(outcomes)  # robots whose trial goes on

    def judge(self, sim: SimulatorBatch, t: float, rows: TruthRows) -> None:
        """The goal / time-limit check of every active trial on the truth published at t."""
        xs, ys = rows.x.tolist(), rows.y.tolist()
        for i in np.flatnonzero(self.active).tolist():
            o = self.outcomes[i]
            if self.keep_truth:
                o.truth.append({"t": t, "x": xs[i], "y": ys[i]})
            crossed = sim.goal_time(i, t, xs[i], ys[i])
            if crossed is not None:
                o.ended, o.end_t, o.goal_t = "goal", t, crossed
            elif t >= self.limit - 1e-9:
                o.ended, o.end_t = "timeout", t
            else:
                continue
            self.active[i] = False
            self.running -= 1


class _StickLatch:
    """The controller's sticks: those published at a stick tick apply from the next tick
    (stamped strictly before t, as in the lockstep node); stale ones (older than the stick
    timeout) are released, as in the node. The operators step together: one stamp."""

    def __init__(self, b: int, timeout: float) -> None:
        self.timeout = timeout
        self.now = np.zeros((b, 2))  # applied sticks
        self.now_t = -math.inf  # their stamp
        self.released = np.zeros((b, 2))
        self.pending: tuple[float, np.ndarray] | None = None  # published at the last stick tick

    def publish(self, t: float, sticks: np.ndarray) -> None:
        self.pending = (t, sticks)

    def applied(self, t: float) -> np.ndarray:
        """The sticks the controller applies at t."""
        if self.pending is not None and self.pending[0] < t - 1e-9:
            self.now_t, self.now = self.pending
            self.pending = None
        return self.now if (t - self.now_t) <= self.timeout + 1e-9 else self.released
