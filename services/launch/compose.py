"""Parse a docker-compose file and its `x-mrc` block into typed launch specs (pure, no I/O)."""

from __future__ import annotations

import os
import re
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import yaml

from schemas.errors import ConfigError
from schemas.topics import DEFAULT_ROBOT
from services.bus.settings import password_var

RestartKind = Literal["no", "on-failure", "always", "unless-stopped"]
DEFAULT_READY_TIMEOUT = 30.0  # s
DEFAULT_STOP_TIMEOUT = 10.0  # s from SIGINT to SIGTERM (compose's stop_grace_period)
DEFAULT_KILL_TIMEOUT = 5.0  # s from SIGTERM to SIGKILL
ROUTER_READY_LINE = r"\bready\b"  # `mrc router` prints `router <zid> ready`
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_DURATION = re.compile(r"(\d+(?:\.\d+)?)(us|ms|s|m|h)")
_UNIT_S = {"us": 1e-6, "ms": 1e-3, "s": 1.0, "m": 60.0, "h": 3600.0}
_X_MRC_KEYS = {
    "router",
    "robot",
    "ready_timeout",
    "stop_timeout",
    "kill_timeout",
    "stop_order",
    "backoff",
    "secure",
    "services",
}
_X_SERVICE_KEYS = {"alive", "ready_line", "ready_timeout"}
_X_SECURE_KEYS = {"router_config", "env_file", "users", "watcher"}


@dataclass(frozen=True)
class RestartPolicy:
    """Compose's `restart:`: no, on-failure[:N], always, unless-stopped."""

    kind: RestartKind = "no"
    max_retries: int | None = None  # on-failure only; None = no limit

    def should_restart(self, code: int, restarts: int) -> bool:
        """Restart after an exit with `code`, `restarts` restarts so far? (never while stopping)"""
        if self.kind == "no":
            return False
        if self.kind == "on-failure":
            return code != 0 and (self.max_retries is None or restarts < self.max_retries)
        # always and unless-stopped: the same for a supervisor that never outlives its stop.
        return True

    def __str__(self) -> str:
        if self.kind == "on-failure" and self.max_retries is not None:
            return f"on-failure:{self.max_retries}"
        return self.kind


@dataclass(frozen=True)
class Readiness:
    """When a started service counts as ready.

    alive: the service name of its liveliness token `mrc/{robot}/alive/{alive}`; line: a regex
    that a line of its output matches; neither: ready once started. timeout in s.
    """

    alive: str | None = None
    line: str | None = None
    timeout: float = DEFAULT_READY_TIMEOUT


@dataclass(frozen=True)
class Mount:
    """A bind mount: host `source` (absolute) seen as `target` inside the container."""

    source: Path
    target: str
    read_only: bool = False


@dataclass(frozen=True)
class Backoff:
    """Restart delays: initial · 2^k s (k = restarts in a row), at most `maximum`; a run
    longer than `reset` s starts the count again."""

    initial: float = 0.5
    maximum: float = 10.0
    reset: float = 10.0

    def delay(self, consecutive: int) -> float:
        """Delay in s before restart number `consecutive` (0-based) of a quick-failing run."""
        return float(min(self.maximum, self.initial * 2.0 ** min(consecutive, 30)))


@dataclass(frozen=True)
class ServiceSpec:
    """One compose service as `mrc up` needs it (interpolated, validated)."""

    name: str
    command: tuple[str, ...]
    entrypoint: tuple[str, ...] | None = None  # None: the image's, i.e. `mrc`
    environment: Mapping[str, str] = field(default_factory=dict)
    depends_on: tuple[str, ...] = ()
    restart: RestartPolicy = RestartPolicy()
    readiness: Readiness = Readiness()
    stop_timeout: float = DEFAULT_STOP_TIMEOUT
    volumes: tuple[Mount, ...] = ()
    robot: str = DEFAULT_ROBOT
    stdin_open: bool = False  # compose's `stdin_open`: give it the terminal (keyboard stick)


@dataclass(frozen=True)
class ComposeSpec:
    """A parsed compose file. `services` are in start order (dependencies first)."""

    source: str
    base_dir: Path
    services: Mapping[str, ServiceSpec]
    router: str = "router"
    stop_order: tuple[str, ...] = ()  # every service but the router; the router goes last
    kill_timeout: float = DEFAULT_KILL_TIMEOUT
    backoff: Backoff = Backoff()
    secure_router_config: Path | None = None
    robot: str = DEFAULT_ROBOT
    # --secure: credentials file (MRC_PASSWORD_<USER>=...), service -> user (default: the
    # service's name), and the user the supervisor watches liveliness as.
    secure_env_file: Path | None = None
    secure_users: Mapping[str, str] = field(default_factory=dict)
    secure_watcher: str | None = None


@dataclass(frozen=True)
class ProcessSpec:
    """One process for the supervisor: argv and complete environment, ready to spawn."""

    name: str
    argv: tuple[str, ...]
    env: Mapping[str, str]
    depends_on: tuple[str, ...] = ()
    restart: RestartPolicy = RestartPolicy()
    readiness: Readiness = Readiness()
    robot: str = DEFAULT_ROBOT
    stop_timeout: float = DEFAULT_STOP_TIMEOUT
    mkdirs: tuple[Path, ...] = ()  # writable bind-mount sources to create first, as docker does
    stdin_open: bool = False
    cwd: Path | None = None  # None: the supervisor's


@dataclass(frozen=True)
class LaunchPlan:
    """What `mrc up` runs: processes in start order (router first), and the stop order."""

    processes: tuple[ProcessSpec, ...]
    stop_order: tuple[str, ...]
    endpoint: str
    router: str
    kill_timeout: float = DEFAULT_KILL_TIMEOUT
    backoff: Backoff = Backoff()
    watch_user: str | None = None  # --secure: the supervisor's own credentials
    watch_password: str | None = None

    def process(self, name: str) -> ProcessSpec:
        """The process called `name` (KeyError if there is none)."""
        for p in self.processes:
            if p.name == name:
                return p
        raise KeyError(name)


# ---------------------------------------------------------------- interpolation


def interpolate(text: str, variables: Mapping[str, str], source: str, where: str) -> str:
    """Compose interpolation: `$$`, `$VAR`, `${VAR}`, `${VAR:-d}`, `${VAR-d}`, `${VAR:?msg}`,
    `${VAR?msg}`, `${VAR:+alt}`, `${VAR+alt}`; defaults may themselves hold `${...}`."""
    out: list[str] = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if c != "$" or i + 1 >= n:
            out.append(c)
            i += 1
            continue
        nxt = text[i + 1]
        if nxt == "$":
            out.append("$")
            i += 2
        elif nxt == "{":
            end = _closing_brace(text, i + 2, source, where)
            out.append(_substitute(text[i + 2 : end], variables, source, where))
            i = end + 1
        elif (m := _NAME.match(text, i + 1)) is not None:
            out.append(variables.get(m.group(0), ""))
            i = m.end()
        else:
            out.append(c)
            i += 1
    return "".join(out)


def _closing_brace(text: str, start: int, source: str, where: str) -> int:
    depth = 1
    for j in range(start, len(text)):
        if text.startswith("${", j):
            depth += 1
        elif text[j] == "}":
            depth -= 1
            if depth == 0:
                return j
    raise ConfigError(source, where, f"unclosed '${{' in {text!r}")


def _substitute(body: str, variables: Mapping[str, str], source: str, where: str) -> str:
    m = _NAME.match(body)
    if m is None:
        raise ConfigError(source, where, f"invalid interpolation '${{{body}}}'")
    name, rest = m.group(0), body[m.end() :]
    value = variables.get(name)
    if not rest:
        return value or ""
    for op in (":-", ":?", ":+", "-", "?", "+"):
        if rest.startswith(op):
            word = rest[len(op) :]
            break
    else:
        raise ConfigError(source, where, f"invalid interpolation '${{{body}}}'")
    unset_or_empty = not value if op.startswith(":") else value is None
    if op.endswith("-"):
        return interpolate(word, variables, source, where) if unset_or_empty else str(value)
    if op.endswith("+"):
        return "" if unset_or_empty else interpolate(word, variables, source, where)
    if unset_or_empty:
        msg = interpolate(word, variables, source, where) or "not set"
        raise ConfigError(source, where, f"required variable {name}: {msg}")
    return str(value)


def _interpolate_tree(node: Any, variables: Mapping[str, str], source: str, where: str) -> Any:
    if isinstance(node, str):
        return interpolate(node, variables, source, where)
    if isinstance(node, dict):
        return {
            k: _interpolate_tree(v, variables, source, f"{where}.{k}" if where else str(k))
            for k, v in node.items()
        }
    if isinstance(node, list):
        return [
            _interpolate_tree(v, variables, source, f"{where}[{i}]") for i, v in enumerate(node)
        ]
    return node


def read_env_file(path: Path) -> dict[str, str]:
    """`KEY=VALUE` lines of a compose `.env` file (comments, blanks, `export ` and quotes ok)."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), "<file>", f"cannot read: {exc.strerror or exc}") from exc
    values: dict[str, str] = {}
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        line = line.removeprefix("export ").strip()
        key, sep, value = line.partition("=")
        key = key.strip()
        if not sep or _NAME.fullmatch(key) is None:
            raise ConfigError(str(path), f"line {lineno}", f"expected KEY=VALUE, got {raw!r}")
        value = value.strip()
        if len(value) >= 2 and value[0] == value[-1] and value[0] in "'\"":
            value = value[1:-1]
        values[key] = value
    return values


def compose_variables(
    path: Path, environ: Mapping[str, str], overrides: Mapping[str, str]
) -> dict[str, str]:
    """Interpolation variables as compose takes them: `.env` beside the file < the
    environment < `overrides` (mrc up's `--env`)."""
    dotenv = path.parent / ".env"
    base = read_env_file(dotenv) if dotenv.is_file() else {}
    return {**base, **environ, **overrides}


# ---------------------------------------------------------------- parsing


def load_compose(path: Path, variables: Mapping[str, str] | None = None) -> ComposeSpec:
    """Read and parse the compose file at `path`; errors name the file and the field."""
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(source, "<file>", f"cannot read: {exc.strerror or exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(source, "<syntax>", str(exc).replace("\n", " ")) from exc
    if variables is None:
        variables = compose_variables(path, os.environ, {})
    return parse_compose(data, source, variables, path.parent.resolve())


def parse_compose(
    data: Any, source: str, variables: Mapping[str, str], base_dir: Path
) -> ComposeSpec:
    """Validate parsed compose data; `base_dir` resolves relative paths (the file's folder)."""
    root = _mapping(data, source, "<root>")
    root = _interpolate_tree(root, variables, source, "")
    services_raw = _mapping(root.get("services"), source, "services")
    if not services_raw:
        raise ConfigError(source, "services", "no services")
    x = _mapping(root.get("x-mrc", {}) or {}, source, "x-mrc")
    for k in x:
        if k not in _X_MRC_KEYS:
            raise ConfigError(source, f"x-mrc.{k}", f"unknown key (known: {sorted(_X_MRC_KEYS)})")
    router = _string(x.get("router", "router"), source, "x-mrc.router")
    robot = _string(x.get("robot", DEFAULT_ROBOT), source, "x-mrc.robot")
    ready_timeout = _seconds(
        x.get("ready_timeout", DEFAULT_READY_TIMEOUT), source, "x-mrc.ready_timeout"
    )
    stop_timeout = _seconds(
        x.get("stop_timeout", DEFAULT_STOP_TIMEOUT), source, "x-mrc.stop_timeout"
    )
    kill_timeout = _seconds(
        x.get("kill_timeout", DEFAULT_KILL_TIMEOUT), source, "x-mrc.kill_timeout"
    )
    x_services = _mapping(x.get("services", {}) or {}, source, "x-mrc.services")
    for name in x_services:
        if name not in services_raw:
            raise ConfigError(source, f"x-mrc.services.{name}", "names no service of the file")

    parsed: dict[str, ServiceSpec] = {}
    for name, raw in services_raw.items():
        where = f"services.{name}"
        svc = _mapping(raw, source, where)
        xs = _mapping(x_services.get(name, {}) or {}, source, f"x-mrc.services.{name}")
        for k in xs:
            if k not in _X_SERVICE_KEYS:
                raise ConfigError(
                    source,
                    f"x-mrc.services.{name}.{k}",
                    f"unknown key (known: {sorted(_X_SERVICE_KEYS)})",
                )
        env = _environment(svc.get("environment"), variables, source, f"{where}.environment")
        parsed[name] = ServiceSpec(
            name=str(name),
            command=_argv(svc.get("command", []), source, f"{where}.command"),
            entrypoint=(
                None
                if svc.get("entrypoint") is None
                else _argv(svc["entrypoint"], source, f"{where}.entrypoint")
            ),
            environment=env,
            depends_on=_depends_on(svc.get("depends_on"), source, f"{where}.depends_on"),
            restart=parse_restart(svc.get("restart", "no"), source, f"{where}.restart"),
            readiness=Readiness(
                alive=_opt_string(xs.get("alive"), source, f"x-mrc.services.{name}.alive"),
                line=_regex(xs.get("ready_line"), source, f"x-mrc.services.{name}.ready_line"),
                timeout=_seconds(
                    xs.get("ready_timeout", ready_timeout),
                    source,
                    f"x-mrc.services.{name}.ready_timeout",
                ),
            ),
            stop_timeout=_seconds(
                svc.get("stop_grace_period", stop_timeout), source, f"{where}.stop_grace_period"
            ),
            volumes=_volumes(svc.get("volumes"), base_dir, source, f"{where}.volumes"),
            robot=env.get("MRC_ROBOT", robot),
            stdin_open=svc.get("stdin_open", False) is True,
        )
    for name, s in parsed.items():
        for dep in s.depends_on:
            if dep not in parsed:
                raise ConfigError(source, f"services.{name}.depends_on", f"unknown service '{dep}'")
            if dep == name:
                raise ConfigError(
                    source, f"services.{name}.depends_on", "a service cannot depend on itself"
                )
    order = start_order({n: s.depends_on for n, s in parsed.items()}, source)
    stop = _stop_order(x.get("stop_order"), order, router, source)
    secure = _mapping(x.get("secure", {}) or {}, source, "x-mrc.secure")
    for k in secure:
        if k not in _X_SECURE_KEYS:
            raise ConfigError(
                source, f"x-mrc.secure.{k}", f"unknown key (known: {sorted(_X_SECURE_KEYS)})"
            )
    secure_cfg = _opt_string(secure.get("router_config"), source, "x-mrc.secure.router_config")
    secure_env = _opt_string(secure.get("env_file"), source, "x-mrc.secure.env_file")
    users_raw = _mapping(secure.get("users", {}) or {}, source, "x-mrc.secure.users")
    secure_users: dict[str, str] = {}
    for n, u in users_raw.items():
        if n not in parsed:
            raise ConfigError(source, f"x-mrc.secure.users.{n}", "names no service of the file")
        secure_users[n] = _string(u, source, f"x-mrc.secure.users.{n}")
    return ComposeSpec(
        source=source,
        base_dir=base_dir,
        services={n: parsed[n] for n in order},
        router=router,
        stop_order=stop,
        kill_timeout=kill_timeout,
        backoff=_backoff(x.get("backoff"), source),
        secure_router_config=None if secure_cfg is None else base_dir / secure_cfg,
        robot=robot,
        secure_env_file=None if secure_env is None else base_dir / secure_env,
        secure_users=secure_users,
        secure_watcher=_opt_string(secure.get("watcher"), source, "x-mrc.secure.watcher"),
    )


def parse_restart(value: Any, source: str, where: str) -> RestartPolicy:
    """`no` (YAML may read it as false), `on-failure[:N]`, `always`, `unless-stopped`."""
    if value is False or value is None:
        return RestartPolicy("no")
    if not isinstance(value, str):
        raise ConfigError(source, where, f"expected a string, got {type(value).__name__}")
    kind, _, count = value.strip().partition(":")
    if kind == "on-failure":
        if not count:
            return RestartPolicy("on-failure")
        if not count.isdigit():
            raise ConfigError(source, where, f"on-failure:N needs a whole number, got {count!r}")
        return RestartPolicy("on-failure", int(count))
    if count:
        raise ConfigError(source, where, f"only on-failure takes a count, got {value!r}")
    if kind == "no":
        return RestartPolicy("no")
    if kind == "always":
        return RestartPolicy("always")
    if kind == "unless-stopped":
        return RestartPolicy("unless-stopped")
    raise ConfigError(
        source, where, f"unknown policy {value!r} (use no, on-failure[:N], always, unless-stopped)"
    )


def start_order(deps: Mapping[str, Sequence[str]], source: str) -> tuple[str, ...]:
    """Dependencies first, otherwise in the file's order; a cycle is refused, named."""
    done: list[str] = []
    state: dict[str, int] = {}  # 1 = on the path, 2 = placed

    def visit(name: str, path: list[str]) -> None:
        if state.get(name) == 2:
            return
        if state.get(name) == 1:
            cycle = [*path[path.index(name) :], name]
            raise ConfigError(
                source, f"services.{cycle[0]}.depends_on", f"dependency cycle: {' -> '.join(cycle)}"
            )
        state[name] = 1
        for dep in deps.get(name, ()):
            visit(dep, [*path, name])
        state[name] = 2
        done.append(name)

    for name in deps:
        visit(name, [])
    return tuple(done)


def parse_duration(value: Any, source: str, where: str) -> float:
    """Seconds from a number or a compose duration string (`10s`, `1m30s`, `500ms`)."""
    return _seconds(value, source, where)


def _seconds(value: Any, source: str, where: str) -> float:
    if isinstance(value, bool):
        raise ConfigError(source, where, "expected a duration, got a boolean")
    if isinstance(value, int | float):
        seconds = float(value)
    elif isinstance(value, str):
        text = value.strip()
        try:
            seconds = float(text)
        except ValueError:
            parts = _DURATION.findall(text)
            if not parts or "".join(a + b for a, b in parts) != text:
                raise ConfigError(
                    source, where, f"not a duration: {value!r} (e.g. 10, 10s, 1m30s, 500ms)"
                ) from None
            seconds = sum(float(a) * _UNIT_S[b] for a, b in parts)
    else:
        raise ConfigError(source, where, f"expected a duration, got {type(value).__name__}")
    if not seconds > 0.0 or seconds == float("inf"):
        raise ConfigError(source, where, f"must be a positive, finite duration, got {value!r}")
    return seconds


def _mapping(value: Any, source: str, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        got = "nothing" if value is None else type(value).__name__
        raise ConfigError(source, where, f"expected a mapping, got {got}")
    for k in value:
        if not isinstance(k, str):
            raise ConfigError(source, where, f"keys must be strings, got {k!r}")
    return value


def _string(value: Any, source: str, where: str) -> str:
    if isinstance(value, bool) or not isinstance(value, str | int | float):
        raise ConfigError(source, where, f"expected a string, got {type(value).__name__}")
    text = str(value)
    if not text:
        raise ConfigError(source, where, "must not be empty")
    return text


def _opt_string(value: Any, source: str, where: str) -> str | None:
    return None if value is None else _string(value, source, where)


def _regex(value: Any, source: str, where: str) -> str | None:
    text = _opt_string(value, source, where)
    if text is not None:
        try:
            re.compile(text)
        except re.error as exc:
            raise ConfigError(source, where, f"not a regular expression: {exc}") from exc
    return text


def _argv(value: Any, source: str, where: str) -> tuple[str, ...]:
    if isinstance(value, str):
        try:
            return tuple(shlex.split(value))
        except ValueError as exc:
            raise ConfigError(source, where, f"cannot split {value!r}: {exc}") from exc
    if not isinstance(value, list):
        raise ConfigError(
            source, where, f"expected a list of strings or a string, got {type(value).__name__}"
        )
    out: list[str] = []
    for i, item in enumerate(value):
        if isinstance(item, bool) or not isinstance(item, str | int | float):
            raise ConfigError(
                source, f"{where}[{i}]", f"expected a string, got {type(item).__name__}"
            )
        out.append(str(item))
    return tuple(out)


def _env_value(value: Any, source: str, where: str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str | int | float):
        return str(value)
    raise ConfigError(source, where, f"expected a string, got {type(value).__name__}")


def _environment(
    value: Any, variables: Mapping[str, str], source: str, where: str
) -> dict[str, str]:
    """Mapping or `KEY=VALUE` list; a key without a value is taken from the variables, if set."""
    if value is None:
        return {}
    env: dict[str, str] = {}
    if isinstance(value, dict):
        for k, v in value.items():
            if _NAME.fullmatch(str(k)) is None:
                raise ConfigError(source, f"{where}.{k}", "not a valid variable name")
            if v is None:
                if k in variables:
                    env[str(k)] = variables[k]
            else:
                env[str(k)] = _env_value(v, source, f"{where}.{k}")
        return env
    if isinstance(value, list):
        for i, item in enumerate(value):
            if not isinstance(item, str):
                raise ConfigError(source, f"{where}[{i}]", "expected a KEY=VALUE string")
            k, sep, v = item.partition("=")
            if _NAME.fullmatch(k) is None:
                raise ConfigError(source, f"{where}[{i}]", f"not a valid variable name: {k!r}")
            if sep:
                env[k] = v
            elif k in variables:
                env[k] = variables[k]
        return env
    raise ConfigError(source, where, f"expected a mapping or a list, got {type(value).__name__}")


def _depends_on(value: Any, source: str, where: str) -> tuple[str, ...]:
    """A list of names, or compose's long form {name: {condition: ...}}."""
    if value is None:
        return ()
    if isinstance(value, list):
        return tuple(_string(v, source, f"{where}[{i}]") for i, v in enumerate(value))
    if isinstance(value, dict):
        for name, opts in value.items():
            cond = (
                (opts or {}).get("condition", "service_started") if isinstance(opts, dict) else None
            )
            if cond not in ("service_started", "service_healthy"):
                raise ConfigError(
                    source,
                    f"{where}.{name}",
                    f"condition {cond!r} is not supported by mrc up "
                    "(service_started or service_healthy; both wait for readiness)",
                )
        return tuple(str(k) for k in value)
    raise ConfigError(source, where, f"expected a list or a mapping, got {type(value).__name__}")


def _volumes(value: Any, base_dir: Path, source: str, where: str) -> tuple[Mount, ...]:
    """Bind mounts (`./host:/target[:ro]`, or the long form with type: bind); named volumes
    are skipped: a local run has no volume store to map them to."""
    if value is None:
        return ()
    if not isinstance(value, list):
        raise ConfigError(source, where, f"expected a list, got {type(value).__name__}")
    mounts: list[Mount] = []
    for i, item in enumerate(value):
        at = f"{where}[{i}]"
        if isinstance(item, str):
            parts = item.split(":")
            if len(parts) < 2 or len(parts) > 3 or not parts[0] or not parts[1]:
                raise ConfigError(source, at, f"expected SOURCE:TARGET[:MODE], got {item!r}")
            host, target = parts[0], parts[1]
            read_only = len(parts) == 3 and "ro" in parts[2].split(",")
            if not host.startswith((".", "/", "~")):
                continue  # a named volume
        elif isinstance(item, dict):
            if item.get("type", "volume") != "bind":
                continue
            host = _string(item.get("source"), source, f"{at}.source")
            target = _string(item.get("target"), source, f"{at}.target")
            read_only = bool(item.get("read_only", False))
        else:
            raise ConfigError(
                source, at, f"expected a string or a mapping, got {type(item).__name__}"
            )
        if not target.startswith("/"):
            raise ConfigError(source, at, f"target {target!r} must be an absolute path")
        src = Path(host).expanduser()
        mounts.append(Mount((base_dir / src).resolve(), target.rstrip("/") or "/", read_only))
    return tuple(mounts)


def _stop_order(value: Any, order: tuple[str, ...], router: str, source: str) -> tuple[str, ...]:
    """The named services first, then the rest in reverse start order; never the router."""
    named: list[str] = []
    if value is not None:
        if not isinstance(value, list):
            raise ConfigError(source, "x-mrc.stop_order", "expected a list of service names")
        for i, v in enumerate(value):
            name = _string(v, source, f"x-mrc.stop_order[{i}]")
            if name not in order:
                raise ConfigError(source, f"x-mrc.stop_order[{i}]", f"unknown service '{name}'")
            if name == router:
                raise ConfigError(
                    source, f"x-mrc.stop_order[{i}]", "the router always stops last; leave it out"
                )
            if name in named:
                raise ConfigError(source, f"x-mrc.stop_order[{i}]", f"'{name}' named twice")
            named.append(name)
    rest = [n for n in reversed(order) if n not in named and n != router]
    return (*named, *rest)


def _backoff(value: Any, source: str) -> Backoff:
    if value is None:
        return Backoff()
    raw = _mapping(value, source, "x-mrc.backoff")
    known = {"initial", "max", "reset"}
    for k in raw:
        if k not in known:
            raise ConfigError(source, f"x-mrc.backoff.{k}", f"unknown key (known: {sorted(known)})")
    d = Backoff()
    return Backoff(
        initial=_seconds(raw.get("initial", d.initial), source, "x-mrc.backoff.initial"),
        maximum=_seconds(raw.get("max", d.maximum), source, "x-mrc.backoff.max"),
        reset=_seconds(raw.get("reset", d.reset), source, "x-mrc.backoff.reset"),
    )


# ---------------------------------------------------------------- planning


def plan_launch(
    spec: ComposeSpec,
    endpoint: str,
    *,
    mrc: Sequence[str],
    environ: Mapping[str, str],
    only: Sequence[str] | None = None,
    secure: bool = False,
    ready_timeout: float | None = None,
) -> LaunchPlan:
    """Turn a compose spec into local processes: the embedded router on `endpoint` replaces
    the file's router service; `tcp/router:PORT` and container paths of bind mounts are
    rewritten to the endpoint and the host paths; `mrc` is how to run the `mrc` entry point;
    `ready_timeout` (s) replaces every readiness timeout of the file.
    """
    router_cfg: Path | None = None
    if secure:
        if spec.secure_router_config is None:
            raise ConfigError(
                spec.source,
                "x-mrc.secure.router_config",
                "not set: --secure needs the file to name a secure router configuration",
            )
        if not spec.secure_router_config.is_file():
            raise ConfigError(
                spec.source,
                "x-mrc.secure.router_config",
                f"{spec.secure_router_config} does not exist",
            )
        router_cfg = spec.secure_router_config
    names = [n for n in spec.services if n != spec.router]
    if only is not None:
        for n in only:
            if n not in spec.services or n == spec.router:
                raise ConfigError(
                    spec.source, "services", f"--only: no service '{n}' (have: {', '.join(names)})"
                )
        names = [n for n in names if n in only]
    chosen = {spec.router, *names}
    credentials = _secure_credentials(spec, names) if secure else {}
    endpoint_re = re.compile(rf"\b(tcp|udp|tls|quic|ws)/{re.escape(spec.router)}:\d+\b")

    file_router = spec.services.get(spec.router)
    router_argv = [*mrc, "router", "--listen", endpoint]
    if file_router is not None and "--rt-priority" in file_router.command[:-1]:
        # The one setting of the file's router that the embedded one keeps: its scheduling.
        i = file_router.command.index("--rt-priority")
        router_argv += list(file_router.command[i : i + 2])
    if router_cfg is not None:
        router_argv += ["--config", str(router_cfg)]
    router_ready = file_router.readiness.timeout if file_router else DEFAULT_READY_TIMEOUT
    processes = [
        ProcessSpec(
            name=spec.router,
            argv=tuple(router_argv),
            env={**environ, "PYTHONUNBUFFERED": "1"},
            restart=file_router.restart if file_router else RestartPolicy("unless-stopped"),
            readiness=Readiness(line=ROUTER_READY_LINE, timeout=router_ready),
            robot=spec.robot,
            stop_timeout=file_router.stop_timeout if file_router else DEFAULT_STOP_TIMEOUT,
            # The config's relative paths (the password dictionary) are relative to its folder.
            cwd=None if router_cfg is None else router_cfg.parent,
        )
    ]
    for n in names:
        s = spec.services[n]

        def local(value: str, s: ServiceSpec = s) -> str:
            return _host_path(endpoint_re.sub(endpoint, value), s.volumes)

        head = [*mrc] if s.entrypoint in (None, ("mrc",)) else list(s.entrypoint or ())
        argv = (*head, *(local(a) for a in s.command))
        env = {
            **environ,
            **{k: local(v) for k, v in s.environment.items()},
            "MRC_CONNECT": endpoint,
            "PYTHONUNBUFFERED": "1",
        }
        if n in credentials:
            env["MRC_USER"], env["MRC_PASSWORD"] = credentials[n]
        processes.append(
            ProcessSpec(
                name=n,
                argv=argv,
                env=env,
                # Every service needs the router, said or not.
                depends_on=(
                    spec.router,
                    *(d for d in s.depends_on if d in chosen and d != spec.router),
                ),
                restart=s.restart,
                readiness=s.readiness,
                robot=s.robot,
                stop_timeout=s.stop_timeout,
                mkdirs=tuple(
                    m.source for m in s.volumes if not m.read_only and not m.source.exists()
                ),
                stdin_open=s.stdin_open,
            )
        )
    for n in names:
        for m in spec.services[n].volumes:
            if m.read_only and not m.source.exists():
                raise ConfigError(
                    spec.source, f"services.{n}.volumes", f"{m.source} does not exist"
                )
    if ready_timeout is not None:
        processes = [
            replace(p, readiness=replace(p.readiness, timeout=ready_timeout)) for p in processes
        ]
    stop = tuple(n for n in spec.stop_order if n in chosen)
    watch = credentials.get(_WATCHER)
    return LaunchPlan(
        processes=tuple(processes),
        stop_order=(*stop, spec.router),
        endpoint=endpoint,
        router=spec.router,
        kill_timeout=spec.kill_timeout,
        backoff=spec.backoff,
        watch_user=None if watch is None else watch[0],
        watch_password=None if watch is None else watch[1],
    )


_WATCHER = "\0watcher"  # key of the supervisor's own credentials (no service is named so)


def _secure_credentials(spec: ComposeSpec, names: Sequence[str]) -> dict[str, tuple[str, str]]:
    """(user, password) of each of `names`, and the watcher's, from x-mrc.secure.env_file
    (none without one). A service without a password there is refused, named."""
    if spec.secure_env_file is None:
        return {}
    where = "x-mrc.secure.env_file"
    path = spec.secure_env_file
    if not path.is_file():
        raise ConfigError(spec.source, where, f"{path} does not exist (make it with `mrc secrets`)")
    values = read_env_file(path)
    wanted = {n: spec.secure_users.get(n, n) for n in names}
    if spec.secure_watcher is not None:
        wanted[_WATCHER] = spec.secure_watcher
    out: dict[str, tuple[str, str]] = {}
    for n, user in wanted.items():
        var = password_var(user)
        pw = values.get(var)
        if not pw:
            who = "the supervisor" if n == _WATCHER else f"service '{n}'"
            raise ConfigError(
                spec.source,
                where,
                f"{path} has no {var} for {who} (user '{user}'): is the user in the router "
                "config's ACL? then run `mrc secrets`",
            )
        out[n] = (user, pw)
    return out


def _host_path(value: str, mounts: Sequence[Mount]) -> str:
    """`value` with a container path under a bind mount replaced by the host path (also in
    `--opt=PATH`); the longest target wins."""
    prefix, sep, path = value.partition("=") if value.startswith("-") else ("", "", value)
    for m in sorted(mounts, key=lambda m: len(m.target), reverse=True):
        if path == m.target or path.startswith(m.target + "/"):
            return f"{prefix}{sep}{m.source}{path[len(m.target) :]}"
    return value
