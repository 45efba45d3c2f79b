"""batch: the in-process runner (services.inprocess.run_inprocess) stepping many trials on
the numpy batch axis: robot-steps per second for 1, 30 and 1000 robots on a short course,
the 30-trial study (10 operators × a1-a3 on the corridor) end to end, and a check that one
trial ends as the distributed lockstep run ended it (kind, tick and goal-crossing time).
"""

from __future__ import annotations

import re
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from schemas.config import load_config
from schemas.course import course_path
from schemas.messages import CONDITIONS, Condition
from services.bench.courses import sprint_text
from services.bench.lockstep import DistributedTrial, run_trial
from services.bench.stats import Spread, spread
from services.inprocess import TrialOutcome, run_inprocess
from services.trial import TrialSpec

_CROSSED = re.compile(r"crossed at t = ([0-9.]+) s")


@dataclass(frozen=True)
class BatchSize:
    robots: int
    robot_steps: int  # per repeat: each trial's ticks up to its end, summed
    wall_seconds: Spread
    robot_steps_per_s: Spread


@dataclass(frozen=True)
class Agreement:
    distributed: str  # kind and end time from the distributed lockstep run
    inprocess: str
    equal: bool


@dataclass(frozen=True)
class BatchResult:
    repeats: int
    course: str
    sizes: list[BatchSize]
    study30_seconds: Spread | None  # 10 operators × a1, a2, a3 on the corridor, whole trials
    study30_sim_seconds: float | None  # simulated s summed over those 30 trials
    agreement: Agreement | None
    target: str = "the 30-trial study in under 3 s; same results as the distributed run"


def specs_for(
    n: int, course_name: str, text: str, conditions: Sequence[Condition] = CONDITIONS, seed: int = 1
) -> list[TrialSpec]:
    """n trials: operators 1-10 and the conditions in turn, unique robot ids."""
    radius = load_config(None).robot.body_radius
    out = []
    for i in range(n):
        op = str(i % 10 + 1)
        cond = conditions[(i // 10) % len(conditions)]
        s = seed + i // (10 * len(conditions))
        rid = f"b{i:04d}-op{op}-{cond}-s{s}"
        out.append(TrialSpec(rid, rid, op, cond, course_name, text, s, radius))
    return out


def _steps(outcomes: list[TrialOutcome], dt: float) -> int:
    return sum(round((o.end_t or 0.0) / dt) + 1 for o in outcomes)


def _end_text(kind: str, end_t: float | None, goal_t: str | None) -> str:
    goal = "" if goal_t is None else f", crossed at {goal_t} s"
    return f"{kind} at tick t = {end_t or 0.0:.3f} s{goal}"


def agreement(trial: DistributedTrial) -> Agreement:
    """The distributed trial's spec run in process: does it end the same way? The simulator
    reports the crossing to the ms (its end event's detail), so both are compared so."""
    cfg = load_config(None)
    (o,) = run_inprocess(cfg, [trial.spec])
    m = _CROSSED.search(trial.detail)
    d_goal = m.group(1) if m else None
    i_goal = None if o.goal_t is None else f"{o.goal_t:.3f}"
    dist = _end_text(trial.kind, trial.end_t, d_goal)
    inp = _end_text(o.ended, o.end_t, i_goal)
    equal = (
        o.ended == trial.kind
        and o.end_t is not None
        and abs(o.end_t - trial.end_t) < 1e-9
        and d_goal == i_goal
    )
    return Agreement(distributed=dist, inprocess=inp, equal=equal)


def run_batch(
    workdir: Path,
    sizes: Sequence[int] = (1, 30, 1000),
    repeats: int = 3,
    goal_x: float = 2.0,
    study30: bool = True,
    distributed: DistributedTrial | None = None,
    check: bool = True,
) -> BatchResult:
    cfg = load_config(None)
    dt = cfg.timing.control_period
    text = sprint_text(goal_x)
    rows = []
    for n in sizes:
        specs = specs_for(n, "sprint", text)
        walls, steps = [], 0
        for _ in range(repeats):
            t0 = time.perf_counter()
            outcomes = run_inprocess(cfg, specs)
            walls.append(time.perf_counter() - t0)
            steps = _steps(outcomes, dt)
        rows.append(BatchSize(n, steps, spread(walls), spread([steps / w for w in walls])))
    s30: Spread | None = None
    sim30: float | None = None
    if study30:
        corridor = course_path("corridor").read_text(encoding="utf-8")
        specs = specs_for(30, "corridor", corridor, CONDITIONS[:3])
        walls = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            outcomes = run_inprocess(cfg, specs)
            walls.append(time.perf_counter() - t0)
        s30 = spread(walls)
        sim30 = sum(o.end_t or 0.0 for o in outcomes)
    agree: Agreement | None = None
    if check:
        trial = distributed or run_trial(workdir / "distributed", text)
        agree = agreement(trial)
    return BatchResult(
        repeats=repeats,
        course=f"sprint (corridor, goal at x = {goal_x:g} m)",
        sizes=rows,
        study30_seconds=s30,
        study30_sim_seconds=sim30,
        agreement=agree,
    )
