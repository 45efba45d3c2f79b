"""`mrc log info` and `mrc log recover`: look into a log, rebuild one whose writer was killed."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from mrc_cli.app import app, handles_errors

log_app = typer.Typer(
    name="log", help="Inspect and repair MCAP logs.", no_args_is_help=True, add_completion=False
)
app.add_typer(log_app, name="log")

FileArg = Annotated[Path, typer.Argument(help="an MCAP log file")]


@log_app.command("info")
@handles_errors
def info(
    file: FileArg,
    as_json_: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Header, channels (count, times, rate), run metadata, gaps, and how the file ended."""
    from services.recorder.info import format_info, info_json, log_info

    result = log_info(file)
    if as_json_:
        typer.echo(json.dumps(info_json(result), indent=2))
    else:
        typer.echo(format_info(result))


@log_app.command("recover")
@handles_errors
def recover_cmd(
    file: FileArg,
    out: Annotated[
        Path | None, typer.Option("-o", "--out", help="output (default FILE.recovered.mcap)")
    ] = None,
    force: Annotated[bool, typer.Option(help="overwrite OUT if it exists")] = False,
    as_json_: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Rebuild a log up to its last complete chunk into OUT; FILE is never modified."""
    from services.recorder.recover import as_json, recover

    result = recover(file, out, force)
    typer.echo(json.dumps(as_json(result), indent=2) if as_json_ else result.summary())
