"""The benchmarks by name, with the sizes each gets, and their results as plain data."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.bench.latency import run_latency
from services.bench.lockstep import DistributedTrial, run_lockstep
from services.bench.loop import run_loop
from services.bench.machine import Machine, machine
from services.bench.recorder import RATES, run_recorder
from services.bench.report import run_report
from services.bench.startup import run_startup
from services.bench.steps import run_batch
from services.bench.study import run_study

TARGETS = (
    "startup", "latency", "loop", "lockstep", "batch", "recorder", "study", "report", "console",
)  # fmt: skip


@dataclass(frozen=True)
class BenchOptions:
    """workdir: logs and files of the run; repeats: of each measurement (the study: once
    unless asked); quick: small sizes (and the 2 × 2 study); robots: batch sizes; goal_x:
    where the short course's goal line is (m); logs: a study's logs for `report`;
    startup_repeats: of each start-up measured by `startup`."""

    workdir: Path
    repeats: int = 3
    quick: bool = False
    robots: tuple[int, ...] = (1, 30, 1000)
    goal_x: float = 2.0
    logs: Path | None = None
    check: bool = True  # batch: compare one trial with the distributed run
    study_repeats: int = 1
    recorder_repeats: int = 1  # each repeat is a ladder of 10 s windows per subscriber
    startup_repeats: int = 5


@dataclass
class _State:
    """What one benchmark leaves for a later one in the same run."""

    trial: DistributedTrial | None = None
    study_out: Path | None = None


def run(
    targets: tuple[str, ...],
    opts: BenchOptions,
    on_result: Callable[[str, Any], None] | None = None,
) -> tuple[Machine, dict[str, Any]]:
    """Run `targets` in the canonical order; `on_result(name, result)` as each finishes."""
    m = machine()
    st = _State()
    out: dict[str, Any] = {}
    w, r, q = opts.workdir, opts.repeats, opts.quick
    for name in (t for t in TARGETS if t in targets):
        res: Any
        if name == "startup":
            res = run_startup(w / name, repeats=opts.startup_repeats)
        elif name == "latency":
            res = run_latency(w / name, samples=60 if q else 300, repeats=r)
        elif name == "loop":
            res = run_loop(w / name, seconds=3.0 if q else 10.0, repeats=r)
        elif name == "lockstep":
            res, st.trial = run_lockstep(w / name, repeats=r, goal_x=opts.goal_x)
        elif name == "batch":
            res = run_batch(
                w / name,
                sizes=opts.robots,
                repeats=r,
                goal_x=opts.goal_x,
                study30=not q,
                distributed=st.trial,
                check=opts.check,
            )
        elif name == "recorder":
            res = run_recorder(
                w / name,
                seconds=2.0 if q else 10.0,
                repeats=opts.recorder_repeats,
                rates=RATES,
            )
        elif name == "console":
            from services.bench.console import run_console

            res = run_console(w / name, presses=5 if q else 20, repeats=r)
        elif name == "study":
            res = run_study(w / name, quick=q, repeats=opts.study_repeats)
            st.study_out = Path(res.out)
        else:
            logs = opts.logs or st.study_out
            if logs is None:
                quick = run_study(w / "report-study", quick=True, repeats=1)
                logs = Path(quick.out)
            res = run_report(logs, repeats=r)
        out[name] = res
        if on_result is not None:
            on_result(name, res)
    return m, out


def plain(obj: Any) -> Any:
    """Dataclasses as dicts, paths as strings, NaN and inf as None: JSON-ready."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [plain(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
