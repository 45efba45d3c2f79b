"""`mrc secrets`: a password for every user of the secure router's ACL."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mrc_cli.app import app, handles_errors


@app.command()
@handles_errors
def secrets(
    config: Annotated[
        Path, typer.Option("--config", "-c", help="router config whose ACL names the users")
    ] = Path("deploy/router-secure.json5"),
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="secrets folder (default: secrets/ beside the config)"),
    ] = None,
    rotate: Annotated[
        bool, typer.Option("--rotate", help="new passwords for every user, not only new users")
    ] = False,
) -> None:
    """Write passwords.txt (the router's dictionary) and credentials.env (for `mrc up
    --secure`), both readable only by you; restart the router after a change."""
    from services.launch.secrets import make_secrets

    folder = out if out is not None else config.parent / "secrets"
    made = make_secrets(config, folder, rotate=rotate)
    kept = [u for u in made.users if u not in made.created]
    typer.echo(f"wrote {made.passwords} and {made.env}")
    if made.created:
        typer.echo(f"new passwords: {', '.join(made.created)}")
    if kept:
        typer.echo(f"kept: {', '.join(kept)}")
