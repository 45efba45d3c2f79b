"""loop: `mrc controller` at 1 kHz in real time with simulator, stick reader (operator 1),
safety monitor and recorder running: period jitter p99 and deadline misses per 10,000 periods.

Each repeat runs twice: normal scheduling, then router, simulator and controller under
SCHED_FIFO (services.priority; refused without the right, which the result says).
Two views, both from outside the controller:
- its own: each motor command carries `t`, the controller's clock read right after it woke
  for the period; |Δt − dt| over consecutive commands is its period jitter, and an interval
  of more than 2·dt is a missed deadline (the loop re-anchors instead of bursting);
- the subscriber's: arrival times of the same commands at a bare Zenoh subscriber (wake-up
  jitter plus router and delivery jitter).
The controller's own count (services.runner Counters, in its stop summary line: ticks and
deadline misses over its whole life, start-up included) is reported beside them.
"""

from __future__ import annotations

import json
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from schemas.config import load_config
from schemas.topics import key
from services.bench.peers import release, session
from services.bench.procs import BenchError, procs, wait_for
from services.bench.stats import Spread, spread

_SUMMARY = re.compile(r"controller stopping;.*ticks (\d+), deadline misses (\d+)")


@dataclass(frozen=True)
class LoopRun:
    """The figures under one scheduling of router, simulator and controller."""

    scheduling: str  # normal | SCHED_FIFO n | SCHED_FIFO n refused (normal)
    periods: Spread  # motor commands seen in the window
    stamp_jitter_p99_ms: Spread  # controller's wake-up, from the motor commands' `t`
    stamp_jitter_max_ms: Spread
    arrival_jitter_p99_ms: Spread  # at a bare subscriber
    misses_per_10k: Spread  # intervals of `t` over 2·dt, per 10,000 periods
    controller_misses_per_10k: Spread  # the controller's own Counters, whole life


@dataclass(frozen=True)
class LoopResult:
    seconds: float  # measured window per repeat
    repeats: int
    services: list[str]
    normal: LoopRun  # default scheduling
    realtime: LoopRun  # router, simulator and controller under SCHED_FIFO
    target: str = "p99 jitter under 0.5 ms, misses under 0.1% (10 per 10,000)"


RT_PRIORITY = 50


def _window(s: zenoh.Session, robot: str, seconds: float) -> tuple[list[int], list[float]]:
    arrivals: list[int] = []
    stamps: list[float] = []
    lock = threading.Lock()

    def on_motor(sample: zenoh.Sample) -> None:
        now = time.perf_counter_ns()
        t = json.loads(sample.payload.to_bytes())["t"]
        with lock:
            arrivals.append(now)
            stamps.append(t)

    sub = s.declare_subscriber(key("motor", robot), on_motor)
    time.sleep(seconds)  # the measurement window itself, not synchronisation
    release(sub)
    with lock:
        return list(arrivals), list(stamps)


def run_loop(
    workdir: Path, seconds: float = 10.0, repeats: int = 3, every_service: bool = True
) -> LoopResult:
    """Each repeat measures both schedulings, one after the other."""
    services = ["simulator", "controller", "stick"] + (
        ["safety", "record"] if every_service else []
    )
    runs = [
        _run(workdir / name, seconds, repeats, every_service, prio)
        for name, prio in (("normal", 0), ("realtime", RT_PRIORITY))
    ]
    return LoopResult(
        seconds=seconds, repeats=repeats, services=services, normal=runs[0], realtime=runs[1]
    )


def _run(workdir: Path, seconds: float, repeats: int, every_service: bool, prio: int) -> LoopRun:
    dt = load_config(None).timing.control_period
    robot = "r1"
    rt = ["--rt-priority", str(prio)]
    granted: list[bool] = []
    per: dict[str, list[float]] = {k: [] for k in ("n", "sj", "smax", "aj", "miss", "cmiss")}
    for r in range(repeats):
        with procs(workdir / f"repeat{r + 1}") as ps:
            ep = ps.router(*rt)
            args = ["-e", ep, "--robot", robot]
            started = [
                ps.mrc("simulator", "simulator", "--realtime", *rt, *args),
                ps.mrc("controller", "controller", "--realtime", *rt, *args),
                ps.mrc("stick", "stick", "--source", "operator:1", "--realtime", *args),
            ]
            if every_service:
                started.append(ps.mrc("safety", "safety", "-e", ep))
                started.append(
                    ps.mrc("record", "record", "--out", str(ps.workdir / "rec"), "-e", ep)
                )
            s = session(ep)
            try:
                seen = threading.Event()

                def first(_sample: zenoh.Sample, e: threading.Event = seen) -> None:
                    e.set()

                probe = s.declare_subscriber(key("motor", robot), first)
                wait_for(seen.is_set, 60.0, "motor commands", started)
                release(probe)
                time.sleep(1.0)  # let every service settle into its rate before measuring
                arrivals, stamps = _window(s, robot, seconds)
            finally:
                release(s)
            ctl = started[1]
            ctl.stop()
            m = _SUMMARY.search(ctl.text())
            if m is None:
                raise BenchError(f"controller printed no summary line; log {ctl.log}")
            ticks, misses = int(m.group(1)), int(m.group(2))
            granted.append(f"SCHED_FIFO priority {prio}" in ctl.text())
        if len(stamps) < 3:
            raise BenchError(f"only {len(stamps)} motor commands in {seconds} s")
        ds = np.diff(np.asarray(stamps))
        da = np.diff(np.asarray(arrivals, dtype=np.float64)) / 1e9
        sj = np.abs(ds - dt)
        per["n"].append(float(len(stamps)))
        per["sj"].append(float(np.percentile(sj, 99)) * 1e3)
        per["smax"].append(float(sj.max()) * 1e3)
        per["aj"].append(float(np.percentile(np.abs(da - dt), 99)) * 1e3)
        per["miss"].append(float(np.count_nonzero(ds > 2 * dt)) / ds.size * 1e4)
        per["cmiss"].append(misses / max(ticks, 1) * 1e4)
    scheduling = "normal"
    if prio:
        scheduling = f"SCHED_FIFO {prio}" if all(granted) else f"SCHED_FIFO {prio} refused (normal)"
    return LoopRun(
        scheduling=scheduling,
        periods=spread(per["n"]),
        stamp_jitter_p99_ms=spread(per["sj"]),
        stamp_jitter_max_ms=spread(per["smax"]),
        arrival_jitter_p99_ms=spread(per["aj"]),
        misses_per_10k=spread(per["miss"]),
        controller_misses_per_10k=spread(per["cmiss"]),
    )
