"""`mrc plot`: Fig. 7-9 panels of one trial (inputs, acceleration, orientation, path)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mrc_cli.app import app, handles_errors


@app.command()
@handles_errors
def plot(
    file: Annotated[Path, typer.Argument(help="a trial log (.mcap)")],
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="PNG to write (default: FILE.png)")
    ] = None,
) -> None:
    """Draw one trial like the paper's Fig. 7-9, collisions and tumbles marked on the path."""
    from services.analysis.figures import trial_figure
    from services.analysis.metrics import safety_occurrences
    from services.analysis.trial import load_trial

    trial = load_trial(file)
    target = out if out is not None else file.with_suffix(".png")
    trial_figure(trial, safety_occurrences(trial), trial.config, target)
    typer.echo(f"wrote {target}")
