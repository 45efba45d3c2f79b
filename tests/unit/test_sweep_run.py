"""Running sweeps: the same rows in this process, in local workers and on Dask; resuming
runs only the missing rows; a killed worker's batch runs again; chosen trials' MCAP logs
read by the report with the sweep's own metrics."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.sweep.batch import Row
from services.sweep.executors import DaskExecutor, LocalPool, Serial
from services.sweep.plan import SweepPlan, make_plan
from services.sweep.run import LogChoice, SweepOptions, run_sweep
from services.sweep.spec import SweepSpec, parse_set
from services.sweep.table import read_table_rows
from tests.support.trials import GOAL_X, HALF_WIDTH, SHORT_COURSE, TIME_LIMIT


def goal_at(x: float) -> str:
    return f"goal: [[{x}, -{HALF_WIDTH}], [{x}, {HALF_WIDTH}]]"


# The short course cut down for speed: goal line 0.5 m ahead, 1.5 s to reach it (operator
# 10 makes it in both conditions, 5 in a3 only).
QUICK = SHORT_COURSE.replace(f"time_limit: {TIME_LIMIT}", "time_limit: 1.5").replace(
    goal_at(GOAL_X), goal_at(0.5)
)


def plan_of(course: Path, alphas: str) -> SweepPlan:
    spec = SweepSpec(
        axes=(parse_set(f"reference.alpha={alphas}"),),
        operators=("5", "10"),
        conditions=("a1", "a3"),
        courses=(str(course),),
    )
    return make_plan(spec, "--set")


@pytest.fixture(scope="module")
def course(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("course") / "quick.yaml"
    path.write_text(QUICK, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def reference(course: Path, tmp_path_factory: pytest.TempPathFactory) -> list[Row]:
    """The sweep's rows run in this process (two batches of four robots)."""
    out = run_sweep(plan_of(course, "2,6"), tmp_path_factory.mktemp("ref") / "t.parquet", Serial())
    assert (out.ran, out.batches) == (8, 2)
    return out.rows


def test_rows_are_a_trial_each_in_key_order(reference: list[Row]) -> None:
    keys = [(r["reference.alpha"], r["operator"], r["condition"]) for r in reference]
    assert keys == [(a, o, c) for a in (2.0, 6.0) for o in ("5", "10") for c in ("a1", "a3")]
    assert {r["status"] for r in reference} == {"run"}
    for r in reference:
        assert r["outcome"] in ("finished", "collided", "stalled", "timed_out")
        assert r["finished"] == (r["control_time"] is not None)
        assert r["peak_accel_ratio"] > 0.0
    assert sum(r["finished"] for r in reference) == 2 * 3


def test_local_workers_give_the_same_table(
    course: Path, tmp_path: Path, reference: list[Row]
) -> None:
    table = tmp_path / "t.csv"
    out = run_sweep(plan_of(course, "2,6"), table, LocalPool(workers=2))
    assert out.rows == reference
    _, back = read_table_rows(table)  # the CSV reads back as the rows it was written from
    assert back == reference


def test_resume_runs_only_the_missing_rows(
    course: Path, tmp_path: Path, reference: list[Row]
) -> None:
    table = tmp_path / "t.parquet"
    first = run_sweep(plan_of(course, "2"), table, Serial())
    assert (first.ran, first.kept) == (4, 0)
    again = run_sweep(plan_of(course, "2,6"), table, Serial())
    assert (again.ran, again.kept, again.batches) == (4, 4, 1)
    assert again.rows == reference
    done = run_sweep(plan_of(course, "2,6"), table, Serial())
    assert (done.ran, done.kept, done.batches) == (0, 8, 0)
    _, back = read_table_rows(table)
    assert back == reference


def test_a_killed_worker_loses_only_its_batch(
    course: Path, tmp_path: Path, reference: list[Row]
) -> None:
    marker = tmp_path / "died"
    opts = SweepOptions(die_once=str(marker))
    out = run_sweep(plan_of(course, "2,6"), tmp_path / "t.parquet", LocalPool(workers=2), opts)
    assert marker.exists()  # a worker did exit on its batch
    assert out.restarts >= 1
    assert out.rows == reference


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_table(
    course: Path, tmp_path: Path, reference: list[Row]
) -> None:
    marker = tmp_path / "died"  # and a worker that dies: its task is rescheduled
    opts = SweepOptions(die_once=str(marker))
    out = run_sweep(plan_of(course, "2,6"), tmp_path / "t.parquet", DaskExecutor("local:2"), opts)
    assert marker.exists()
    assert out.restarts == 1  # the dead worker's batch, counted by the scheduler
    assert out.rows == reference


def test_logs_of_chosen_trials_read_by_the_report(
    course: Path, tmp_path: Path, reference: list[Row]
) -> None:
    from services.analysis.metrics import trial_metrics
    from services.analysis.trial import load_trial

    plan = plan_of(course, "2")
    logs = LogChoice(tmp_path / "logs", "*-op10-a3")
    out = run_sweep(plan, tmp_path / "t.parquet", Serial(), SweepOptions(logs=logs))
    [path] = out.logs
    assert Path(path).name == "p000-quick-s1-op10-a3.mcap"
    trial = load_trial(path)
    assert (trial.info.operator, trial.info.condition) == ("10", "a3")
    m = trial_metrics(trial)
    [row] = [r for r in reference if r["run_id"] == "p000-quick-s1-op10-a3"]
    assert (m.collision, m.tumble, m.finished) == (row["collision"], row["tumble"], row["finished"])
    assert m.peak_accel_ratio == pytest.approx(row["peak_accel_ratio"])
    assert m.min_clearance == pytest.approx(row["min_clearance"])
    if row["finished"]:
        assert m.control_time == pytest.approx(row["control_time"], abs=1e-9)
    assert m.outcome == row["outcome"]
    assert m.stick_reversals == row["stick_reversals"]
    for side in ("left", "right"):
        got = row[f"wheel_clearance_{side}"]
        assert got == pytest.approx(getattr(m, f"wheel_clearance_{side}"), abs=1e-9), side


# A 0.6 m corridor, straight: the paper's brake holds a2 at the start line (issue 15) while
# the operator drives forward; 7 s is more than the stall rule's 5 s window.
NARROW = """
name: narrow-quick
time_limit: 7.0
start: {x: 0.0, y: 0.0, phi: 0.0}
goal: [[2.5, -0.3], [2.5, 0.3]]
walls:
  - [[-0.5, 0.3], [3.0, 0.3]]
  - [[-0.5, -0.3], [3.0, -0.3]]
  - [[-0.5, -0.3], [-0.5, 0.3]]
centreline: [[0.0, 0.0], [3.0, 0.0]]
"""


def test_a_stalled_trial_is_stalled_in_the_table_and_in_its_log(tmp_path: Path) -> None:
    """The sweep's stall rule reads the sticks as the log records them: held forward against
    the brake, stalled; at rest, only timed out (nobody drove). Outcome and stick reversals
    are the report's on the same trial's MCAP."""
    from services.analysis.metrics import trial_metrics
    from services.analysis.trial import load_trial

    course = tmp_path / "narrow.yaml"
    course.write_text(NARROW, encoding="utf-8")
    forward, rest = tmp_path / "forward.csv", tmp_path / "rest.csv"
    forward.write_text("t,left,right\n0,1,1\n10,1,1\n", encoding="utf-8")
    rest.write_text("t,left,right\n0,0,0\n10,0,0\n", encoding="utf-8")
    spec = SweepSpec(
        axes=(parse_set("reference.alpha=4"),), conditions=("a2",), courses=(str(course),),
        operators=(f"script:{forward}", f"script:{rest}"),
    )  # fmt: skip
    plan = make_plan(spec, "--set", force=True)  # the passability check refuses a2 here
    assert {t.status for t in plan.trials} == {"forced"}
    logs = LogChoice(tmp_path / "logs", "*")
    out = run_sweep(plan, tmp_path / "t.parquet", Serial(), SweepOptions(logs=logs))
    outcome = {r["operator"]: r["outcome"] for r in out.rows}
    assert outcome == {f"script:{forward}": "stalled", f"script:{rest}": "timed_out"}
    assert not any(r["finished"] or r["collision"] for r in out.rows)
    logged = {}
    for path in out.logs:
        trial = load_trial(path)
        logged[trial.info.run_id] = trial_metrics(trial)
    for row in out.rows:
        m = logged[row["run_id"]]
        assert m.outcome == row["outcome"]
        assert m.stick_reversals == row["stick_reversals"]


@pytest.mark.slow
def test_joining_workers_that_trim_malloc_warns(caplog: pytest.LogCaptureFixture) -> None:
    """A cluster started with Dask's defaults (MALLOC_TRIM_THRESHOLD_ set) is named when a
    sweep joins it by address; the one `--dask local:N` starts has not got it."""
    import os

    from distributed import Client, LocalCluster

    from services.sweep.executors import TRIM, local_cluster, warn_trim

    had = TRIM in os.environ
    try:
        with (
            LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as cluster,
            Client(cluster.scheduler_address) as client,
            caplog.at_level("WARNING", logger="services.sweep.executors"),
        ):
            slow = warn_trim(client, cluster.scheduler_address)
        assert len(slow) == 1
        assert TRIM in caplog.text
        assert "pre-spawn-environ" in caplog.text
    finally:
        if not had:  # Dask's nanny sets it in this process's environment too
            os.environ.pop(TRIM, None)
    with local_cluster(1) as cluster, Client(cluster) as client:
        assert warn_trim(client, "local:1") == []
