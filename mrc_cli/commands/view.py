"""`mrc view`: the live system to the Foxglove app (or Lichtblick) over its WebSocket."""

from __future__ import annotations

from typing import Annotated

import typer

from mrc_cli.app import app, handles_errors, setup_logging
from mrc_cli.options import ConnectOpt, PasswordOpt, UserOpt, VerboseOpt
from mrc_cli.serve import serve_node


@app.command()
@handles_errors
def view(
    host: Annotated[
        str, typer.Option("--host", envvar="MRC_VIEW_HOST", help="address the server listens on")
    ] = "127.0.0.1",
    port: Annotated[
        int,
        typer.Option(
            "--port", envvar="MRC_VIEW_PORT", min=0, max=65535, help="port (0: any free one)"
        ),
    ] = 8765,
    robot: Annotated[
        list[str] | None,
        typer.Option(
            "--robot",
            envvar="MRC_ROBOT",
            help="robot to show (repeatable; default: every robot seen)",
        ),
    ] = None,
    course: Annotated[
        str | None,
        typer.Option(
            "--course",
            envvar="MRC_COURSE",
            help="course name or file drawn until a run's start event brings its own",
        ),
    ] = None,
    connect: ConnectOpt = None,
    user: UserOpt = None,
    password: PasswordOpt = None,
    verbose: VerboseOpt = False,
) -> None:
    """Serve the live system to Foxglove (Open connection → Foxglove WebSocket →
    ws://HOST:PORT): every robot topic on the channels a recording has, plus /foxglove/scene
    and /foxglove/tf, so that a layout made on a recording works live."""
    from schemas.course import load_course
    from schemas.topics import DEFAULT_ROBOT, topic
    from services.view.node import ViewService, ViewSettings

    setup_logging(verbose)
    robots: list[str] = []
    for r in robot or []:
        robots.extend(p for p in r.replace(",", " ").split() if p)
    robots = list(dict.fromkeys(robots))
    for r in robots:
        topic("truth").key(r)  # refuse a robot id that is not a key chunk, before joining
    drawn = load_course(course) if course else None

    def on_ready(url: str) -> None:
        typer.echo(f"serving {url} (Foxglove: Open connection → Foxglove WebSocket)")

    svc = ViewService(
        ViewSettings(host=host, port=port, robots=tuple(robots)), drawn, on_ready=on_ready
    )
    serve_node(svc, robots[0] if robots else DEFAULT_ROBOT, connect, user, password, tuple(robots))
