"""An embedded Zenoh router: eclipse-zenoh opened in router mode, in this process."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import zenoh

from schemas.errors import BusError
from services.bus.settings import BusSettings, zenoh_config

log = logging.getLogger("mrc.router")


@dataclass
class Router:
    """A running router; `close()` stops it."""

    session: zenoh.Session
    endpoints: tuple[str, ...]

    def close(self) -> None:
        self.session.close()


def start_router(
    listen: tuple[str, ...], config_file: Path | None = None, admin: bool = False
) -> Router:
    """Open a router listening on `listen` (a config file's own settings apply underneath)."""
    settings = BusSettings(mode="router", connect=(), listen=listen, config_file=config_file)
    conf = zenoh_config(settings)
    if admin:
        conf.insert_json5("adminspace/enabled", "true")
    if config_file is not None and not listen:
        endpoints = tuple(json.loads(conf.get_json("listen/endpoints") or "[]"))
    else:
        endpoints = listen
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        raise BusError(f"cannot start a router on {', '.join(endpoints)}: {exc}") from exc
    return Router(session, endpoints)
