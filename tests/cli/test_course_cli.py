"""`mrc course check`, and the passability guard of `mrc experiment`, `mrc controller` and
`mrc stability`, through the real app (no process is started)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from mrc_cli import commands  # noqa: F401  (registers the commands)
from mrc_cli.app import app

runner = CliRunner()
DOCS = Path(__file__).resolve().parents[2] / "docs" / "courses"
C060 = str(DOCS / "corridor-060.yaml")


class StudyReachedError(Exception):
    """Raised by a stand-in for what would start processes: the guard let the run through."""


def test_check_refuses_corridor_060_for_a2_a3_with_the_place() -> None:
    result = runner.invoke(app, ["course", "check", C060])
    assert result.exit_code == 1, result.output
    out = result.output
    assert "a2: refused, cannot move at s = 0.00 m (x = 0.000, y = 0.000)" in out
    assert "a3: refused, cannot move at s = 0.00 m" in out
    assert "27.45 N >= full-stick drive 16.00 N" in out
    assert "a1: passable" in out
    assert "a4: passable" in out
    assert "narrowest gap 0.600 m" in out


def test_check_passes_the_shipped_corridor() -> None:
    result = runner.invoke(app, ["course", "check", "corridor"])
    assert result.exit_code == 0, result.output
    assert result.output.count("passable") == 4


def test_check_asks_only_the_given_conditions() -> None:
    result = runner.invoke(app, ["course", "check", C060, "--condition", "a1", "--condition", "a4"])
    assert result.exit_code == 0, result.output
    assert "a2" not in result.output
    result = runner.invoke(app, ["course", "check", C060, "--condition", "a4,a3"])
    assert result.exit_code == 1
    assert "a3: refused" in result.output


def test_check_of_a_missing_or_bad_course_names_the_file(tmp_path: Path) -> None:
    result = runner.invoke(app, ["course", "check", str(tmp_path / "nope.yaml")])
    assert result.exit_code == 1
    assert "error:" in result.output
    assert "nope.yaml" in result.output
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nwalls: [[[0, 0]]]\n")
    result = runner.invoke(app, ["course", "check", str(bad)])
    assert result.exit_code == 1
    assert "error:" in result.output
    assert "bad.yaml" in result.output


def test_check_refuses_an_unknown_condition() -> None:
    result = runner.invoke(app, ["course", "check", "corridor", "--condition", "a5"])
    assert result.exit_code == 1
    assert "--condition" in result.output
    assert "a5" in result.output


def test_check_reads_the_config(tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[reference]\nbeta = 0.0\n")  # no brake: a2/a3 pass the 0.6 m corridor
    result = runner.invoke(app, ["course", "check", C060, "--config", str(cfg)])
    assert result.exit_code == 0, result.output


@pytest.fixture
def no_study(monkeypatch: pytest.MonkeyPatch) -> None:
    """`mrc experiment` stops where it would build the study (and start its processes)."""
    from services.experiment import driver

    def study(*args: Any, **kwargs: Any) -> None:
        raise StudyReachedError

    monkeypatch.setattr(driver, "Study", study)


def experiment(tmp_path: Path, *args: str) -> Any:
    out = tmp_path / "study"
    base = ["experiment", "--course", C060, "--operators", "1", "--out", str(out)]
    return runner.invoke(app, [*base, *args])


@pytest.mark.usefixtures("no_study")
def test_experiment_refuses_before_starting_anything(tmp_path: Path) -> None:
    result = experiment(tmp_path, "--conditions", "a1,a2,a3")
    assert result.exit_code == 1, result.output
    assert not isinstance(result.exception, StudyReachedError)
    assert "corridor-060.yaml" in result.output
    assert "a2, a3 cannot pass course" in result.output
    assert "s = 0.00 m" in result.output
    assert "--force" in result.output
    assert not (tmp_path / "study").exists()  # no study folder either


@pytest.mark.usefixtures("no_study")
def test_experiment_runs_what_passes_or_what_is_forced(tmp_path: Path) -> None:
    assert isinstance(experiment(tmp_path, "--conditions", "a1,a4").exception, StudyReachedError)
    forced = experiment(tmp_path, "--conditions", "a2", "--force")
    assert isinstance(forced.exception, StudyReachedError)


@pytest.fixture
def served(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """`mrc controller` records its service instead of joining the bus."""
    from mrc_cli.commands import services

    calls: list[Any] = []
    monkeypatch.setattr(services, "serve_node", lambda svc, *a: calls.append(svc))
    return calls


def test_controller_refuses_a_condition_that_cannot_pass(served: list[Any]) -> None:
    result = runner.invoke(app, ["controller", "--course", C060, "--condition", "a2"])
    assert result.exit_code == 1, result.output
    assert "corridor-060.yaml" in result.output
    assert "--force" in result.output
    assert "a2: refused, cannot move" in result.output
    assert not served


def test_controller_force_passes_the_guard(served: list[Any]) -> None:
    result = runner.invoke(app, ["controller", "--course", C060, "--condition", "a2", "--force"])
    assert result.exit_code == 0, result.output
    assert len(served) == 1
    assert served[0].s.condition == "a2"


def test_controller_checks_only_its_own_condition(served: list[Any]) -> None:
    ok = runner.invoke(app, ["controller", "--course", C060, "--condition", "a4"])
    assert ok.exit_code == 0, ok.output
    # With --await-runs the conditions come with the runs (their sender checks them).
    runs = runner.invoke(app, ["controller", "--course", C060, "--await-runs"])
    assert runs.exit_code == 0, runs.output
    assert len(served) == 2


def test_stability_prints_the_passability_of_its_course() -> None:
    result = runner.invoke(app, ["stability", "--course", C060])
    assert result.exit_code == 0, result.output
    assert "passability" in result.output
    assert "a2: refused, cannot move at s = 0.00 m" in result.output
    assert "narrowest gap 0.600 m" in result.output
