"""The shipped deploy/compose.yaml under `mrc up`, in real time: a synthetic operator drives
the robot down `corridor` to the goal line, and every topic arrives at its rate: never
faster than nominal, each derived topic at its fraction of the clock it runs on. (How close
a busy machine gets to the nominal 1 kHz is `mrc bench loop`'s to measure.)"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest

from schemas.codec import decode
from schemas.course import load_course
from schemas.messages import TruthState
from services.bus import BusSettings, ZenohBus, open_bus
from services.safety.rules import GoalLine, GoalWatch
from tests.support.procs import RT_PRIORITY, Proc, mrc, wait_until

pytestmark = pytest.mark.slow

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "compose.yaml"
# Nominal rates (Hz): a loaded machine may fall short of them, never exceed them.
RATES = {
    "encoders": 1000,
    "motor": 1000,
    "truth": 200,
    "stick": 100,
    "reference": 100,
    "odom": 100,
    "ir": 1 / 0.0165,
}
# What runs on another's clock, and at what fraction of it: the simulator's truth every 5th
# tick and IR every 16.5 ticks of 1 ms; the controller's reference and odometry every 10th
# step. (Counts from a subscription that starts and stops mid-stream: a few off at each end.)
DERIVED = {
    "truth": ("encoders", 5.0),
    "ir": ("encoders", 16.5),
    "reference": ("motor", 10.0),
    "odom": ("motor", 10.0),
}
TRUTH_PERIOD = 0.005  # s of simulated time between truth messages
STALL = 20.0  # s without a truth message: the stack is stuck, whatever the load
WALL_LIMIT = 300.0  # s: the simulator at a fifth of real time still makes the time limit


@pytest.mark.timeout(WALL_LIMIT + 180)
def test_mrc_up_drives_the_corridor_in_real_time(tmp_path: Path) -> None:
    robot = "uptest"
    up = mrc(
        "up",
        "-f",
        str(DEPLOY),
        "--env",
        f"MRC_ROBOT={robot}",
        "--env",
        "MRC_STICK_SOURCE=operator:1",
        "--env",
        "MRC_CONDITION=a3",
        "--env",
        f"MRC_RT_PRIORITY={RT_PRIORITY}",  # router, simulator, controller: as deployed
        "--env",
        f"MRC_RUNS_DIR={tmp_path / 'runs'}",
        name="up",
    )
    try:
        line = up.wait_line(lambda s: "all services ready" in s, timeout=120)
        assert line
        endpoint = next(
            s.split("listening on ", 1)[1].strip() for s in up.lines() if "listening on " in s
        )
        bus = open_bus(BusSettings(connect=(endpoint,)))
        try:
            drive_to_the_goal(bus, robot, up)
        finally:
            bus.close()
    finally:
        up.signal(signal.SIGINT)
        code = up.stop(timeout=60)
    assert code == 0, "\n".join(up.lines()[-30:])


def drive_to_the_goal(bus: ZenohBus, robot: str, up: Proc) -> None:
    counts: dict[str, int] = dict.fromkeys(RATES, 0)
    truths: list[TruthState] = []

    def on_msg(key: str, payload: bytes) -> None:
        name = key.split("/")[2]
        if name in counts:
            counts[name] += 1
        if name == "truth":
            msg = decode(key, payload)
            assert isinstance(msg, TruthState)
            truths.append(msg)

    bus.subscribe(f"mrc/{robot}/*", on_msg)
    t0 = time.monotonic()
    course = load_course("corridor")
    goal = GoalWatch(GoalLine(course))
    seen = [0]
    crossed: list[float] = []
    progress = [0, t0]  # truths seen, and when their number last grew

    def simulated() -> float:
        """Simulated time since every service was ready (truth every 5 ticks of 1 ms)."""
        return (truths[-1].seq - truths[0].seq) * TRUTH_PERIOD if truths else 0.0

    def at_goal_or_out_of_time() -> bool:
        assert up.alive(), "\n".join(up.lines()[-30:])
        now, n = time.monotonic(), len(truths)
        if n > progress[0]:
            progress[:] = [n, now]
        assert now - progress[1] < STALL, f"no truth for {STALL} s: {up.lines()[-30:]}"
        while seen[0] < n and not crossed:
            tr = truths[seen[0]]
            seen[0] += 1
            when = goal.feed(tr.t, tr.x, tr.y)
            if when is not None:
                crossed.append(when)
        return bool(crossed) or simulated() > course.time_limit

    # The deadline is the course's time limit in simulated time: a busy machine runs the
    # simulator slower than the wall clock, not the robot.
    wait_until(at_goal_or_out_of_time, WALL_LIMIT, "the goal line or the time limit", poll=0.05)
    seen_by_now = dict(counts)  # the callback goes on counting
    elapsed = time.monotonic() - t0
    last = truths[-1]
    assert crossed, (
        f"not at the goal line after {simulated():.1f} s simulated ({elapsed:.0f} s wall): "
        f"x = {last.x:.2f}, y = {last.y:.2f} m, v = {last.v:.2f} m/s"
    )
    print(
        f"\ngoal line after {elapsed:.1f} s ({simulated():.1f} s simulated); rates (Hz): "
        + ", ".join(f"{n} {c / elapsed:.0f}" for n, c in seen_by_now.items())
    )
    for name, hz in RATES.items():
        n = seen_by_now[name]
        assert 0 < n <= 1.05 * hz * elapsed + 5, (name, n, elapsed)
    for name, (clock, every) in DERIVED.items():
        n, of_clock = seen_by_now[name], seen_by_now[clock]
        assert abs(n * every - of_clock) <= 3 * every, (name, n, clock, of_clock)
    assert not any(t.contact for t in truths), "a3 with operator 1 must not touch a wall"
    toppled = next((t for t in truths if t.toppled), None)
    assert toppled is None, (
        f"a3: the object toppled at t = {toppled.t:.2f} s, x = {toppled.x:.2f}, y = "
        f"{toppled.y:.2f} m, v = {toppled.v:.2f} m/s; peak |a| before it "
        f"{max(t.peak_accel for t in truths if t.seq <= toppled.seq):.2f} m/s²"
    )
