"""Trial loading and metrics from synthetic logs whose story is known in closed form."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from schemas.errors import LogError
from services.analysis.metrics import safety_occurrences, stick_reversals, trial_metrics
from services.analysis.table import row_of
from services.analysis.trial import column, load_trial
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
    short = SyntheticTrial("2", "a1", stop_x=3.0)
    mt = trial_metrics(load_trial(write_trial(tmp_path / "b.mcap", short)))
    assert (mt.finished, mt.control_time, mt.goal_t) == (False, None, None)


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
