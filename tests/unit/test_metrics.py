"""Trial loading and metrics from synthetic logs whose story is known in closed form."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from schemas.errors import LogError
from services.analysis.metrics import (
    DRIVE_FRACTION,
    PROGRESS_DT,
    STALL_DISTANCE,
    STALL_TIME,
    driving_forward,
    first_stall,
    progress_along,
    safety_occurrences,
    stick_reversals,
    trial_metrics,
)
from services.analysis.table import row_of
from services.analysis.trial import column, load_trial
from services.operator.track import Track
from tests.support.logs import CLEAR, GOAL_X, SyntheticTrial, truncate, write_trial


def test_load_reads_metadata_course_and_the_wanted_channels(tmp_path: Path) -> None:
    s = SyntheticTrial("03", "a2", robot="exp-op03-a2", seed=4, duration=2.0, dense=True, junk=2)
    trial = load_trial(write_trial(tmp_path / "t.mcap", s))
    i = trial.info
    assert (i.run_id, i.operator, i.condition, i.robot, i.seed) == (
        s.run_id, "03", "a2", "exp-op03-a2", 4,
    )  # fmt: skip
    assert trial.course.name == "straight"
    assert trial.config == s.config
    assert len(trial.truth) == round(2.0 / s.truth_dt) + 1
    assert len(trial.stick) == len(trial.reference) == 201
    assert [ev.kind for ev in trial.run_events] == ["start", "end"]
    assert trial.undecodable == {"truth": 2}
    assert row_of(trial, trial_metrics(trial)).record()["undecodable"] == 2
    assert trial.recorder["closed"] == "clean"
    assert np.all(np.diff(column(trial.truth, "t")) > 0)


def test_metrics_of_a_trial_with_collision_topple_and_slip(tmp_path: Path) -> None:
    # The robot moves from t = 0.3 s at 0.7 m/s: the goal at x = 5 m is crossed between two
    # truth samples, at 0.3 + 5 / 0.7 s, which linear interpolation recovers exactly.
    s = SyntheticTrial(
        "1", "a1", speed=0.7, start_t=0.3, duration=8.0, collisions=((1.0, 1.2), (2.5, 2.6)),
        topple_at=3.0, slips=((4.0, 4.5),), reversals=3,
    )  # fmt: skip
    trial = load_trial(write_trial(tmp_path / "t.mcap", s))
    mt = trial_metrics(trial)
    assert (mt.collision, mt.collisions, mt.tumble, mt.tumble_onset, mt.slip) == (
        True, 2, True, True, True,
    )  # fmt: skip
    assert mt.finished
    assert mt.outcome == "collided"  # though it reached the goal: its control time is kept
    assert mt.control_time == pytest.approx(GOAL_X / 0.7, abs=1e-9)
    assert mt.goal_t == pytest.approx(0.3 + GOAL_X / 0.7, abs=1e-9)
    assert mt.min_clearance == pytest.approx(-0.002)
    assert mt.peak_accel_ratio == pytest.approx(4.0 / trial.config.object.tip_accel)
    assert mt.stick_reversals == 3
    assert mt.duration == pytest.approx(8.0 - 0.3)
    starts = [(o.kind, o.t) for o in mt.occurrences if o.phase != "end"]
    assert starts[:2] == [("collision", pytest.approx(1.0)), ("collision", pytest.approx(2.5))]
    assert ("toppled", pytest.approx(3.0)) in starts
    assert mt.occurrences == tuple(safety_occurrences(trial))


def test_a_clean_trial_and_one_that_stops_short(tmp_path: Path) -> None:
    clean = trial_metrics(load_trial(write_trial(tmp_path / "a.mcap", SyntheticTrial("2", "a3"))))
    flags = (clean.collision, clean.tumble, clean.slip, clean.tumble_onset)
    assert flags == (False, False, False, False)
    assert clean.min_clearance == pytest.approx(CLEAR)
    assert clean.control_time == pytest.approx(GOAL_X, abs=1e-9)
    assert (clean.outcome, clean.stall_s, clean.stall_t) == ("finished", None, None)
    short = SyntheticTrial("2", "a1", stop_x=3.0)  # held for 4 s before the log ends
    mt = trial_metrics(load_trial(write_trial(tmp_path / "b.mcap", short)))
    assert (mt.finished, mt.control_time, mt.goal_t) == (False, None, None)
    assert (mt.outcome, mt.stall_s, mt.stall_t) == ("timed_out", None, None)


def test_a_robot_held_against_forward_sticks_stalls_where_it_stopped(tmp_path: Path) -> None:
    # It drives 2 m in 2 s from the start at 0.5 s, then is held there (as the obstacle brake
    # holds it) for 6 s with both sticks at 0.8 and the deadman held.
    s = SyntheticTrial("4", "a2", start_t=0.5, stop_x=2.0, duration=8.5)
    mt = trial_metrics(load_trial(write_trial(tmp_path / "t.mcap", s)))
    assert (mt.outcome, mt.finished, mt.collision) == ("stalled", False, False)
    assert mt.stall_t == pytest.approx(2.0, abs=PROGRESS_DT)
    assert mt.stall_s == pytest.approx(2.0, abs=STALL_DISTANCE)
    assert mt.duration == pytest.approx(8.0)


def test_a_collision_outranks_a_stall_which_is_still_recorded(tmp_path: Path) -> None:
    s = SyntheticTrial("4", "a2", stop_x=2.0, duration=9.0, collisions=((8.0, 8.2),))
    mt = trial_metrics(load_trial(write_trial(tmp_path / "t.mcap", s)))
    assert mt.outcome == "collided"
    assert mt.stall_t == pytest.approx(2.0, abs=PROGRESS_DT)
    assert mt.stall_s == pytest.approx(2.0, abs=STALL_DISTANCE)


@pytest.mark.parametrize(
    ("story", "why"),
    [
        (SyntheticTrial("5", "a3", speed=0.05, duration=30.0), "creeps 0.25 m per 5 s"),
        (SyntheticTrial("5", "a3", stop_x=1.0, duration=12.0, deadman=False), "released"),
        (SyntheticTrial("5", "a3", stop_x=1.0, duration=12.0, stick=0.25), "sticks barely on"),
        (SyntheticTrial("5", "a3", stop_x=1.0, duration=1.0 + STALL_TIME - 0.2), "held < 5 s"),
    ],
)
def test_not_arriving_without_a_stall_is_a_time_out(
    tmp_path: Path, story: SyntheticTrial, why: str
) -> None:
    mt = trial_metrics(load_trial(write_trial(tmp_path / "t.mcap", story)))
    assert (mt.outcome, mt.stall_s, mt.stall_t, mt.finished) == ("timed_out", None, None, False), (
        why
    )


def test_progress_stays_on_its_leg_where_the_course_doubles_back() -> None:
    # A hairpin: out along y = 0, back along y = 0.4. Driving out at y = 0.25 is nearer the
    # way back, which a projection on the whole centreline would pick.
    track = Track.from_points([[0.0, 0.0], [2.0, 0.0], [2.0, 0.4], [0.0, 0.4]])
    x = np.arange(0.0, 1.8, 0.05)
    s = progress_along(track, np.stack([x, np.full_like(x, 0.25)], axis=1))
    np.testing.assert_allclose(s, x, atol=1e-12)
    # Progress starts from the start: a first point by the way back is taken on the way out.
    assert progress_along(track, np.array([[0.5, 0.35]]))[0] == pytest.approx(0.5)


def test_first_stall_needs_both_no_progress_and_driving() -> None:
    n = round(STALL_TIME / PROGRESS_DT)
    s = np.concatenate([np.linspace(0.0, 1.0, 20), np.full(n + 10, 1.0)])
    drive = np.ones(len(s), dtype=bool)
    assert first_stall(s, drive, n) == 19  # from the first sample at rest
    assert first_stall(s, np.zeros(len(s), dtype=bool), n) is None
    mostly = drive.copy()
    mostly[19 : 19 + n + 10 : 4] = False  # a quarter of the time released
    assert np.mean(mostly[19:]) < DRIVE_FRACTION
    assert first_stall(s, mostly, n) is None
    assert first_stall(s[: 19 + n], drive[: 19 + n], n) is None  # not yet 5 s at rest
    creep = np.arange(200) * (1.1 * STALL_DISTANCE / n)  # just over the distance per window
    assert first_stall(creep, np.ones(200, dtype=bool), n) is None


def test_driving_forward_takes_the_stick_as_the_controller_does() -> None:
    t = np.array([0.0, 1.0, 2.0, 3.0])
    left = np.array([1.0, 1.0, 0.5, 1.0])
    right = np.array([1.0, -0.6, 0.5, 1.0])
    held = np.array([True, True, True, False])
    at = np.array([-0.1, 0.1, 0.5, 1.1, 2.1, 3.1])
    got = driving_forward(t, left, right, held, at, timeout=0.25)
    # before any stick; fresh forward; stale (0.5 s old); a turn in place; 0.5 forward;
    # released
    assert got.tolist() == [False, True, False, False, True, False]
    assert not driving_forward(t[:0], left[:0], right[:0], held[:0], at, 0.25).any()


def test_stick_reversals_need_the_band_crossed() -> None:
    f = np.array([0.0, 0.5, 0.1, -0.1, 0.3, -0.25, -0.9, 0.19, -0.3, 0.21])
    # held signs: + (0.5) + (0.3) - (-0.25) - (-0.9) - (-0.3) + (0.21): two reversals
    assert stick_reversals(f, f) == 2
    assert stick_reversals(np.array([0.4, -0.4]), np.array([0.4, 0.4])) == 0  # a pure turn


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        ("truncated", "truncated"),
        ("text", "not an MCAP file"),
        ("no_metadata", "no `mrc.run` metadata"),
        ("missing", "cannot read: No such file"),
    ],
)
def test_bad_files_are_named(tmp_path: Path, make: str, needle: str) -> None:
    good = write_trial(tmp_path / "good.mcap", SyntheticTrial("1", "a1", duration=1.0))
    bad = tmp_path / f"{make}.mcap"
    if make == "truncated":
        truncate(good, bad)
    elif make == "text":
        bad.write_text("hello\n")
    elif make == "no_metadata":
        write_trial(bad, SyntheticTrial("1", "a1", duration=1.0), metadata=False)
    with pytest.raises(LogError, match=needle) as err:
        load_trial(bad)
    assert err.value.path == str(bad)
    assert str(bad) in str(err.value)
