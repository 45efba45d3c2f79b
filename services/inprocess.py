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
    if any(s.course_text != specs[0].course_text for s in specs):
        raise ValueError("run_inprocess: every trial of a batch must use the same course")
    numbers = [operator_number(s.operator) for s in specs]
    if any(n is None for n in numbers):
        raise ValueError("run_inprocess drives synthetic operators only (not scripts or devices)")
    b = len(specs)
    dt = cfg.timing.control_period
    truth_every = max(1, round(cfg.timing.truth_period / dt))
    stick_every = max(1, round(cfg.timing.stick_period / dt))
    timeout = cfg.timing.stick_timeout

    sim = SimulatorBatch(cfg, course, [s.seed_for("ir") for s in specs])
    start = (course.start.x, course.start.y, course.start.phi)
    ctrl = ControllerBatch(cfg, [s.condition for s in specs], [start] * b)
    ops = Operators(
        cfg,
        course,
        [
            (i, int(n or 0), s.seed_for("operator"))
            for i, (s, n) in enumerate(zip(specs, numbers, strict=True))
        ],
    )
    outcomes = [TrialOutcome(spec=s) for s in specs]
    active = np.ones(b, dtype=np.bool_)

    n_ir = 4 * cfg.reference.m
    ranges = np.full((b, n_ir), np.nan)
    torque = np.zeros((b, 2))
    stick_now = np.zeros((b, 2))  # applied sticks
    stick_t = -math.inf  # stamp of the applied sticks (the operators step together: one stamp)
    released = np.zeros((b, 2))
    pending: tuple[float, np.ndarray] | None = None  # sticks published at the last stick tick
    brake = np.zeros(b, dtype=np.bool_)
    limit = course.time_limit
    running = b  # robots whose trial goes on
    k = 0
    while running:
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
            xs, ys = rows.x.tolist(), rows.y.tolist()
            for i in np.flatnonzero(active).tolist():
                o = outcomes[i]
                if keep_truth:
                    o.truth.append({"t": t, "x": xs[i], "y": ys[i]})
                crossed = sim.goal_time(i, t, xs[i], ys[i])
                if crossed is not None:
                    o.ended, o.end_t, o.goal_t = "goal", t, crossed
                    active[i] = False
                    running -= 1
                elif t >= limit - 1e-9:
                    o.ended, o.end_t = "timeout", t
                    active[i] = False
                    running -= 1
        if not running:
            break
        # Controller: sticks stamped strictly before t apply, as in the lockstep node.
        if pending is not None and pending[0] < t - 1e-9:
            stick_now, stick_t = pending[1], pending[0]
            pending = None
        # Stale sticks (older than the stick timeout) are released, as in the node.
        sticks = stick_now if (t - stick_t) <= timeout + 1e-9 else released
        step = ctrl.step(sticks, ranges, counts, dt)
        torque = step.torque
        if on_tick is not None:
            on_tick(k, t, sim.state, sim.obj, step)
        if k % stick_every == 0 and rows is not None:
            obs = np.stack([rows.x, rows.y, rows.phi, rows.v, rows.omega], axis=1)
            left, right = ops.step_arrays(t, obs)
            pending = (t, np.stack([left, right], axis=1))
        k += 1
    return outcomes
