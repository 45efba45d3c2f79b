"""The in-process runner: a trial's outcome does not depend on the batch it runs in."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from schemas.config import Config
from schemas.errors import ConfigError
from services.inprocess import TrialOutcome, run_inprocess
from services.simulator.core import TruthRows
from services.trial import TrialSpec
from tests.support.trials import GOAL_X, HALF_WIDTH, SHORT_COURSE, TIME_LIMIT, short_spec


def goal_at(x: float) -> str:
    return f"goal: [[{x}, -{HALF_WIDTH}], [{x}, {HALF_WIDTH}]]"


# The short course cut down for speed: goal line 0.4 m ahead, 1 s to reach it.
QUICK = SHORT_COURSE.replace(f"time_limit: {TIME_LIMIT}", "time_limit: 1.0").replace(
    goal_at(GOAL_X), goal_at(0.4)
)


def quick(operator: str, condition: str, seed: int, robot: str) -> TrialSpec:
    return replace(
        short_spec(operator=operator, condition=condition, seed=seed, robot=robot, run_id=robot),
        course_text=QUICK,
    )


def same(a: TrialOutcome, b: TrialOutcome) -> None:
    assert (a.ended, a.end_t, a.goal_t) == (b.ended, b.end_t, b.goal_t)
    assert a.truth == b.truth


def test_quick_course_is_the_short_one_cut_down() -> None:
    assert goal_at(0.4) in QUICK
    assert "time_limit: 1.0" in QUICK


def test_a_trial_alone_equals_the_same_trial_in_a_batch_of_three(cfg: Config) -> None:
    spec = quick("10", "a3", 7, "alone")
    others = [quick("3", "a1", 7, "left"), quick("5", "a2", 9, "right")]
    [alone] = run_inprocess(cfg, [spec], keep_truth=True)
    batch = run_inprocess(cfg, [others[0], spec, others[1]], keep_truth=True)
    assert [o.spec for o in batch] == [others[0], spec, others[1]]
    assert alone.ended == "goal"
    assert alone.truth, "keep_truth kept nothing"
    same(alone, batch[1])
    # The neighbours are trials of their own, not copies of it.
    assert batch[0].truth != alone.truth
    assert batch[2].truth != alone.truth
    # Each neighbour alone also equals itself in the batch (whatever its position).
    [first] = run_inprocess(cfg, [others[0]], keep_truth=True)
    same(first, batch[0])


@pytest.fixture(scope="module")
def watched(cfg: Config) -> tuple[TrialOutcome, list[tuple[int, float, int]]]:
    """One quick trial, and what its on_truth callback saw: (tick, t, batch size)."""
    seen: list[tuple[int, float, int]] = []

    def sink(k: int, t: float, rows: TruthRows) -> None:
        seen.append((k, t, len(rows.x)))

    [o] = run_inprocess(cfg, [quick("10", "a3", 7, "r1")], keep_truth=True, on_truth=sink)
    return o, seen


def test_outcome_fields_follow_the_course(
    cfg: Config, watched: tuple[TrialOutcome, list[tuple[int, float, int]]]
) -> None:
    o, _ = watched
    assert o.ended == "goal"
    assert o.end_t is not None
    assert o.goal_t is not None
    # The crossing is interpolated inside the last truth interval (5 ms), at x = 0.4 m.
    dt_truth = cfg.timing.truth_period
    assert o.end_t - dt_truth <= o.goal_t <= o.end_t
    last, before = o.truth[-1], o.truth[-2]
    assert float(before["x"]) < 0.4 <= float(last["x"])
    assert last["t"] == o.end_t
    ts = [float(p["t"]) for p in o.truth]
    assert ts[0] == 0.0
    assert np.allclose(np.diff(ts), dt_truth)


def test_on_truth_sees_every_truth_tick(
    cfg: Config, watched: tuple[TrialOutcome, list[tuple[int, float, int]]]
) -> None:
    o, seen = watched
    assert [(k, t) for k, t, _ in seen] == [
        (round(float(p["t"]) / cfg.timing.control_period), float(p["t"])) for p in o.truth
    ]
    assert all(n == 1 for _, _, n in seen)


def test_time_limit_ends_a_trial_that_does_not_arrive(cfg: Config) -> None:
    far = QUICK.replace(goal_at(0.4), goal_at(2.9))
    spec = replace(quick("10", "a3", 7, "r1"), course_text=far)
    [o] = run_inprocess(cfg, [spec])
    assert (o.ended, o.end_t, o.goal_t) == ("timeout", 1.0, None)
    assert o.truth == []  # keep_truth is off


def test_refuses_mixed_courses_and_non_synthetic_operators(cfg: Config) -> None:
    assert run_inprocess(cfg, []) == []
    a = quick("10", "a3", 7, "a")
    b = replace(quick("3", "a3", 7, "b"), course_text=SHORT_COURSE)
    with pytest.raises(ValueError, match="same course"):
        run_inprocess(cfg, [a, b])
    with pytest.raises(ValueError, match=r"synthetic operators and stick scripts only.*keyboard"):
        run_inprocess(cfg, [replace(a, operator="keyboard")])
    with pytest.raises(ConfigError, match=r"x\.csv"):  # a script runs, if its file exists
        run_inprocess(cfg, [replace(a, operator="script:x.csv")])


def test_a_stick_script_drives_its_robot_beside_synthetic_operators(
    cfg: Config, tmp_path: Path
) -> None:
    """Full sticks straight ahead beside a synthetic operator: the scripted robot drives
    straight down the course to the goal line, and its neighbour's trial is unchanged."""
    script = tmp_path / "full.csv"
    script.write_text("t,left,right\n0,1,1\n5,1,1\n")
    alone = run_inprocess(cfg, [quick("5", "a1", 3, "op")], keep_truth=True)[0]
    scripted = replace(quick("5", "a1", 3, "s"), operator=f"script:{script}")
    both = run_inprocess(cfg, [quick("5", "a1", 3, "op"), scripted], keep_truth=True)
    same(both[0], alone)
    assert both[1].ended == "goal"
    xs = np.array([row["x"] for row in both[1].truth])
    ys = np.array([row["y"] for row in both[1].truth])
    assert np.all(np.diff(xs) >= 0.0)  # only ever forward
    assert np.abs(ys).max() < 1e-6  # and straight: equal sticks, nothing in range
