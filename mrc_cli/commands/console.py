"""`mrc console`: the operator console, a web page that drives one robot and shows it live."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from mrc_cli.app import app, handles_errors, setup_logging
from mrc_cli.options import (
    ConfigOpt,
    ConnectOpt,
    PasswordOpt,
    RtPriorityOpt,
    UserOpt,
    VerboseOpt,
)
from schemas.errors import ConfigError

HostOpt = Annotated[
    str,
    typer.Option(
        "--host",
        envvar="MRC_CONSOLE_HOST",
        help="address to listen on (beyond loopback the URL needs the printed token)",
    ),
]
PortOpt = Annotated[int, typer.Option("--port", envvar="MRC_CONSOLE_PORT", help="TCP port")]
TokenOpt = Annotated[
    str | None,
    typer.Option("--token", envvar="MRC_CONSOLE_TOKEN", help="the URL's token (default: made up)"),
]
HideOpt = Annotated[
    bool,
    typer.Option(
        "--hide-condition/--show-condition",
        envvar="MRC_CONSOLE_HIDE_CONDITION",
        help="keep the condition (a1-a4) from the participant",
    ),
]


def serve_console(
    *,
    robot: str,
    host: str,
    port: int,
    token: str | None,
    course: str,
    hide_condition: bool,
    config: Path | None,
    connect: list[str] | None,
    user: str | None,
    password: str | None,
    rt_priority: int = 0,
) -> None:
    """Run the console for `robot` as that robot's stick reader until SIGINT/SIGTERM."""
    from mrc_cli.serve import serve_node
    from schemas.config import load_config
    from services.console.node import ConsoleService, ConsoleSettings

    if not 0 <= port <= 65535:
        raise ConfigError("console", "--port", f"must be 0-65535, got {port}")
    svc = ConsoleService(
        ConsoleSettings(
            robot=robot,
            host=host,
            port=port,
            token=token,
            course=course,
            hide_condition=hide_condition,
        ),
        load_config(config),
    )
    serve_node(svc, robot, connect, user, password, (robot,), rt_priority)


def console_from_env(
    robot: str,
    course: str,
    config: Path | None,
    connect: list[str] | None,
    user: str | None,
    password: str | None,
    rt_priority: int,
) -> None:
    """`mrc stick --source console[:PORT]`: the console with its address from the
    environment (MRC_CONSOLE_HOST, MRC_CONSOLE_PORT, MRC_CONSOLE_TOKEN), as compose sets it."""
    from services.console.node import DEFAULT_PORT

    port_text = os.environ.get("MRC_CONSOLE_PORT", str(DEFAULT_PORT))
    try:
        port = int(port_text)
    except ValueError:
        raise ConfigError("MRC_CONSOLE_PORT", "value", f"not a port: {port_text!r}") from None
    serve_console(
        robot=robot,
        host=os.environ.get("MRC_CONSOLE_HOST", "127.0.0.1"),
        port=port,
        token=os.environ.get("MRC_CONSOLE_TOKEN") or None,
        course=course,
        hide_condition=os.environ.get("MRC_CONSOLE_HIDE_CONDITION", "") in ("1", "true", "yes"),
        config=config,
        connect=connect,
        user=user,
        password=password,
        rt_priority=rt_priority,
    )


@app.command()
@handles_errors
def console(
    robot: Annotated[
        str, typer.Option("--robot", envvar="MRC_ROBOT", help="the robot this console drives")
    ] = "r1",
    host: HostOpt = "127.0.0.1",
    port: PortOpt = 8090,
    token: TokenOpt = None,
    course: Annotated[
        str,
        typer.Option("--course", envvar="MRC_COURSE", help="course drawn until a run says"),
    ] = "corridor",
    hide_condition: HideOpt = False,
    config: ConfigOpt = None,
    connect: ConnectOpt = None,
    user: UserOpt = None,
    password: PasswordOpt = None,
    rt_priority: RtPriorityOpt = 0,
    verbose: VerboseOpt = False,
) -> None:
    """Serve the operator console: drive ROBOT from a browser (keyboard or gamepad) and
    watch it live. The first page to connect drives; the others watch."""
    setup_logging(verbose)
    serve_console(
        robot=robot,
        host=host,
        port=port,
        token=token,
        course=course,
        hide_condition=hide_condition,
        config=config,
        connect=connect,
        user=user,
        password=password,
        rt_priority=rt_priority,
    )
