"""`mrc stability` through the real app: text, JSON, and a bad config."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mrc_cli import commands  # noqa: F401  (registers the commands)
from mrc_cli.app import app

runner = CliRunner()


def test_json_defaults() -> None:
    result = runner.invoke(app, ["stability", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert len(data["coefficients"]) == 4
    assert data["coefficients"][0] == 1.0
    assert data["speed"] == pytest.approx(1.6)  # 2·stick_force/C_v
    assert data["half_width"] == 0.35
    assert len(data["roots"]) == 3
    assert all(len(z) == 2 for z in data["roots"])
    # On the default corridor's centreline no sensor sees the walls: neutral, not stable.
    assert data["in_range"] == [False, False]
    assert data["stable"] is False
    assert data["verdict"].startswith("neutral")
    assert data["eq14"] is False
    assert data["eq15"] == [True, True]
    assert data["min_c_phi"] > 0


def test_text_output_and_options(tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[reference]\nc_phi = 0.1\n")
    result = runner.invoke(
        app, ["stability", "--config", str(cfg), "--half-width", "0.2", "--speed", "2"]
    )
    assert result.exit_code == 0, result.output
    assert "Eq. (13)" in result.output
    assert "fails" in result.output  # C_φ = 0.1 is below what Eq. (15) needs at 2 m/s
    assert "D = 0.2 m" in result.output


def test_bad_config_is_a_clear_error(tmp_path: Path) -> None:
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("reference:\n  c_phi: -1\n")
    result = runner.invoke(app, ["stability", "--config", str(cfg)])
    assert result.exit_code == 1
    assert "error:" in result.output
    assert "bad.yaml" in result.output
    assert "reference.c_phi" in result.output


def test_bad_half_width() -> None:
    result = runner.invoke(app, ["stability", "--half-width", "0"])
    assert result.exit_code == 1
    assert "half_width" in result.output
