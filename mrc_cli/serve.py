"""How every service command runs its service: as its own node until SIGINT/SIGTERM."""

from __future__ import annotations

from typing import TYPE_CHECKING

from mrc_cli.options import bus_settings

if TYPE_CHECKING:
    from services.runner import Service


def serve_node(
    svc: Service,
    group: str,
    connect: list[str] | None,
    user: str | None,
    pw: str | None,
    robots: tuple[str, ...],
    rt_priority: int = 0,
) -> None:
    """Run `svc` as its own node until SIGINT/SIGTERM or its work is done."""
    # Here rather than at the top: the command line imports this module to list its commands.
    from services.bus import open_bus
    from services.runner import NodeSettings, run_node

    settings = NodeSettings(
        name=svc.name,
        robot=group,
        serves=robots,
        bus=bus_settings(connect, user, pw),
        rt_priority=rt_priority,
    )
    run_node(svc, settings, open_bus)
