"""Per-service passwords for a secure router: the users its ACL names, written to files."""

from __future__ import annotations

import json
import os
import re
import secrets
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import zenoh

from schemas.errors import ConfigError
from services.bus.settings import password_var
from services.launch.interpolation import data_lines

PASSWORDS_FILE = "passwords.txt"  # `user:password` lines: the router's usrpwd dictionary_file
ENV_FILE = "credentials.env"  # MRC_PASSWORD_<USER>=...: what `mrc up --secure` hands out
PASSWORD_BYTES = 24  # 192 random bits, hex: no ':' or blank, so the dictionary parses
_USER = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")


@dataclass(frozen=True)
class SecretFiles:
    """What `make_secrets` wrote: the two files and, per user, whether its password is new."""

    passwords: Path
    env: Path
    users: tuple[str, ...]
    created: tuple[str, ...]


def acl_users(router_config: Path) -> tuple[str, ...]:
    """Every username the router config's `access_control.subjects` names, in file order."""
    source = str(router_config)
    try:
        conf = zenoh.Config.from_file(source)
        subjects = json.loads(conf.get_json("access_control/subjects") or "null")
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise ConfigError(source, "<file>", f"not a valid Zenoh configuration: {exc}") from exc
    if not isinstance(subjects, list) or not subjects:
        raise ConfigError(
            source, "access_control.subjects", "no subjects: nobody to make a password for"
        )
    users: dict[str, None] = {}
    for i, s in enumerate(subjects):
        for j, u in enumerate((s or {}).get("usernames") or []):
            if not isinstance(u, str) or _USER.fullmatch(u) is None:
                raise ConfigError(
                    source,
                    f"access_control.subjects[{i}].usernames[{j}]",
                    f"{u!r} is not a user name (letters, digits, '-', '_')",
                )
            users[u] = None
    if not users:
        raise ConfigError(source, "access_control.subjects", "no subject names a username")
    return tuple(users)


def read_passwords(path: Path) -> dict[str, str]:
    """The `user:password` lines of a dictionary file (as zenoh reads them)."""
    out: dict[str, str] = {}
    for lineno, line, _raw in data_lines(path):
        user, sep, pw = line.partition(":")
        if not sep or not user.strip() or not pw.strip():
            raise ConfigError(str(path), f"line {lineno}", "expected user:password")
        out[user.strip()] = pw.strip()
    return out


def make_secrets(router_config: Path, out_dir: Path, *, rotate: bool = False) -> SecretFiles:
    """Write `out_dir`/passwords.txt and credentials.env with a password for every user of
    `router_config`'s ACL. Existing passwords are kept unless `rotate`; files are 0600."""
    users = acl_users(router_config)
    pw_path, env_path = out_dir / PASSWORDS_FILE, out_dir / ENV_FILE
    old = read_passwords(pw_path) if pw_path.is_file() and not rotate else {}
    passwords = {u: old.get(u) or secrets.token_hex(PASSWORD_BYTES) for u in users}
    created = tuple(u for u in users if u not in old)
    out_dir.mkdir(parents=True, exist_ok=True)
    os.chmod(out_dir, 0o700)
    _write_private(pw_path, "".join(f"{u}:{p}\n" for u, p in passwords.items()))
    _write_private(env_path, env_text(passwords, router_config))
    return SecretFiles(pw_path, env_path, users, created)


def env_text(passwords: Mapping[str, str], router_config: Path) -> str:
    head = (
        f"# mrc service passwords for {router_config.name}, written by `mrc secrets`.\n"
        "# Keep private; `mrc secrets --rotate` makes new ones (restart the router after).\n"
    )
    return head + "".join(f"{password_var(u)}={p}\n" for u, p in passwords.items())


def _write_private(path: Path, text: str) -> None:
    # Created 0600 from the start and renamed into place: never readable by others, never
    # half written.
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.chmod(tmp, 0o600)
    os.replace(tmp, path)
