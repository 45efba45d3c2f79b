"""The shipped deploy/compose.yaml under `mrc up`, in real time: a synthetic operator drives
the robot down `corridor` to the goal line, and every topic arrives at its rate."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest

from schemas.codec import decode
from schemas.course import load_course
from schemas.messages import TruthState
from services.bus import BusSettings, open_bus
from services.safety.rules import GoalLine, GoalWatch
from tests.support.procs import mrc, wait_until

pytestmark = pytest.mark.slow

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "compose.yaml"
# Nominal rates (Hz) and the least fraction of them we accept on a busy two-core machine.
RATES = {
    "encoders": 1000,
    "motor": 1000,
    "truth": 200,
    "stick": 100,
    "reference": 100,
    "odom": 100,
    "ir": 1 / 0.0165,
}
LEAST = 0.5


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

        def at_goal() -> bool:
            while seen[0] < len(truths) and not crossed:
                tr = truths[seen[0]]
                seen[0] += 1
                when = goal.feed(tr.t, tr.x, tr.y)
                if when is not None:
                    crossed.append(when)
            return bool(crossed)

        wait_until(at_goal, timeout=120, what="the robot at corridor's goal line")
        elapsed = time.monotonic() - t0
        for name, hz in RATES.items():
            assert counts[name] >= LEAST * hz * elapsed * 0.8, (name, counts[name], elapsed)
        assert not any(t.contact for t in truths), "a3 with operator 1 must not touch a wall"
        assert not any(t.toppled for t in truths)
        bus.close()
    finally:
        up.signal(signal.SIGINT)
        code = up.stop(timeout=60)
    assert code == 0, "\n".join(up.lines()[-30:])
