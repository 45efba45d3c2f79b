"""`mrc router`: the embedded Zenoh router."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mrc_cli.app import app, handles_errors, setup_logging
from mrc_cli.options import RtPriorityOpt


@app.command()
@handles_errors
def router(
    listen: Annotated[
        list[str] | None,
        typer.Option("--listen", "-l", help="endpoint to listen on (repeatable)"),
    ] = None,
    config: Annotated[
        Path | None, typer.Option("--config", help="Zenoh JSON5 router config (ACL, auth, TLS)")
    ] = None,
    admin: Annotated[bool, typer.Option(help="enable the admin space")] = False,
    rt_priority: RtPriorityOpt = 0,
) -> None:
    """Run a Zenoh router in this process until SIGINT or SIGTERM."""
    from services.embedded_router import start_router
    from services.ports import DEFAULT_ENDPOINT
    from services.priority import realtime
    from services.runner import StopFlag

    setup_logging()
    realtime(rt_priority, "router")  # before the router's threads start
    endpoints = tuple(listen) if listen else (() if config else (DEFAULT_ENDPOINT,))
    stop = StopFlag()
    stop.install()
    r = start_router(endpoints, config, admin)
    try:
        for e in r.endpoints:
            print(f"listening on {e}", flush=True)
        print(f"router {r.session.zid()} ready", flush=True)
        while not stop.event.wait(0.2):
            pass
    finally:
        r.close()
        print("router stopped", flush=True)
