"""How every service command runs its service: as its own node until SIGINT/SIGTERM."""

from __future__ import annotations

from mrc_cli.options import bus_settings
from services.bus import open_bus
from services.runner import NodeSettings, Service, run_node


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
    settings = NodeSettings(
        name=svc.name,
        robot=group,
        serves=robots,
        bus=bus_settings(connect, user, pw),
        rt_priority=rt_priority,
    )
    run_node(svc, settings, open_bus)
