"""`mrc bench`: the cheapest benchmarks at tiny sizes, checked for shape and consistency
(never for timing); spreads checked against their closed form."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from mrc_cli import commands  # noqa: F401  (registers the commands)
from mrc_cli.app import app
from services.analysis.trial import WANTED
from services.bench.stats import number, spread
from tests.support.logs import PAPER_PATTERN, study

runner = CliRunner()
SPREAD_KEYS = {"median", "lo", "hi", "n"}


def bench_json(*args: str) -> dict[str, Any]:
    result = runner.invoke(app, ["bench", *args, "--json"])
    assert result.exit_code == 0, result.output
    data: dict[str, Any] = json.loads(result.stdout)
    machine = data["machine"]
    assert machine["cpus"] >= 1
    assert machine["model"]
    assert machine["python"].count(".") == 2
    assert len(machine["load"]) == 3
    return data


def assert_spread(s: dict[str, Any], n: int) -> None:
    assert set(s) == SPREAD_KEYS
    assert s["n"] == n
    assert s["lo"] <= s["median"] <= s["hi"]


def test_spread_is_median_min_max_without_nan() -> None:
    s = spread([3.0, float("nan"), 1.0, 2.0, 10.0])
    assert (s.median, s.lo, s.hi, s.n) == (2.5, 1.0, 10.0, 4)
    assert spread([]).n == 0
    assert math.isnan(spread([float("nan")]).median)
    assert number(123456.0) == "123,000"
    assert number(0.01234) == "0.0123"


def test_batch_json(tmp_path: Path) -> None:
    data = bench_json(
        "batch", "--robots", "1,2", "--goal", "0.3", "--repeats", "2", "--quick", "--no-check",
        "--out", str(tmp_path),
    )  # fmt: skip
    batch = data["results"]["batch"]
    assert list(data["results"]) == ["batch"]
    assert [s["robots"] for s in batch["sizes"]] == [1, 2]
    for size in batch["sizes"]:
        assert_spread(size["wall_seconds"], 2)
        assert_spread(size["robot_steps_per_s"], 2)
        # Each robot steps at least from t = 0 to its end: at least one step per robot.
        assert size["robot_steps"] >= size["robots"]
        lo, hi = size["wall_seconds"]["lo"], size["wall_seconds"]["hi"]
        assert size["robot_steps_per_s"]["hi"] == pytest.approx(size["robot_steps"] / lo)
        assert size["robot_steps_per_s"]["lo"] == pytest.approx(size["robot_steps"] / hi)
    # The one-robot batch is the first trial of the two-robot batch, so it takes fewer steps.
    assert batch["sizes"][0]["robot_steps"] < batch["sizes"][1]["robot_steps"]
    assert batch["agreement"] is None
    assert batch["study30_seconds"] is None


def test_report_json_counts_the_report_topics(tmp_path: Path) -> None:
    files = study(tmp_path, PAPER_PATTERN)
    data = bench_json("report", "--logs", str(tmp_path), "--repeats", "2")
    rep = data["results"]["report"]
    wanted = total = 0
    for f in files:
        with f.open("rb") as fh:
            for _, channel, _ in make_reader(fh).iter_messages():
                total += 1
                wanted += channel.topic.split("/")[2] in WANTED
    assert rep["files"] == len(files) == 9
    assert (rep["messages"], rep["all_messages"]) == (wanted, total)
    for name in ("report_msgs_per_s", "raw_msgs_per_s", "raw_all_msgs_per_s", "fraction"):
        assert_spread(rep[name], 2)


def test_unknown_benchmark_fails() -> None:
    result = runner.invoke(app, ["bench", "warp"])
    assert result.exit_code == 1
    assert "unknown benchmark 'warp'" in result.output


def test_startup_help() -> None:
    result = runner.invoke(app, ["bench", "startup", "--help"])
    assert result.exit_code == 0, result.output
    assert "startup" in result.output
    assert "--repeats" in result.output


def test_startup_ratios_are_per_repeat() -> None:
    from services.bench.startup import ROWS, TYPER, ZENOH, Sample, summarise

    # Two repeats: the baselines take 1 s then 2 s (typer) and 0.5 s then 1 s (zenoh); every
    # other row 3 s then 3 s: ratios 3 and 1.5 (help), 2 and 1 (services).
    samples = {name: [Sample(3.0, 0.3), Sample(3.0, 0.3)] for name in ROWS}
    samples[TYPER] = [Sample(1.0, 0.1), Sample(2.0, 0.1)]
    samples[ZENOH] = [Sample(0.5, 0.05), Sample(1.0, 0.05)]
    rows = {r.name: r for r in summarise(samples)}
    assert list(rows) == list(ROWS)
    assert rows[TYPER].wall_ratio is None
    assert rows[TYPER].baseline == ""
    help_ratio = rows["mrc --help"].wall_ratio
    assert help_ratio is not None
    assert (help_ratio.median, help_ratio.lo, help_ratio.hi) == (2.25, 1.5, 3.0)
    svc = rows["mrc controller"]
    assert svc.wall_ratio is not None
    assert svc.cpu_ratio is not None
    assert (svc.wall_ratio.lo, svc.wall_ratio.hi) == (1.0, 2.0)
    assert svc.cpu_ratio.median == pytest.approx(2.0)
    assert svc.baseline == "typer + zenoh"


@pytest.mark.slow
def test_startup_runs_every_row(tmp_path: Path) -> None:
    """`mrc bench startup --repeats 1`: every row measured, with finite positive figures."""
    from services.bench.startup import ROWS, TYPER, ZENOH

    data = bench_json("startup", "--repeats", "1", "--out", str(tmp_path))
    result = data["results"]["startup"]
    assert result["repeats"] == 1
    rows = {r["name"]: r for r in result["rows"]}
    assert list(rows) == list(ROWS)
    for name, row in rows.items():
        figures = ["wall_s", "cpu_s"]
        if name not in (TYPER, ZENOH):
            figures += ["wall_ratio", "cpu_ratio"]
        for figure in figures:
            assert_spread(row[figure], 1)
            assert row[figure]["median"] is not None, (name, figure)
            assert math.isfinite(row[figure]["median"]), (name, figure)
            assert row[figure]["median"] > 0, (name, figure)
    # The table too: a row per command.
    shown = runner.invoke(
        app, ["bench", "startup", "--repeats", "1", "--out", str(tmp_path)], env={"COLUMNS": "160"}
    )
    assert shown.exit_code == 0, shown.output
    for name in ROWS:
        assert f" {name} " in shown.output, name
