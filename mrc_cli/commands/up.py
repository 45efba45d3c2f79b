"""`mrc up`: the compose file's services as supervised local processes (no Docker)."""

from __future__ import annotations

import os
import signal
from pathlib import Path
from types import FrameType
from typing import Annotated

import typer

from mrc_cli.app import app, fail, handles_errors


@app.command()
@handles_errors
def up(
    file: Annotated[Path, typer.Option("--file", "-f", help="compose file")] = Path(
        "deploy/compose.yaml"
    ),
    only: Annotated[
        list[str] | None,
        typer.Option("--only", help="start only these services (comma-separated), plus the router"),
    ] = None,
    secure: Annotated[
        bool, typer.Option(help="start the router with the file's x-mrc.secure.router_config")
    ] = False,
    env: Annotated[
        list[str] | None,
        typer.Option("--env", help="KEY=VALUE for interpolation and every service (repeatable)"),
    ] = None,
    exit_with: Annotated[
        str | None,
        typer.Option(help="when this service exits, stop the rest and exit with its code"),
    ] = None,
    timeout: Annotated[
        float | None,
        typer.Option(help="readiness timeout in s for every service (default: the file's)"),
    ] = None,
    view: Annotated[
        bool, typer.Option("--view/--no-view", help="start the file's Foxglove live view")
    ] = True,
) -> None:
    """Start the router and the services of a compose file; stop them in order on Ctrl-C."""
    from services.bus.settings import BusSettings
    from services.launch import (
        PrefixedOutput,
        Supervisor,
        compose_variables,
        load_compose,
        mrc_command,
        plan_launch,
    )
    from services.ports import free_port

    overrides: dict[str, str] = {}
    for item in env or []:
        k, sep, v = item.partition("=")
        if not sep or not k:
            raise fail(f"--env: expected KEY=VALUE, got {item!r}")
        overrides[k] = v
    if timeout is not None and not timeout > 0:
        raise fail(f"--timeout: must be positive, got {timeout}")
    names = [n.strip() for part in only or [] for n in part.split(",") if n.strip()]
    variables = compose_variables(file, os.environ, overrides)
    spec = load_compose(file, variables)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    plan = plan_launch(
        spec,
        endpoint,
        mrc=mrc_command(),
        environ={**os.environ, **overrides},
        only=names if only else None,
        skip=() if view else ("view",),
        secure=secure,
        ready_timeout=timeout,
    )
    output = PrefixedOutput([p.name for p in plan.processes])
    bus = BusSettings(
        connect=(endpoint,),
        user=variables.get("MRC_USER") or None,
        password=variables.get("MRC_PASSWORD") or None,
    )
    sup = Supervisor(plan, output, exit_with=exit_with, bus_settings=bus)

    def on_signal(signum: int, frame: FrameType | None) -> None:
        sup.request_stop(signal.Signals(signum).name)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        code = sup.run()
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    if code:
        raise typer.Exit(code)
