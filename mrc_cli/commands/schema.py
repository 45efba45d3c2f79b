"""`mrc schema`: JSON Schema of every wire message, for other tools and languages."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from mrc_cli.app import app, handles_errors


@app.command()
@handles_errors
def schema(
    out: Annotated[
        Path | None, typer.Option("--out", help="write one <topic>.schema.json per topic here")
    ] = None,
) -> None:
    """Print (or write) the JSON Schema of each topic's message model."""
    from schemas.export import all_schemas

    schemas = all_schemas()
    if out is None:
        typer.echo(json.dumps(schemas, indent=2))
        return
    out.mkdir(parents=True, exist_ok=True)
    for name, s in schemas.items():
        (out / f"{name}.schema.json").write_text(json.dumps(s, indent=2) + "\n")
    typer.echo(f"wrote {len(schemas)} schemas to {out}")
