"""`mrc report`: Table 2, per-condition summaries and tests from trial logs; Fig. 10."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from mrc_cli.app import app, handles_errors


class Kind(StrEnum):
    """Whose trials the report takes."""

    all = "all"
    people = "people"
    synthetic = "synthetic"


class ReportFormat(StrEnum):
    """Output formats of the report."""

    text = "text"
    md = "md"
    csv = "csv"
    json = "json"


@app.command()
@handles_errors
def report(
    paths: Annotated[list[Path], typer.Argument(help="trial logs (.mcap) or directories of them")],
    fmt: Annotated[
        ReportFormat, typer.Option("--format", "-f", help="text, md, csv (per trial) or json")
    ] = ReportFormat.text,
    fig10: Annotated[
        Path | None, typer.Option("--fig10", help="also write Fig. 10 (control time) here, PNG")
    ] = None,
    skip_bad: Annotated[
        bool, typer.Option("--skip-bad", help="report unreadable logs instead of failing")
    ] = False,
    kind: Annotated[
        Kind,
        typer.Option(
            "--kind", help="all trials, people's (participant:ID) or synthetic operators'"
        ),
    ] = Kind.all,
    practice: Annotated[
        bool,
        typer.Option("--practice/--no-practice", help="take people's practice trials too"),
    ] = False,
) -> None:
    """Summarise trial logs: collision / tumble per operator and condition, control times.
    Several folders (a study of people and one of synthetic operators, say) make one table."""
    from services.analysis.table import collect_logs, load_study, render

    study = load_study(collect_logs(paths), skip_bad=skip_bad, kind=kind.value, practice=practice)
    for file, reason in study.bad:
        typer.echo(f"skipped {file}: {reason}", err=True)
    for row in study.rows:
        if row.undecodable:
            typer.echo(f"warning: {row.file}: {row.undecodable} undecodable messages", err=True)
    typer.echo(render(study, fmt.value), nl=False)
    if fig10 is not None:
        from services.analysis.figures import fig10 as draw_fig10

        draw_fig10(study, fig10)
        typer.echo(f"wrote {fig10}", err=True)
