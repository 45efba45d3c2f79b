"""lockstep: simulated seconds per wall second for one trial through the distributed system
(router, recorder, safety monitor; simulator, controller and stick reader in lockstep), run
by the experiment driver exactly as a study runs it, on a short course (services.bench.courses).

Wall time runs from the driver's `run` start event to the trial's end event, so process
start-up is not counted. Each service's CPU time (its stop summary line) shows where the
wall time went.

Baseline, in the same run: a bare Zenoh ping-pong (no mrc layers) through a router, one
sample each way per round trip. A lockstep tick needs at least that one round trip
(encoders to the controller, its motor command back), so one control period over the bare
round trip is the ceiling of simulated s per wall s for any design that keeps a router
between simulator and controller and ticks every control period.
"""

from __future__ import annotations

import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from schemas.config import load_config
from services.bench.courses import sprint_text
from services.bench.peers import release, session
from services.bench.procs import BenchError, procs
from services.bench.stats import Spread, percentile, spread
from services.experiment.driver import Study, StudySettings, TrialEnd
from services.experiment.plan import make_plan
from services.trial import TrialSpec

_CPU = re.compile(r"stopping;.*cpu ([0-9.]+) s")
ROLES = ("simulator", "controller", "stick")


@dataclass(frozen=True)
class DistributedTrial:
    """One trial's end as the distributed run gave it, and what it cost."""

    spec: TrialSpec
    kind: str
    end_t: float  # s, simulated
    detail: str
    wall: float  # s, start event -> end event
    cpu: dict[str, float] = field(default_factory=dict)  # service -> CPU s over its life


@dataclass(frozen=True)
class LockstepResult:
    repeats: int
    course: str
    sim_seconds: Spread
    wall_seconds: Spread
    sim_per_wall: Spread
    tick_ms: Spread  # wall ms per 1 ms tick
    cpu_seconds: dict[str, Spread]  # per service, over the process's life
    end: str  # kind and time of the trial's end (equal on every repeat, else an error)
    bare_rtt_ms: Spread  # p50 of a bare Zenoh round trip through a router, per repeat
    ceiling_sim_per_wall: Spread  # control period / bare round trip
    target: str = "at least 10 simulated s per wall s"


def run_trial(
    workdir: Path, course_text: str, operator: str = "1", condition: str = "a3", seed: int = 1
) -> DistributedTrial:
    """One trial through the distributed system (the experiment driver's own code)."""
    cfg = load_config(None)
    plan = make_plan([operator], [condition], "sprint", course_text, seed, cfg)  # type: ignore[list-item]
    marks: dict[str, float] = {}
    ends: list[TrialEnd] = []

    def status(s: str) -> None:
        if "running" in s:
            marks["start"] = time.perf_counter()

    def ended(e: TrialEnd) -> None:
        marks["end"] = time.perf_counter()
        ends.append(e)

    Study(plan, cfg, StudySettings(out_dir=workdir), ended, status).run()
    if not ends or "start" not in marks:
        raise BenchError(f"the lockstep trial did not end; logs in {workdir / 'logs'}")
    cpu: dict[str, float] = {}
    for role in ROLES:
        log = workdir / "logs" / f"{role}-round1.log"
        m = _CPU.search(log.read_text(encoding="utf-8", errors="replace")) if log.exists() else None
        if m is not None:
            cpu[role] = float(m.group(1))
    e = ends[0]
    return DistributedTrial(
        spec=plan.trials[0],
        kind=e.kind,
        end_t=e.t,
        detail=e.detail,
        wall=marks["end"] - marks["start"],
        cpu=cpu,
    )


PING, PONG = "bench/lockstep/ping", "bench/lockstep/pong"


def bare_round_trip_ms(workdir: Path, samples: int = 2000) -> float:
    """p50 of a bare Zenoh ping-pong of a stick-sized payload through a fresh router."""
    payload = b'{"seq":0,"t":0.0,"count_l":0,"count_r":0,"torque_l":0.0,"torque_r":0.0}'
    rtt: list[float] = []
    with procs(workdir) as ps:
        ep = ps.router()
        echo = ps.peer("echo", "echo", ep, PING, PONG)
        echo.wait_text(lambda t: "ready" in t, 30.0, "echo ready")
        s = session(ep)
        got = threading.Event()
        sub = s.declare_subscriber(PONG, lambda _sample: got.set())
        pub = s.declare_publisher(PING)
        try:
            for i in range(samples + 50):
                got.clear()
                t0 = time.perf_counter()
                pub.put(payload)
                if not got.wait(2.0):
                    raise BenchError("no pong from the echo peer in 2 s")
                if i >= 50:
                    rtt.append((time.perf_counter() - t0) * 1e3)
        finally:
            release(sub, pub, s)
    return percentile(rtt, 50)


def run_lockstep(
    workdir: Path, repeats: int = 3, goal_x: float = 2.0
) -> tuple[LockstepResult, DistributedTrial]:
    text = sprint_text(goal_x)
    trials = [run_trial(workdir / f"repeat{r + 1}", text) for r in range(repeats)]
    ends = {(t.kind, round(t.end_t, 9)) for t in trials}
    if len(ends) != 1:
        raise BenchError(f"lockstep trials ended differently on repeats: {sorted(ends)}")
    cfg = load_config(None)
    dt = cfg.timing.control_period
    rtts = [bare_round_trip_ms(workdir / f"bare{r + 1}") for r in range(repeats)]
    first = trials[0]
    return (
        LockstepResult(
            repeats=repeats,
            course=f"sprint (corridor, goal at x = {goal_x:g} m)",
            sim_seconds=spread([t.end_t for t in trials]),
            wall_seconds=spread([t.wall for t in trials]),
            sim_per_wall=spread([t.end_t / t.wall for t in trials]),
            tick_ms=spread([t.wall / (t.end_t / dt) * 1e3 for t in trials]),
            cpu_seconds={r: spread([t.cpu.get(r, float("nan")) for t in trials]) for r in ROLES},
            end=f"{first.kind} at t = {first.end_t:.3f} s ({first.detail})",
            bare_rtt_ms=spread(rtts),
            ceiling_sim_per_wall=spread([dt * 1e3 / r for r in rtts]),
        ),
        first,
    )
