"""Table 2, per-condition summaries, paired Wilcoxon and every renderer, parsed back."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from schemas.errors import LogError
from schemas.messages import Condition
from services.analysis.metrics import Outcome, TrialMetrics
from services.analysis.stats import MIN_PAIRS, mean_sd, paired_wilcoxon
from services.analysis.table import (
    LEGEND,
    NO,
    STALLED,
    TIMED_OUT,
    YES,
    Study,
    TrialRow,
    build_study,
    collect_logs,
    load_study,
    render_csv,
    render_json,
    render_markdown,
    render_text,
    table2_rows,
)
from tests.support.logs import GOAL_X, PAPER_PATTERN, study


def metrics(
    control_time: float | None,
    collision: bool = False,
    tumble: bool = False,
    slip: bool = False,
    stalled: bool = False,
) -> TrialMetrics:
    finished = control_time is not None
    outcome: Outcome = (
        "collided" if collision else "finished" if finished else
        "stalled" if stalled else "timed_out"
    )  # fmt: skip
    return TrialMetrics(
        collision=collision, tumble=tumble, slip=slip, tumble_onset=tumble,
        collisions=int(collision), control_time=control_time, finished=finished,
        goal_t=control_time, min_clearance=0.1, peak_accel_ratio=0.5, stick_reversals=0,
        duration=10.0, occurrences=(), outcome=outcome,
        stall_s=1.5 if stalled else None, stall_t=4.0 if stalled else None,
    )  # fmt: skip


def row(op: str, cond: Condition, t: float | None, **kw: bool) -> TrialRow:
    return TrialRow(f"{op}-{cond}.mcap", f"{op}-{cond}", op, cond, metrics(t, **kw))


@pytest.fixture(scope="module")
def paper(tmp_path_factory: pytest.TempPathFactory) -> Study:
    tmp = tmp_path_factory.mktemp("paper")
    study(tmp, PAPER_PATTERN)
    return load_study(collect_logs([tmp]))


def test_table2_from_logs_follows_the_pattern(paper: Study) -> None:
    assert paper.operators == ("1", "2", "3")
    assert paper.conditions == ("a1", "a2", "a3")
    expected = [
        [op] + [YES if flag else NO for c in ("a1", "a2", "a3") for flag in conds[c][1:]]
        for op, conds in PAPER_PATTERN.items()
    ]
    assert table2_rows(paper) == expected
    a1 = paper.summaries[0]
    assert (a1.trials, a1.collisions, a1.tumbles, a1.slips, a1.finished) == (3, 2, 3, 0, 3)
    times = [GOAL_X / PAPER_PATTERN[op]["a1"][0] for op in ("1", "2", "3")]
    assert a1.mean_time == pytest.approx(np.mean(times), abs=1e-9)
    assert a1.sd_time == pytest.approx(np.std(times, ddof=1), abs=1e-9)
    assert [(t.a, t.b, t.n, t.note) for t in paper.tests] == [
        ("a1", "a2", 3, "n too small"),
        ("a2", "a3", 3, "n too small"),
    ]


def test_wilcoxon_equals_scipy_over_operators_who_finished_both() -> None:
    rng = np.random.default_rng(3)
    a1 = {str(i): float(v) for i, v in enumerate(rng.uniform(20, 40, 10), start=1)}
    a2 = {op: t - float(rng.uniform(-2, 10)) for op, t in a1.items()}
    rows = [row(op, "a1", t) for op, t in a1.items()] + [row(op, "a2", t) for op, t in a2.items()]
    rows[3] = row("4", "a1", None)  # operator 4 did not finish a1: left out of the pairs
    rows.append(row("11", "a2", 30.0))  # no a1 trial: left out
    s = build_study(rows)
    (test,) = s.tests
    ops = [op for op in a1 if op != "4"]
    ref = scipy.stats.wilcoxon([a1[o] for o in ops], [a2[o] for o in ops])
    assert test.operators == tuple(ops)
    assert test.n == 9
    assert test.statistic == pytest.approx(float(ref.statistic))
    assert test.p == pytest.approx(float(ref.pvalue))
    assert test.median_diff == pytest.approx(float(np.median([a2[o] - a1[o] for o in ops])))
    assert s.operators[-2:] == ("10", "11")  # natural order


def test_small_n_and_summary_statistics() -> None:
    few = {str(i): float(i) for i in range(MIN_PAIRS - 1)}
    t = paired_wilcoxon("a2", "a3", few, {k: v + 1 for k, v in few.items()})
    assert (t.n, t.p, t.statistic, t.note, t.median_diff) == (MIN_PAIRS - 1, None, None,
                                                               "n too small", 1.0)  # fmt: skip
    same = {str(i): float(i) for i in range(8)}
    assert paired_wilcoxon("a1", "a2", same, same).p == pytest.approx(1.0)
    assert mean_sd([]) == (None, None)
    assert mean_sd([2.0]) == (2.0, None)
    m, sd = mean_sd([1.0, 2.0, 4.0])
    assert (m, sd) == (pytest.approx(7 / 3), pytest.approx(np.std([1, 2, 4], ddof=1)))


def test_several_trials_in_a_cell_and_missing_cells() -> None:
    rows = [
        row("1", "a1", 10.0),
        row("1", "a1", 14.0, collision=True),
        row("1", "a4", None, tumble=True),
        row("2", "a4", 8.0),
    ]
    s = build_study(rows)
    assert s.conditions == ("a1", "a4")
    cell = s.cells[("1", "a1")]
    assert (cell.trials, cell.collision, cell.tumble, cell.control_time) == (2, True, False, 12.0)
    # Operator 1's a4 trial neither finished nor stalled: its marks say it timed out.
    late = [NO + TIMED_OUT, YES + TIMED_OUT]
    assert table2_rows(s) == [["1", YES, NO, *late], ["2", "–", "–", NO, NO]]
    assert s.tests == ()  # a1 and a4 are not a pair


def test_renderers_parse_back(paper: Study) -> None:
    data = json.loads(render_json(paper))
    assert len(data["trials"]) == 9
    by_id = {t["run_id"]: t for t in data["trials"]}
    t1 = by_id["op1-a1-s0"]
    assert (t1["operator"], t1["condition"], t1["collision"], t1["tumble"]) == ("1", "a1", True,
                                                                                 True)  # fmt: skip
    assert t1["control_time"] == pytest.approx(GOAL_X / PAPER_PATTERN["1"]["a1"][0])
    assert t1["min_clearance"] == pytest.approx(-0.002)
    assert data["summary"]["table2"]["2"]["a2"] == {
        "collision": False, "tumble": False, "trials": 1, "finished": 1,
        "control_time": pytest.approx(GOAL_X / PAPER_PATTERN["2"]["a2"][0]),
        "stalled": 0, "timed_out": 0,
    }  # fmt: skip
    assert data["summary"]["per_condition"]["a1"]["collisions"] == 2
    assert data["summary"]["per_condition"]["a1"]["outcomes"] == {
        "finished": 1, "collided": 2, "stalled": 0, "timed_out": 0,
    }  # fmt: skip
    assert {t["outcome"] for t in data["trials"]} == {"finished", "collided"}
    assert data["summary"]["tests"][0]["note"] == "n too small"

    rows = list(csv.DictReader(io.StringIO(render_csv(paper))))
    assert [r["run_id"] for r in rows] == [t["run_id"] for t in data["trials"]]
    for r in rows:
        t = by_id[r["run_id"]]
        assert r["collision"] == ("true" if t["collision"] else "false")
        assert float(r["control_time"]) == t["control_time"]
        assert float(r["peak_accel_ratio"]) == t["peak_accel_ratio"]

    md = render_markdown(paper)
    assert f"| 1 | {YES} | {YES} | {NO} | {YES} | {NO} | {NO} |" in md
    text = render_text(paper)
    assert "Table 2" in text
    assert "a1 vs a2: n = 3, n too small" in text


def test_stalled_and_timed_out_cells_are_marked_and_counted() -> None:
    rows = [
        row("1", "a1", 9.0),
        row("1", "a2", None, stalled=True),
        row("2", "a1", 8.0),
        row("2", "a2", None),  # timed out
        row("3", "a1", 7.0),
        row("3", "a2", 11.0),
        row("3", "a2", None, stalled=True),  # one of two trials stalled: still marked
        row("4", "a2", None, collision=True, stalled=True),  # a collision outranks a stall
    ]
    s = build_study(rows)
    s_marks, t_marks = [NO + STALLED] * 2, [NO + TIMED_OUT] * 2
    assert table2_rows(s) == [
        ["1", NO, NO, *s_marks],
        ["2", NO, NO, *t_marks],
        ["3", NO, NO, *s_marks],
        ["4", "–", "–", YES, NO],
    ]
    a2 = s.summaries[1]
    assert dict(a2.outcomes) == {"finished": 1, "collided": 1, "stalled": 2, "timed_out": 1}
    assert (a2.trials, a2.finished, a2.mean_time) == (5, 1, 11.0)  # over finishers only
    # Wilcoxon pairs stay over the operators who finished both (only 3 here).
    assert s.tests[0].operators == ("3",)

    text = render_text(s)
    assert f"{NO}{STALLED}" in text
    assert f"{NO}{TIMED_OUT}" in text
    assert "S: stalled (no progress for 5 s while driving forward)" in " ".join(text.split())
    md = render_markdown(s)
    assert f"| 1 | {NO} | {NO} | {NO}{STALLED} | {NO}{STALLED} |" in md
    assert LEGEND in md
    assert "| (a2) Obstacle avoidance | 5 | 1 | 0 | 0 | 1 | 11.00 s |" in md  # reached goal: 1
    assert "| (a2) Obstacle avoidance | 5 | 1 | 1 | 2 | 1 |" in md  # by outcome

    data = json.loads(render_json(s))
    first = data["trials"][1]
    assert (first["outcome"], first["stall_s"], first["stall_t"]) == ("stalled", 1.5, 4.0)
    assert data["summary"]["table2"]["3"]["a2"]["stalled"] == 1
    assert data["summary"]["per_condition"]["a2"]["outcomes"]["timed_out"] == 1
    by_id = {r["run_id"]: r for r in csv.DictReader(io.StringIO(render_csv(s)))}
    assert (by_id["2-a2"]["outcome"], by_id["2-a2"]["stall_s"]) == ("timed_out", "")
    assert (by_id["1-a2"]["outcome"], by_id["1-a2"]["stall_t"]) == ("stalled", "4.0")


def test_unfinished_trial_is_null_in_json_and_empty_in_csv() -> None:
    s = build_study([row("1", "a1", None), row("1", "a2", 9.0)])
    assert json.loads(render_json(s))["trials"][0]["control_time"] is None
    first = next(csv.DictReader(io.StringIO(render_csv(s))))
    assert (first["control_time"], first["finished"]) == ("", "false")


def test_collect_logs_refuses_missing_paths_and_empty_dirs(tmp_path: Path) -> None:
    with pytest.raises(LogError, match=r"no \.mcap files"):
        collect_logs([tmp_path])
    with pytest.raises(LogError, match="no such file"):
        collect_logs([tmp_path / "nope.mcap"])
