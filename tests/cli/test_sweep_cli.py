"""`mrc sweep` through the real app: a small sweep from a file into a CSV, resumed, its
report (counts and PNGs), and bad specs refused before anything runs, naming the field."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from mrc_cli import commands  # noqa: F401  (registers the commands)
from mrc_cli.app import app
from services.sweep.table import read_table_rows
from tests.support.trials import GOAL_X, HALF_WIDTH, SHORT_COURSE, TIME_LIMIT

runner = CliRunner(env={"COLUMNS": "200"})  # rich wraps at the terminal width


def goal_at(x: float) -> str:
    return f"goal: [[{x}, -{HALF_WIDTH}], [{x}, {HALF_WIDTH}]]"


# The short course cut down for speed: goal line 0.5 m ahead, 1.5 s to reach it.
QUICK = SHORT_COURSE.replace(f"time_limit: {TIME_LIMIT}", "time_limit: 1.5").replace(
    goal_at(GOAL_X), goal_at(0.5)
)


@pytest.fixture
def course(tmp_path: Path) -> Path:
    path = tmp_path / "quick.yaml"
    path.write_text(QUICK, encoding="utf-8")
    return path


def test_sweep_file_run_resume_and_report(course: Path, tmp_path: Path) -> None:
    sweep = tmp_path / "s.toml"
    sweep.write_text(
        f'operators = "10"\nconditions = "a1,a3"\ncourses = ["{course}"]\nout = "t.csv"\n'
        '[set]\n"reference.alpha" = [2, 6]\n"reference.n" = [4]\n'
    )
    first = runner.invoke(app, ["sweep", "run", str(sweep), "--operators", "10", "--workers", "1"])
    assert first.exit_code == 0, first.output
    table = tmp_path / "t.csv"
    names, rows = read_table_rows(table)
    assert names[:2] == ["reference.alpha", "reference.n"]
    assert len(rows) == 2 * 10 * 2  # points × operators × conditions
    # Resume: the same sweep into the same table runs nothing.
    again = runner.invoke(app, ["sweep", "run", str(sweep), "--operators", "10", "--workers", "1"])
    assert again.exit_code == 0, again.output
    assert "ran 0 trials in 0 batches (40 already in the table" in again.output
    # A grown sweep (one more alpha, from --set over the file's) runs only its new point.
    more = runner.invoke(
        app, ["sweep", "run", str(sweep), "--set", "reference.alpha=2,6,8", "--workers", "1"]
    )
    assert more.exit_code == 0, more.output
    assert "ran 20 trials in 1 batches (40 already in the table" in more.output
    assert len(read_table_rows(table)[1]) == 60

    plots = tmp_path / "plots"
    rep = runner.invoke(app, ["sweep", "report", str(table), "--plots", str(plots)])
    assert rep.exit_code == 0, rep.output
    assert "by reference.alpha" in rep.output
    assert "of 10" in rep.output  # collided/tumbled of the ten trials of a value and condition
    pngs = sorted(p.name for p in plots.glob("*.png"))
    assert pngs == ["t-collision.png", "t-time.png", "t-tumble.png"]
    assert all((plots / p).stat().st_size > 5000 for p in pngs)


def test_one_parameter_report_draws_rate_lines(course: Path, tmp_path: Path) -> None:
    table = tmp_path / "one.parquet"
    args = ["sweep", "--set", "reference.beta=5,10", "--operators", "10", "--conditions", "a3",
            "--course", str(course), "--out", str(table), "--workers", "1"]  # fmt: skip
    assert (r := runner.invoke(app, args)).exit_code == 0, r.output
    rep = runner.invoke(app, ["sweep", "report", str(table)])
    assert rep.exit_code == 0, rep.output
    assert sorted(p.name for p in tmp_path.glob("*.png")) == ["one-rates.png", "one-time.png"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "reference.alhpa=1,2"], "field 'reference.alhpa': no such field"),
        (["--set", "reference.alpha=fast"], "field 'reference.alpha': Input should be a valid"),
        (["--set", "object.delta_deg=95"], "field 'object.delta_deg'"),
        (["--operators", "11"], "--operators: field '11'"),
        (["--out", "t.xlsx"], "the table is a .parquet or a .csv file"),
        (["--dask", "nowhere"], "--dask nowhere"),
    ],
)
def test_bad_specs_exit_1_naming_the_field(tmp_path: Path, args: list[str], message: str) -> None:
    table = tmp_path / "t.parquet"
    result = runner.invoke(app, ["sweep", "--out", str(table), *args])
    assert result.exit_code == 1, result.output
    assert message in result.output
    assert not table.exists()


def test_bad_sweep_file_names_the_file_and_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("set:\n  reference.betta: [1, 2]\n")
    result = runner.invoke(app, ["sweep", "run", str(bad)])
    assert result.exit_code == 1
    assert "bad.yaml: field 'reference.betta': no such field" in result.output


def test_dry_run_reports_refused_points(tmp_path: Path) -> None:
    args = ["sweep", "--set", "reference.c_phi=0.3,3", "--operators", "2", "--dry-run",
            "--out", str(tmp_path / "t.parquet")]  # fmt: skip
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "16 trials; 8 refused" in result.output
    assert "Eq. (15) fails" in result.output
    assert not (tmp_path / "t.parquet").exists()
