"""Bus settings and the one function that turns them into a `zenoh.Config`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field

from schemas.errors import BusError
from services.ports import DEFAULT_ENDPOINT


class BusSettings(BaseModel):
    """How a process joins the bus.

    mode: client (through a router, the default), peer, or router; connect / listen: Zenoh
    endpoints; multicast scouting is off unless asked for, so a test or a study never joins a
    stranger's network by accident; user / password: credentials checked by the router;
    tls_*: certificate files for `tls/` endpoints (mTLS when a certificate and key are given);
    lease: transport lease in s, bounding how late a hung peer is noticed;
    open_timeout: s a client keeps trying to reach its router when it starts, then fails;
    reconnect_min / reconnect_max: s between a client's attempts to reach its router again
    once it has lost it (growing from min to max); a client never gives up reconnecting.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: Literal["client", "peer", "router"] = "client"
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    listen: tuple[str, ...] = ()
    scouting: bool = False
    user: str | None = None
    password: str | None = None
    tls_root_ca: Path | None = None
    tls_cert: Path | None = None
    tls_key: Path | None = None
    lease: float = Field(default=1.0, gt=0.0)
    open_timeout: float = Field(default=10.0, gt=0.0)
    reconnect_min: float = Field(default=0.1, gt=0.0)
    reconnect_max: float = Field(default=0.5, gt=0.0)
    config_file: Path | None = None


def password_var(user: str) -> str:
    """The credentials-file variable of `user`'s password (`MRC_PASSWORD_CONTROLLER`)."""
    return "MRC_PASSWORD_" + user.upper().replace("-", "_")


def zenoh_config(s: BusSettings) -> zenoh.Config:
    """The `zenoh.Config` for settings `s` (a base file, if given, then the settings on top)."""
    try:
        conf = zenoh.Config.from_file(str(s.config_file)) if s.config_file else zenoh.Config()
    except zenoh.ZError as exc:
        raise BusError(f"{s.config_file}: not a valid Zenoh configuration: {exc}") from exc
    items: dict[str, object] = {
        "mode": s.mode,
        "scouting/multicast/enabled": s.scouting,
        "transport/link/tx/lease": int(s.lease * 1000),
    }
    if s.connect:
        items["connect/endpoints"] = list(s.connect)
    if s.listen or s.mode == "router":
        items["listen/endpoints"] = list(s.listen)
    if s.mode == "client":
        # Give a router that is still starting a moment, then fail with a clear error
        # (exit_on_failure only governs opening). Once open, Zenoh reconnects a client whose
        # router went away by itself, with this retry period: its default (1 s doubling to
        # 4 s) would leave a restarted router's services apart for up to 4 s.
        items["connect/timeout_ms"] = int(s.open_timeout * 1000)
        items["connect/exit_on_failure"] = True
        items["connect/retry"] = {
            "period_init_ms": int(s.reconnect_min * 1000),
            "period_max_ms": int(max(s.reconnect_max, s.reconnect_min) * 1000),
            "period_increase_factor": 1.5,
        }
    if s.user is not None:
        items["transport/auth/usrpwd/user"] = s.user
        items["transport/auth/usrpwd/password"] = s.password or ""
    if s.tls_root_ca is not None:
        items["transport/link/tls/root_ca_certificate"] = str(s.tls_root_ca)
    if s.tls_cert is not None and s.tls_key is not None:
        items["transport/link/tls/connect_certificate"] = str(s.tls_cert)
        items["transport/link/tls/connect_private_key"] = str(s.tls_key)
        items["transport/link/tls/enable_mtls"] = True
    for k, v in items.items():
        try:
            conf.insert_json5(k, json.dumps(v))
        except zenoh.ZError as exc:
            raise BusError(f"zenoh configuration '{k}' = {v!r} refused: {exc}") from exc
    return conf
