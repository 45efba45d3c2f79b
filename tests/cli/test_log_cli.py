"""`mrc log info` and `mrc log recover` through the CLI: output, JSON, errors naming the file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mrc_cli import commands  # noqa: F401  (registers the commands)
from mrc_cli.app import app
from schemas import messages as m
from schemas.codec import encode
from services.recorder.routing import Routing, RoutingOptions

runner = CliRunner()


def make_log(tmp_path: Path, close: bool = True) -> Path:
    r = Routing(RoutingOptions(out=tmp_path / "logs"))
    start = m.RunEvent(
        seq=0, t=0.0, run_id="cli", operator="2", condition="a4", course="corridor", seed=5,
        kind="start",
    )  # fmt: skip
    r.handle(1, "mrc/r1/run", encode(start))
    for s in range(50):
        r.handle(2 + s, "mrc/r1/stick", encode(m.StickInput(seq=s, t=0.0, left=0, right=0)))
    if close:
        r.close_all()
    else:
        r.tick(force_flush=True)
    return tmp_path / "logs" / "cli.mcap"


def test_info_text_and_json(tmp_path: Path) -> None:
    path = make_log(tmp_path)
    result = runner.invoke(app, ["log", "info", str(path)])
    assert result.exit_code == 0, result.output
    assert "ended:     clean" in result.output
    assert "mrc/r1/stick" in result.output
    assert "condition=a4" in result.output
    result = runner.invoke(app, ["log", "info", str(path), "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["clean"] is True
    assert {c["topic"]: c["count"] for c in data["channels"]} == {
        "mrc/r1/run": 1,
        "mrc/r1/stick": 50,
    }
    assert data["run"]["run_id"] == "cli"


@pytest.mark.parametrize("content", [b"", b"hello", b"\x89MCAP0\r\n\x01\x02"])
def test_bad_file_exit_1_naming_it(tmp_path: Path, content: bytes) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    for cmd in (["log", "info"], ["log", "recover"]):
        result = runner.invoke(app, [*cmd, str(bad)])
        assert result.exit_code == 1
        assert f"error: {bad}: " in result.output


def test_recover_writes_default_out_and_reports(tmp_path: Path) -> None:
    path = make_log(tmp_path, close=False)
    before = path.read_bytes()
    result = runner.invoke(app, ["log", "recover", str(path)])
    assert result.exit_code == 0, result.output
    out = path.with_name("cli.recovered.mcap")
    assert f"wrote {out}" in result.output
    assert "kept 51 messages" in result.output
    assert "lost" in result.output
    assert path.read_bytes() == before
    info = runner.invoke(app, ["log", "info", str(out), "--json"])
    assert json.loads(info.output)["messages"] == 51
    again = runner.invoke(app, ["log", "recover", str(path)])
    assert again.exit_code == 1
    assert "exists already" in again.output
    forced = runner.invoke(app, ["log", "recover", str(path), "--force", "--json"])
    assert forced.exit_code == 0
    assert json.loads(forced.output)["messages"] == 51


def test_recover_to_named_output(tmp_path: Path) -> None:
    path = make_log(tmp_path)
    result = runner.invoke(app, ["log", "recover", str(path), "-o", str(tmp_path / "x.mcap")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "x.mcap").exists()
    assert "lost nothing" in result.output
