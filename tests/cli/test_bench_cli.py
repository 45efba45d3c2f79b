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
