"""`mrc report`: every format from synthetic logs, Fig. 10, and bad files named with exit 1."""

from __future__ import annotations

import csv
import io
import json
import subprocess
from pathlib import Path

import pytest
from matplotlib.image import imread
from typer.testing import CliRunner

from mrc_cli import commands  # noqa: F401  (registers the commands)
from mrc_cli.app import app
from services.analysis.metrics import PROGRESS_DT
from tests.support.logs import GOAL_X, PAPER_PATTERN, SyntheticTrial, study, truncate, write_trial
from tests.support.procs import MRC

runner = CliRunner()
PNG = b"\x89PNG\r\n\x1a\n"


def assert_png(path: Path) -> None:
    assert path.read_bytes().startswith(PNG)
    height, width, _ = imread(path).shape  # decodes the whole image
    assert width > 400
    assert height > 300


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("logs")
    study(tmp, PAPER_PATTERN)
    return tmp


def test_json_and_fig10(logs: Path, tmp_path: Path) -> None:
    fig = tmp_path / "fig10.png"
    result = runner.invoke(app, ["report", str(logs), "--format", "json", "--fig10", str(fig)])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    got = {(t["operator"], t["condition"]): t for t in data["trials"]}
    assert len(got) == 9
    for op, conds in PAPER_PATTERN.items():
        for cond, (speed, collision, tumble) in conds.items():
            t = got[(op, cond)]
            assert (t["collision"], t["tumble"], t["slip"]) == (collision, tumble, False)
            assert t["control_time"] == pytest.approx(GOAL_X / speed, abs=1e-9)
            assert Path(t["file"]).parent == logs
    assert data["summary"]["per_condition"]["a3"]["tumbles"] == 0
    assert_png(fig)


def test_csv_one_row_per_trial(logs: Path) -> None:
    files = sorted(str(p) for p in logs.glob("*.mcap"))
    result = runner.invoke(app, ["report", *files[:4], "-f", "csv"])
    assert result.exit_code == 0, result.output
    rows = list(csv.DictReader(io.StringIO(result.stdout)))
    assert [r["file"] for r in rows] == files[:4]
    assert {r["finished"] for r in rows} == {"true"}


def test_text_and_md(logs: Path) -> None:
    text = runner.invoke(app, ["report", str(logs)])
    assert text.exit_code == 0, text.output
    assert "Table 2" in text.stdout
    assert "(a3) Obstacle and tumble avoidance" in text.stdout
    md = runner.invoke(app, ["report", str(logs), "-f", "md"])
    assert md.exit_code == 0
    assert "| 3 | × | × | ○ | × | ○ | ○ |" in md.stdout


def test_a_stalled_trial_is_marked_s_and_stalled_in_json(tmp_path: Path) -> None:
    # Operator 7's a2 trial is held 1 m from the start against forward sticks to the end.
    done = SyntheticTrial("7", "a1", duration=GOAL_X + 0.5)
    held = SyntheticTrial("7", "a2", stop_x=1.0, duration=12.0)
    for s in (done, held):
        write_trial(tmp_path / f"{s.run_id}.mcap", s)
    text = runner.invoke(app, ["report", str(tmp_path)])
    assert text.exit_code == 0, text.output
    (line,) = [ln for ln in text.stdout.splitlines() if ln.startswith("│") and " 7 │" in ln]
    assert [c.strip() for c in line.split("│")[1:-1]] == ["7", "○", "○", "○S", "○S"]
    assert "S: stalled" in text.stdout
    fig = tmp_path / "fig10.png"
    js = runner.invoke(app, ["report", str(tmp_path), "-f", "json", "--fig10", str(fig)])
    assert js.exit_code == 0, js.output
    got = {t["condition"]: t for t in json.loads(js.stdout)["trials"]}
    assert (got["a1"]["outcome"], got["a1"]["stall_t"]) == ("finished", None)
    assert got["a2"]["outcome"] == "stalled"
    assert got["a2"]["stall_t"] == pytest.approx(1.0, abs=PROGRESS_DT)
    assert got["a2"]["stall_s"] == pytest.approx(1.0, abs=0.05)
    assert_png(fig)


def test_bad_file_fails_naming_it_unless_skipped(logs: Path, tmp_path: Path) -> None:
    bad = truncate(next(logs.glob("*.mcap")), tmp_path / "killed.mcap")
    good = sorted(logs.glob("*.mcap"))[1]
    result = runner.invoke(app, ["report", str(good), str(bad)])
    assert result.exit_code == 1
    assert f"error: {bad}: truncated" in result.stderr
    skipped = runner.invoke(app, ["report", str(good), str(bad), "-f", "json", "--skip-bad"])
    assert skipped.exit_code == 0, skipped.output
    data = json.loads(skipped.stdout)
    assert len(data["trials"]) == 1
    assert data["summary"]["bad"][0]["file"] == str(bad)
    assert f"skipped {bad}" in skipped.stderr


def test_real_process_exit_code(tmp_path: Path) -> None:
    bad = tmp_path / "junk.mcap"
    bad.write_bytes(b"not an mcap file at all")
    cmd = [MRC, "report", str(bad)]
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert f"error: {bad}: not an MCAP file" in proc.stderr
