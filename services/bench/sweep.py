"""sweep: one parameter sweep (10 operators × 4 conditions × 25 points of (α, β) on the
corridor, 1,000 trials) through the local executor and a 2-worker Dask LocalCluster,
beside the same batches stepped one after another in this process; trials per second of
each, their ratios and whether the three tables are identical.

Wall time includes each executor's start (spawned workers importing numpy, the cluster's
scheduler and nannies): what a user waits for. CPU time of this process and its children
is given beside it, since a loaded machine stretches wall time and not CPU time.
"""

from __future__ import annotations

import os
import resource
import time
from dataclasses import dataclass
from pathlib import Path

from schemas.course import course_path
from services.bench.courses import write_sprint
from services.sweep.executors import DaskExecutor, Executor, LocalPool, Serial
from services.sweep.plan import make_plan
from services.sweep.run import run_sweep
from services.sweep.spec import SweepSpec, parse_set

FULL_AXES = ("reference.alpha=2:6:5", "reference.beta=6:14:5")  # 25 points
QUICK_AXES = ("reference.alpha=2,6", "reference.beta=6,14")  # 4 points
QUICK_GOAL_X = 1.5  # m: the quick size's sprint course
WORKERS = 2


@dataclass(frozen=True)
class Run:
    """One executor's pass: wall and CPU seconds (this process and its children), trials
    per wall second, batches run again after a worker died."""

    executor: str
    wall_s: float
    cpu_s: float
    trials_per_s: float
    restarts: int


@dataclass(frozen=True)
class SweepBenchResult:
    course: str
    points: int
    operators: int
    conditions: int
    trials: int
    batches: int
    workers: int
    single: Run
    local: Run
    dask: Run
    local_over_single: float
    dask_over_local: float
    identical: bool
    load_before: float  # 1 min load average as the run began
    target: str = "local >= 1.6 × single process; dask within 20 % of local; same tables"


def _cpu() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _timed(name: str, ex: Executor, spec: SweepSpec, table: Path) -> tuple[Run, list[object]]:
    plan = make_plan(spec, "bench sweep")
    table.unlink(missing_ok=True)
    c0, t0 = _cpu(), time.perf_counter()
    out = run_sweep(plan, table, ex)
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    # rusage counts children once they are reaped: the pool's and the cluster's workers
    # are, as each executor closes before this returns.
    return Run(name, wall, cpu, out.ran / wall, out.restarts), list(out.rows)


def run_sweep_bench(workdir: Path, quick: bool = False) -> SweepBenchResult:
    workdir.mkdir(parents=True, exist_ok=True)
    if quick:
        course = str(write_sprint(workdir, goal_x=QUICK_GOAL_X, time_limit=10.0))
        axes = QUICK_AXES
    else:
        course, axes = "corridor", FULL_AXES
    spec = SweepSpec(axes=tuple(parse_set(a) for a in axes), courses=(course,))
    load = os.getloadavg()[0]
    single, rows_s = _timed("single process", Serial(), spec, workdir / "single.parquet")
    local, rows_l = _timed(
        f"local ({WORKERS} workers)", LocalPool(WORKERS), spec, workdir / "local.parquet"
    )
    dask, rows_d = _timed(
        f"dask LocalCluster ({WORKERS} workers)",
        DaskExecutor(f"local:{WORKERS}"),
        spec,
        workdir / "dask.parquet",
    )
    n_points = len(rows_s) // (len(spec.operators) * len(spec.conditions))
    return SweepBenchResult(
        course=course_path(course).stem,
        points=n_points,
        operators=len(spec.operators),
        conditions=len(spec.conditions),
        trials=len(rows_s),
        batches=n_points,
        workers=WORKERS,
        single=single,
        local=local,
        dask=dask,
        local_over_single=local.trials_per_s / single.trials_per_s,
        dask_over_local=dask.trials_per_s / local.trials_per_s,
        identical=rows_s == rows_l == rows_d,
        load_before=load,
    )
