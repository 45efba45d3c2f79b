"""mrc plot's acceleration panel: the paper's scale, and an impact clipped and marked;
Fig. 10 with trials that stalled, timed out or collided short of the goal."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.image import imread

from schemas.config import Config
from services.analysis.figures import ACCEL_SPAN, accel_panel, fig10, fig10_figure
from services.analysis.table import load_study
from tests.support.logs import GOAL_X, SyntheticTrial, write_trial


def test_an_impact_is_clipped_and_marked_and_the_rest_stays_readable() -> None:
    vmax = Config().accel_limit
    t = np.linspace(0.0, 4.0, 801)
    a = 0.8 * vmax * np.sin(2 * np.pi * t / 2.0)
    a[400] = -800.0  # one physics step against a wall
    ax = Figure().add_subplot()
    assert accel_panel(ax, t, a, vmax) == 1
    lo, hi = ax.get_ylim()
    span = ACCEL_SPAN * vmax
    assert hi == pytest.approx(1.08 * span)
    assert lo == pytest.approx(-1.08 * span)
    drawn = ax.get_lines()[0].get_ydata()
    assert np.max(np.abs(drawn)) == pytest.approx(span)  # the spike sits at the edge
    np.testing.assert_array_equal(np.delete(drawn, 400), np.delete(a, 400))  # all else as is
    marker = [ln for ln in ax.get_lines() if ln.get_marker() == "v"]
    assert len(marker) == 1
    assert [t.get_text() for t in ax.texts] == ["-800 m/s²"]
    # The ±v̇max lines are within the panel, a few times smaller than its span.
    assert sorted(ln.get_ydata()[0] for ln in ax.get_lines()[1:3]) == [-vmax, vmax]


def test_nothing_beyond_the_span_draws_no_marker() -> None:
    vmax = Config().accel_limit
    t = np.linspace(0.0, 1.0, 11)
    ax = Figure().add_subplot()
    assert accel_panel(ax, t, np.full(11, 1.5 * vmax), vmax) == 0
    assert not [ln for ln in ax.get_lines() if ln.get_marker() == "v"]
    assert not ax.texts


def test_fig10_letters_stalled_and_timed_out_trials_at_their_duration(tmp_path: Path) -> None:
    stories = [
        SyntheticTrial("1", "a1", duration=GOAL_X + 0.5),  # finished in 5 s
        SyntheticTrial("1", "a2", stop_x=1.0, duration=9.0),  # held 8 s: stalled
        SyntheticTrial("2", "a1", stop_x=1.0, duration=7.5, deadman=False),  # timed out
        SyntheticTrial("2", "a2", stop_x=1.0, duration=3.0, collisions=((1.5, 1.6),)),
    ]
    study = load_study([write_trial(tmp_path / f"{s.run_id}.mcap", s) for s in stories])
    assert [r.metrics.outcome for r in study.rows] == [
        "finished", "stalled", "timed_out", "collided",
    ]  # fmt: skip
    ax = fig10_figure(study).axes[0]
    texts = {t.get_text(): t.get_position() for t in ax.texts}
    assert set(texts) == {"S", "T", "DNF"}
    assert texts["S"][1] == pytest.approx(9.0)  # at the stalled trial's duration
    assert texts["T"][1] == pytest.approx(7.5)
    dotted = [b for b in ax.patches if b.get_hatch() == ".."]
    assert sorted(round(b.get_height(), 6) for b in dotted) == [7.5, 9.0]
    assert ax.get_ylim()[1] > texts["DNF"][1] > 9.0  # DNF above every drawn bar
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "S: stalled, T: timed out (at its duration)" in legend
    png = fig10(study, tmp_path / "fig10.png")
    assert imread(png).shape[1] > 400
