"""`mrc record`: the recorder service, every `mrc/**` message into MCAP files."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from mrc_cli.app import app, handles_errors, setup_logging
from mrc_cli.options import (
    ConnectOpt,
    PasswordOpt,
    RobotOpt,
    UserOpt,
    ZenohConfigOpt,
    bus_settings,
)
from services.recorder.defaults import DEFAULT_MAX_BYTES, DEFAULT_MAX_SECONDS

if TYPE_CHECKING:
    from services.recorder.routing import FileEvent


@app.command()
@handles_errors
def record(
    out: Annotated[Path, typer.Option("--out", help="directory of the log files")] = Path("logs"),
    max_bytes: Annotated[
        int, typer.Option(help="split the rolling file at this many bytes", min=1)
    ] = DEFAULT_MAX_BYTES,
    max_seconds: Annotated[
        float, typer.Option(help="split the rolling file after this many seconds", min=0.001)
    ] = DEFAULT_MAX_SECONDS,
    flush_interval: Annotated[
        float, typer.Option(help="s between flushes (bounds what a kill loses)", min=0.001)
    ] = 0.5,
    connect: ConnectOpt = None,
    robot: RobotOpt = "r1",
    user: UserOpt = None,
    password: PasswordOpt = None,
    zenoh_config: ZenohConfigOpt = None,
) -> None:
    """Record every message on mrc/** : one file per trial (run start to end), the rest in
    rolling files. SIGINT or SIGTERM closes every file cleanly."""
    from services.bus import open_bus
    from services.recorder.node import Recorder, RecorderSettings
    from services.runner import NodeSettings, run_node

    setup_logging()
    settings = RecorderSettings(
        out=out, max_bytes=max_bytes, max_seconds=max_seconds, flush_interval=flush_interval
    )

    def on_file(ev: FileEvent) -> None:
        typer.echo(f"{ev.kind} {ev.path} ({ev.detail})")

    def on_ready() -> None:
        typer.echo(f"recording {settings.key_expr} into {out}")

    node = NodeSettings(
        name="recorder", robot=robot, bus=bus_settings(connect, user, password, zenoh_config)
    )
    run_node(Recorder(settings, on_file, on_ready), node, open_bus)
