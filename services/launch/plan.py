"""What `mrc up` runs: a parsed compose spec turned into local processes, their order and stop."""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from schemas.errors import ConfigError
from schemas.topics import DEFAULT_ROBOT
from services.bus.settings import password_var
from services.launch.child import child_env
from services.launch.interpolation import read_env_file

RestartKind = Literal["no", "on-failure", "always", "unless-stopped"]
DEFAULT_READY_TIMEOUT = 30.0  # s
DEFAULT_STOP_TIMEOUT = 10.0  # s from SIGINT to SIGTERM (compose's stop_grace_period)
DEFAULT_KILL_TIMEOUT = 5.0  # s from SIGTERM to SIGKILL
ROUTER_READY_LINE = r"\bready\b"  # `mrc router` prints `router <zid> ready`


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


# ---------------------------------------------------------------- order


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


def stop_order(
    named: Sequence[str] | None, order: tuple[str, ...], router: str, source: str
) -> tuple[str, ...]:
    """The `named` services (x-mrc.stop_order) first, then the rest in reverse start order;
    never the router."""
    first: list[str] = []
    for i, name in enumerate(named or ()):
        where = f"x-mrc.stop_order[{i}]"
        if name not in order:
            raise ConfigError(source, where, f"unknown service '{name}'")
        if name == router:
            raise ConfigError(source, where, "the router always stops last; leave it out")
        if name in first:
            raise ConfigError(source, where, f"'{name}' named twice")
        first.append(name)
    rest = [n for n in reversed(order) if n not in first and n != router]
    return (*first, *rest)


# ---------------------------------------------------------------- planning


def plan_launch(
    spec: ComposeSpec,
    endpoint: str,
    *,
    mrc: Sequence[str],
    environ: Mapping[str, str],
    only: Sequence[str] | None = None,
    skip: Sequence[str] = (),
    secure: bool = False,
    ready_timeout: float | None = None,
) -> LaunchPlan:
    """Turn a compose spec into local processes: the embedded router on `endpoint` replaces
    the file's router service; `tcp/router:PORT` and container paths of bind mounts are
    rewritten to the endpoint and the host paths; `mrc` is how to run the `mrc` entry point;
    `ready_timeout` (s) replaces every readiness timeout of the file; the services in `skip`
    (those the file has) are left out.
    """
    router_cfg = _secure_router_config(spec) if secure else None
    names = [n for n in _chosen_services(spec, only) if n not in skip]
    chosen = {spec.router, *names}
    credentials = _secure_credentials(spec, names) if secure else {}
    processes = [_router_process(spec, endpoint, mrc, environ, router_cfg)]
    local = _Localizer(spec.router, endpoint)
    for n in names:
        processes.append(_service_process(spec, n, chosen, local, mrc, environ, credentials.get(n)))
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


def _secure_router_config(spec: ComposeSpec) -> Path:
    """The file's secure router configuration (x-mrc.secure.router_config), which must exist."""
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
    return spec.secure_router_config


def _chosen_services(spec: ComposeSpec, only: Sequence[str] | None) -> list[str]:
    """The services to run besides the router, in the file's order: all, or those of --only."""
    names = [n for n in spec.services if n != spec.router]
    if only is None:
        return names
    for n in only:
        if n not in spec.services or n == spec.router:
            raise ConfigError(
                spec.source, "services", f"--only: no service '{n}' (have: {', '.join(names)})"
            )
    return [n for n in names if n in only]


def _router_process(
    spec: ComposeSpec,
    endpoint: str,
    mrc: Sequence[str],
    environ: Mapping[str, str],
    router_cfg: Path | None,
) -> ProcessSpec:
    """The embedded router listening on `endpoint`, in place of the file's router service."""
    file_router = spec.services.get(spec.router)
    router_argv = [*mrc, "router", "--listen", endpoint]
    if file_router is not None and "--rt-priority" in file_router.command[:-1]:
        # The one setting of the file's router that the embedded one keeps: its scheduling.
        i = file_router.command.index("--rt-priority")
        router_argv += list(file_router.command[i : i + 2])
    if router_cfg is not None:
        router_argv += ["--config", str(router_cfg)]
    router_ready = file_router.readiness.timeout if file_router else DEFAULT_READY_TIMEOUT
    return ProcessSpec(
        name=spec.router,
        argv=tuple(router_argv),
        env=child_env(base=environ),
        restart=file_router.restart if file_router else RestartPolicy("unless-stopped"),
        readiness=Readiness(line=ROUTER_READY_LINE, timeout=router_ready),
        robot=spec.robot,
        stop_timeout=file_router.stop_timeout if file_router else DEFAULT_STOP_TIMEOUT,
        # The config's relative paths (the password dictionary) are relative to its folder.
        cwd=None if router_cfg is None else router_cfg.parent,
    )


class _Localizer:
    """A service's value as run here: `tcp/router:PORT` (any of the file's router's endpoints)
    becomes the endpoint, a bind mount's container path its host path."""

    def __init__(self, router: str, endpoint: str) -> None:
        self.endpoint = endpoint
        self._router_re = re.compile(rf"\b(tcp|udp|tls|quic|ws)/{re.escape(router)}:\d+\b")

    def __call__(self, value: str, volumes: Sequence[Mount]) -> str:
        return _host_path(self._router_re.sub(self.endpoint, value), volumes)


def _service_process(
    spec: ComposeSpec,
    n: str,
    chosen: set[str],
    local: _Localizer,
    mrc: Sequence[str],
    environ: Mapping[str, str],
    credentials: tuple[str, str] | None,
) -> ProcessSpec:
    """The process of service `n`, connected to the embedded router."""
    s = spec.services[n]
    head = [*mrc] if s.entrypoint in (None, ("mrc",)) else list(s.entrypoint or ())
    argv = (*head, *(local(a, s.volumes) for a in s.command))
    # The shell's MRC_* settings reach a service only where its `environment` says.
    env = child_env(
        {
            **{k: local(v, s.volumes) for k, v in s.environment.items()},
            "MRC_CONNECT": local.endpoint,
        },
        base=environ,
    )
    if credentials is not None:
        env["MRC_USER"], env["MRC_PASSWORD"] = credentials
    return ProcessSpec(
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
        mkdirs=tuple(m.source for m in s.volumes if not m.read_only and not m.source.exists()),
        stdin_open=s.stdin_open,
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
