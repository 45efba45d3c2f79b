"""The CLI surface: help, schema export, and errors that name the thing at fault."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mrc_cli import commands  # noqa: F401  (registers the commands)
from mrc_cli.app import app
from schemas.topics import TOPICS

runner = CliRunner()


def test_help_lists_commands() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    for cmd in ("router", "pub", "echo", "schema"):
        assert cmd in result.output


def test_schema_export(tmp_path: Path) -> None:
    result = runner.invoke(app, ["schema", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == sorted(f"{n}.schema.json" for n in TOPICS)
    stick = json.loads((tmp_path / "stick.schema.json").read_text())
    assert stick["additionalProperties"] is False


def test_schema_stdout() -> None:
    result = runner.invoke(app, ["schema"])
    assert result.exit_code == 0
    assert set(json.loads(result.output)) == set(TOPICS)


@pytest.mark.parametrize(
    ("payload", "needle"),
    [('{"left": 2, "right": 0}', "field 'left'"), ("[]", "JSON object"), ("{", "not JSON")],
)
def test_pub_refuses_bad_message_before_connecting(payload: str, needle: str) -> None:
    result = runner.invoke(app, ["pub", "stick", payload, "-e", "tcp/127.0.0.1:1"])
    assert result.exit_code == 1
    assert needle in result.output
    assert "error:" in result.output


def test_unknown_topic() -> None:
    result = runner.invoke(app, ["pub", "nonsense", "{}"])
    assert result.exit_code == 1
    assert "unknown topic 'nonsense'" in result.output
