"""mrc plot's acceleration panel: the paper's scale, and an impact clipped and marked."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.figure import Figure

from schemas.config import Config
from services.analysis.figures import ACCEL_SPAN, accel_panel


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
