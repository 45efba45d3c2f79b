"""Lockstep through real processes: deterministic streams, and the in-process runner's equal.

Two trials with the same spec run at the same time on one router (different robot ids and
lockstep groups, so each is slowed by the other at random); their message streams must be
identical message by message, since every field is a run-time field (t is simulated time).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator

import pytest

from schemas.config import Config
from schemas.messages import IrScan, Message, RunEvent, StickInput, TruthState
from schemas.topics import TOPICS
from services.inprocess import run_inprocess
from services.trial import TrialSpec
from tests.support.procs import start_router
from tests.support.trials import BEND_COURSE, LockstepRun, run_lockstep_trial, short_spec

pytestmark = pytest.mark.slow

ROBOTS = ("r7a", "r7b")
SEED = 7


@pytest.fixture(scope="module")
def runs(cfg: Config) -> Iterator[dict[str, LockstepRun]]:
    """The same trial (operator 10, a3, seed 7) twice, side by side, on robots r7a and r7b."""
    router, endpoint = start_router()
    out: dict[str, LockstepRun] = {}
    errors: list[BaseException] = []

    def one(robot: str) -> None:
        try:
            spec = short_spec(robot=robot, seed=SEED)
            out[robot] = run_lockstep_trial(endpoint, spec, cfg, group=f"ls-{robot}")
        except BaseException as exc:  # re-raised in the test thread
            errors.append(exc)

    try:
        threads = [threading.Thread(target=one, args=(r,)) for r in ROBOTS]
        for th in threads:
            th.start()
        for th in threads:
            th.join(120.0)
        if errors:
            raise errors[0]
        assert set(out) == set(ROBOTS), "a lockstep trial did not finish"
        yield out
    finally:
        router.stop()
        router.kill()


def bend_spec(operator: str = "10", condition: str = "a4", robot: str = "r7bend") -> TrialSpec:
    return short_spec(operator, condition, SEED, robot, f"bend-{robot}", course=BEND_COURSE)


@pytest.fixture(scope="module")
def bend_run(cfg: Config) -> Iterator[LockstepRun]:
    """a4 (operator 10, seed 7) through a narrow bend, where its memory bounds it."""
    router, endpoint = start_router()
    try:
        yield run_lockstep_trial(endpoint, bend_spec(), cfg, group="ls-bend")
    finally:
        router.stop()
        router.kill()


def by_topic(run: LockstepRun) -> dict[str, list[Message]]:
    """Messages per topic name (the robot ids of the two runs differ, the topics do not)."""
    out: dict[str, list[Message]] = {}
    for k, m in run.messages:
        out.setdefault(k.split("/")[2], []).append(m)
    return out


def stop_release(run: LockstepRun, robot: str) -> StickInput | None:
    """The stick reader's explicit zero on shutdown: the last stick message, released."""
    sticks = run.of("stick", robot)
    last = sticks[-1] if sticks else None
    if isinstance(last, StickInput) and not last.deadman and last.seq == len(sticks) - 1:
        return last
    return None


def first_difference(a: list[Message], b: list[Message]) -> str | None:
    for i, (x, y) in enumerate(zip(a, b, strict=False)):
        dx, dy = x.model_dump(), y.model_dump()
        if dx != dy:
            fields = [f for f in dx if dx[f] != dy.get(f)]
            return f"message {i}: fields {fields}: {[(dx[f], dy[f]) for f in fields]}"
    if len(a) != len(b):
        return f"lengths differ: {len(a)} vs {len(b)}"
    return None


def test_both_runs_end_at_the_goal(runs: dict[str, LockstepRun]) -> None:
    for robot, run in runs.items():
        assert run.exit_codes == {"simulator": 0, "controller": 0, "stick": 0}, robot
        assert run.end.kind == "goal", (robot, run.end)
        ticks = round(run.end.t / 0.001)
        # One truth message every 5 ticks, from tick 0 to the end.
        truth = run.of("truth", robot)
        assert [m.t for m in truth] == [i * 0.005 for i in range(ticks // 5 + 1)]
        # Encoders every tick; the controller answers each reading with a motor command of
        # the same stamp (the last one may be cut off by the end of the trial).
        enc = run.of("encoders", robot)
        motor = run.of("motor", robot)
        assert [m.t for m in enc] == [k * 0.001 for k in range(len(enc))]
        assert len(enc) in (ticks, ticks + 1)
        assert [m.t for m in motor] == [m.t for m in enc][: len(motor)]
        assert len(motor) >= len(enc) - 1
        assert [m.seq for m in motor] == list(range(len(motor)))
        # The IR sensors see the walls: their readings take part in the trial.
        scans = [m for m in run.of("ir", robot) if isinstance(m, IrScan)]
        assert any(r is not None for m in scans for r in m.ranges)


def test_same_seed_same_messages_on_every_key(runs: dict[str, LockstepRun]) -> None:
    # Every message counts, the stick reader's release on shutdown too (it is stamped with
    # the last tick's simulated time, so it is the same in both runs).
    a, b = (by_topic(runs[r]) for r in ROBOTS)
    assert set(a) == set(b)
    assert {"stick", "motor", "encoders", "ir", "reference", "odom", "truth", "run"} <= set(a)
    assert set(a) <= set(TOPICS)
    for name in sorted(a):
        diff = first_difference(a[name], b[name])
        assert diff is None, f"topic {name}: {diff}"


def test_stick_release_on_stop_is_stamped_in_simulated_time(
    runs: dict[str, LockstepRun],
) -> None:
    for robot, run in runs.items():
        release = stop_release(run, robot)
        assert release is not None, "the stick reader sent no release on stop"
        # In lockstep, run time is simulated time: nothing may be stamped after the last tick.
        assert release.t <= run.end.t, (robot, release.t, run.end.t)


def test_inprocess_equals_distributed(cfg: Config, runs: dict[str, LockstepRun]) -> None:
    robot = ROBOTS[0]
    run = runs[robot]
    [outcome] = run_inprocess(cfg, [short_spec(robot=robot, seed=SEED)], keep_truth=True)
    assert (outcome.ended, outcome.end_t) == (run.end.kind, run.end.t)
    assert outcome.goal_t is not None
    assert f"t = {outcome.goal_t:.3f} s" in run.end.detail
    truth = [m for m in run.of("truth", robot) if isinstance(m, TruthState)]
    distributed = [(m.t, m.x, m.y) for m in truth]
    inprocess = [(float(p["t"]), float(p["x"]), float(p["y"])) for p in outcome.truth]
    assert len(inprocess) == len(distributed)
    for i, (p, q) in enumerate(zip(inprocess, distributed, strict=True)):
        assert p == q, f"truth {i}: in-process {p} vs distributed {q}"
    assert all(math.isfinite(x) for _, x, _ in distributed)
    # The trial went somewhere: the robot crossed the goal line.
    assert distributed[-1][1] >= 1.8


def test_a4_in_a_bend_in_process_among_others_equals_distributed_alone(
    cfg: Config, bend_run: LockstepRun
) -> None:
    """a4's memory and turning guard look at each robot's own scans and motion only: the
    robot alone in its controller process drives exactly as it does in process beside
    robots in other conditions, whose scans change on ticks where its own do not."""
    target = bend_spec()
    others = [bend_spec("8", "a4", "n8"), bend_spec("6", "a1", "n6"), bend_spec("3", "a2", "n3")]
    outcomes = run_inprocess(cfg, [others[0], target, *others[1:]], keep_truth=True)
    outcome = outcomes[1]
    assert outcome.spec == target
    assert (
        (outcome.ended, outcome.end_t)
        == (bend_run.end.kind, bend_run.end.t)
        == (
            "goal",
            outcome.end_t,
        )
    )
    truth = [m for m in bend_run.of("truth", target.robot) if isinstance(m, TruthState)]
    distributed = [(m.t, m.x, m.y) for m in truth]
    inprocess = [(float(p["t"]), float(p["x"]), float(p["y"])) for p in outcome.truth]
    assert len(inprocess) == len(distributed)
    for i, (p, q) in enumerate(zip(inprocess, distributed, strict=True)):
        assert p == q, f"truth {i}: in-process {p} vs distributed {q}"
    # It went round the bend: the goal line is across the corridor after it.
    assert distributed[-1][2] >= 1.2


def test_run_events_carry_the_trial(runs: dict[str, LockstepRun]) -> None:
    robot = ROBOTS[0]
    events = [m for m in runs[robot].of("run", robot) if isinstance(m, RunEvent)]
    assert [e.kind for e in events] == ["start", "goal"]
    start, goal = events
    assert (goal.run_id, goal.operator, goal.condition, goal.seed) == (
        start.run_id,
        start.operator,
        start.condition,
        start.seed,
    )
