"""Options shared by commands that join the bus."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from services.ports import DEFAULT_ENDPOINT

if TYPE_CHECKING:
    from services.bus.settings import BusSettings

ConnectOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--connect",
        "-e",
        envvar="MRC_CONNECT",
        help=f"router endpoint (default {DEFAULT_ENDPOINT})",
    ),
]
RobotOpt = Annotated[
    str, typer.Option("--robot", envvar="MRC_ROBOT", help="robot id in key expressions")
]
RobotsOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--robot",
        envvar="MRC_ROBOT",
        help="robot id served (repeat for a batch of robots; default r1)",
    ),
]
GroupOpt = Annotated[
    str | None,
    typer.Option(
        "--group",
        envvar="MRC_GROUP",
        help="lockstep group and liveliness namespace (default: the first robot)",
    ),
]
ConfigOpt = Annotated[
    Path | None,
    typer.Option("--config", envvar="MRC_CONFIG", help="configuration file (TOML or YAML)"),
]
LockstepOpt = Annotated[
    bool,
    typer.Option(
        "--lockstep/--realtime",
        envvar="MRC_LOCKSTEP",
        help="lockstep with the simulator's clock, or each service on the wall clock",
    ),
]
VerboseOpt = Annotated[bool, typer.Option("--verbose", "-v", help="debug logging")]
RtPriorityOpt = Annotated[
    int,
    typer.Option(
        "--rt-priority",
        envvar="MRC_RT_PRIORITY",
        min=0,
        max=99,
        help="SCHED_FIFO priority for a real-time run (0: normal scheduling)",
    ),
]
UserOpt = Annotated[str | None, typer.Option("--user", envvar="MRC_USER", help="bus user name")]
PasswordOpt = Annotated[
    str | None, typer.Option("--password", envvar="MRC_PASSWORD", help="bus password")
]
ZenohConfigOpt = Annotated[
    Path | None, typer.Option("--zenoh-config", help="a Zenoh JSON5 config file to start from")
]


def bus_settings(
    connect: list[str] | None,
    user: str | None = None,
    password: str | None = None,
    zenoh_config: Path | None = None,
) -> BusSettings:
    """BusSettings for a client from the common options. A user without a password takes
    it from MRC_PASSWORD_<USER> (the credentials file of `mrc secrets`, which a container
    gets whole as its env_file)."""
    from services.bus.settings import BusSettings, password_var  # pydantic, zenoh: not for --help

    if user and password is None:
        password = os.environ.get(password_var(user)) or None
    return BusSettings(
        connect=tuple(connect) if connect else (DEFAULT_ENDPOINT,),
        user=user,
        password=password,
        config_file=zenoh_config,
    )
