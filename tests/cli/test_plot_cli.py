"""`mrc plot`: Fig. 7-9 panels of one trial written as a PNG; bad file named, exit 1."""

from __future__ import annotations

from pathlib import Path

from matplotlib.image import imread
from typer.testing import CliRunner

from mrc_cli import commands  # noqa: F401  (registers the commands)
from mrc_cli.app import app
from tests.support.logs import SyntheticTrial, write_trial

runner = CliRunner()
PNG = b"\x89PNG\r\n\x1a\n"


def assert_png(path: Path) -> None:
    assert path.read_bytes().startswith(PNG)
    height, width, _ = imread(path).shape  # decodes the whole image
    assert width > 400
    assert height > 300


def test_plot_writes_png_beside_the_log_or_where_told(tmp_path: Path) -> None:
    s = SyntheticTrial("1", "a1", duration=6.0, collisions=((1.0, 1.1),), topple_at=2.0)
    log = write_trial(tmp_path / "trial.mcap", s)
    result = runner.invoke(app, ["plot", str(log)])
    assert result.exit_code == 0, result.output
    assert_png(tmp_path / "trial.png")
    out = tmp_path / "elsewhere.png"
    result = runner.invoke(app, ["plot", str(log), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert_png(out)
    assert str(out) in result.stdout


def test_plot_bad_file(tmp_path: Path) -> None:
    bad = tmp_path / "empty.mcap"
    bad.write_bytes(b"")
    result = runner.invoke(app, ["plot", str(bad)])
    assert result.exit_code == 1
    assert f"error: {bad}: not an MCAP file" in result.stderr
