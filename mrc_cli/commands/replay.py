"""`mrc replay`: publish a recorded log on the bus again."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mrc_cli.app import app, handles_errors, setup_logging
from mrc_cli.options import ConnectOpt, PasswordOpt, UserOpt, ZenohConfigOpt, bus_settings


@app.command()
@handles_errors
def replay(
    file: Annotated[Path, typer.Argument(help="an MCAP log file")],
    rate: Annotated[
        float, typer.Option(help="speed: log-time spacing divided by this (0 = flat out)", min=0)
    ] = 1.0,
    topics: Annotated[
        list[str] | None,
        typer.Option("--topics", help="only these topic names (repeatable or comma-separated)"),
    ] = None,
    robot: Annotated[
        str | None, typer.Option("--robot", help="publish under this robot id instead")
    ] = None,
    connect: ConnectOpt = None,
    user: UserOpt = None,
    password: PasswordOpt = None,
    zenoh_config: ZenohConfigOpt = None,
) -> None:
    """Republish a log's messages with their original spacing (divided by --rate)."""
    from services.bus import open_bus
    from services.replay import replay as replay_log
    from services.replay import topic_filter
    from services.runner import StopFlag

    setup_logging()
    wanted = topic_filter(topics)
    if robot is not None:
        from schemas.topics import topic

        topic("stick").key(robot)  # refuse a robot id that is not a key chunk, before joining
    stop = StopFlag()
    stop.install()
    bus = open_bus(bus_settings(connect, user, password, zenoh_config))
    try:
        summary = replay_log(file, bus, rate, wanted, robot, stop=lambda: bool(stop))
    finally:
        bus.close()
    typer.echo(summary.text())
