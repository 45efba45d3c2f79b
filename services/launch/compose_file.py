"""The compose file as a pydantic model, parsed into a ComposeSpec; load_compose reads the file."""

from __future__ import annotations

import os
import re
import shlex
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import UnionType
from typing import Annotated, Any, TypeVar, Union, get_args, get_origin

import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    PlainValidator,
    Tag,
    ValidationError,
    model_validator,
)
from pydantic_core import ErrorDetails, PydanticCustomError

from schemas.errors import ConfigError
from schemas.topics import DEFAULT_ROBOT
from services.launch.interpolation import VARIABLE_NAME, compose_variables, interpolate_tree
from services.launch.plan import (
    DEFAULT_KILL_TIMEOUT,
    DEFAULT_READY_TIMEOUT,
    DEFAULT_STOP_TIMEOUT,
    Backoff,
    ComposeSpec,
    Mount,
    Readiness,
    RestartPolicy,
    ServiceSpec,
    start_order,
    stop_order,
)

T = TypeVar("T")
_DURATION = re.compile(r"(\d+(?:\.\d+)?)(us|ms|s|m|h)")
_UNIT_S = {"us": 1e-6, "ms": 1e-3, "s": 1.0, "m": 60.0, "h": 3600.0}
_BACKOFF = Backoff()
# Tags of the list-or-mapping unions: in pydantic's error loc, not in the key path.
_MAPPING, _LIST = "<mapping>", "<list>"
_CONDITIONS = ("service_started", "service_healthy")


# ---------------------------------------------------------------- value checks


def _bad(reason: str) -> PydanticCustomError:
    return PydanticCustomError("compose", reason)


def _got(value: Any) -> str:
    return "nothing" if value is None else type(value).__name__


def _string(value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, str | int | float):
        raise _bad(f"expected a string, got {type(value).__name__}")
    text = str(value)
    if not text:
        raise _bad("must not be empty")
    return text


def _opt_string(value: Any) -> str | None:
    return None if value is None else _string(value)


def _regex(value: Any) -> str | None:
    text = _opt_string(value)
    if text is not None:
        try:
            re.compile(text)
        except re.error as exc:
            raise _bad(f"not a regular expression: {exc}") from exc
    return text


def _seconds(value: Any) -> float:
    if isinstance(value, bool):
        raise _bad("expected a duration, got a boolean")
    if isinstance(value, int | float):
        seconds = float(value)
    elif isinstance(value, str):
        text = value.strip()
        try:
            seconds = float(text)
        except ValueError:
            parts = _DURATION.findall(text)
            if not parts or "".join(a + b for a, b in parts) != text:
                raise _bad(f"not a duration: {value!r} (e.g. 10, 10s, 1m30s, 500ms)") from None
            seconds = sum(float(a) * _UNIT_S[b] for a, b in parts)
    else:
        raise _bad(f"expected a duration, got {type(value).__name__}")
    if not seconds > 0.0 or seconds == float("inf"):
        raise _bad(f"must be a positive, finite duration, got {value!r}")
    return seconds


def _restart(value: Any) -> RestartPolicy:
    """`no` (YAML may read it as false), `on-failure[:N]`, `always`, `unless-stopped`."""
    if value is False or value is None:
        return RestartPolicy("no")
    if not isinstance(value, str):
        raise _bad(f"expected a string, got {type(value).__name__}")
    kind, _, count = value.strip().partition(":")
    if kind == "on-failure":
        if not count:
            return RestartPolicy("on-failure")
        if not count.isdigit():
            raise _bad(f"on-failure:N needs a whole number, got {count!r}")
        return RestartPolicy("on-failure", int(count))
    if count:
        raise _bad(f"only on-failure takes a count, got {value!r}")
    if kind == "no":
        return RestartPolicy("no")
    if kind == "always":
        return RestartPolicy("always")
    if kind == "unless-stopped":
        return RestartPolicy("unless-stopped")
    raise _bad(f"unknown policy {value!r} (use no, on-failure[:N], always, unless-stopped)")


def _split(value: Any) -> Any:
    """A command string split as a shell would; a list is left for its items' check."""
    if isinstance(value, str):
        try:
            return shlex.split(value)
        except ValueError as exc:
            raise _bad(f"cannot split {value!r}: {exc}") from exc
    if not isinstance(value, list):
        raise _bad(f"expected a list of strings or a string, got {type(value).__name__}")
    return value


def _word(value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, str | int | float):
        raise _bad(f"expected a string, got {type(value).__name__}")
    return str(value)


def _variable(value: Any) -> str:
    name = str(value)
    if VARIABLE_NAME.fullmatch(name) is None:
        raise _bad("not a valid variable name")
    return name


def _env_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str | int | float):
        return str(value)
    raise _bad(f"expected a string, got {type(value).__name__}")


def _env_item(value: Any) -> tuple[str, str | None]:
    """`KEY=VALUE`, or `KEY` alone (None: taken from the variables, if set)."""
    if not isinstance(value, str):
        raise _bad("expected a KEY=VALUE string")
    key, sep, text = value.partition("=")
    if VARIABLE_NAME.fullmatch(key) is None:
        raise _bad(f"not a valid variable name: {key!r}")
    return key, text if sep else None


def _condition(value: Any) -> str:
    if value not in _CONDITIONS:
        raise _bad(
            f"condition {value!r} is not supported by mrc up "
            "(service_started or service_healthy; both wait for readiness)"
        )
    return str(value)


def _volume(value: Any) -> Any:
    """The short form `SOURCE:TARGET[:MODE]` as the long one; a source that is no path
    (`.`, `/`, `~`) names a volume."""
    if isinstance(value, dict):
        return value
    if not isinstance(value, str):
        raise _bad(f"expected a string or a mapping, got {type(value).__name__}")
    parts = value.split(":")
    if len(parts) < 2 or len(parts) > 3 or not parts[0] or not parts[1]:
        raise _bad(f"expected SOURCE:TARGET[:MODE], got {value!r}")
    bind = parts[0].startswith((".", "/", "~"))
    read_only = len(parts) == 3 and "ro" in parts[2].split(",")
    return {
        "type": "bind" if bind else "volume",
        "source": parts[0],
        "target": parts[1],
        "read_only": read_only,
    }


def _or_empty(value: Any) -> Any:
    return value or {}


def _form(value: Any) -> str | None:
    return _MAPPING if isinstance(value, dict) else _LIST if isinstance(value, list) else None


def _list_or_mapping(message: str) -> Discriminator:
    return Discriminator(_form, custom_error_type="compose_form", custom_error_message=message)


Name = Annotated[str, BeforeValidator(_string)]
OptName = Annotated[str | None, BeforeValidator(_opt_string)]
Seconds = Annotated[float, BeforeValidator(_seconds)]
# None only when the key is absent (then a default applies); a null is refused like "abc".
SecondsIfGiven = Annotated[float | None, BeforeValidator(_seconds)]
Argv = Annotated[tuple[Annotated[str, BeforeValidator(_word)], ...], BeforeValidator(_split)]
# `{KEY: value}` or `[KEY=value]`; a KEY without a value (None) passes the variable through.
Environment = Annotated[
    Annotated[
        dict[
            Annotated[str, BeforeValidator(_variable)],
            Annotated[str, BeforeValidator(_env_value)] | None,
        ],
        Tag(_MAPPING),
    ]
    | Annotated[list[Annotated[tuple[str, str | None], BeforeValidator(_env_item)]], Tag(_LIST)],
    _list_or_mapping("expected a mapping or a list"),
]


class _Strict(BaseModel):
    # A misspelt key would otherwise be dropped without a word.
    model_config = ConfigDict(extra="forbid", frozen=True)


class _Extensible(_Strict):
    """Compose ignores `x-` keys (YAML anchors live there); `x-mrc` is the one mrc reads."""

    @model_validator(mode="before")
    @classmethod
    def _drop_extensions(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        return {
            k: v
            for k, v in data.items()
            if not (isinstance(k, str) and k.startswith("x-")) or k == "x-mrc"
        }


class DependsOn(_Strict):
    """The long form of a dependency: `{name: {condition: ...}}`."""

    condition: Annotated[str, BeforeValidator(_condition)] = "service_started"
    restart: Any = None  # docker's
    required: Any = None  # docker's


DependsOnField = Annotated[
    Annotated[list[Name], Tag(_LIST)] | Annotated[dict[Name, DependsOn], Tag(_MAPPING)],
    _list_or_mapping("expected a list or a mapping"),
]


class Volume(_Strict):
    """A `volumes:` entry in compose's long form; only binds mean anything to a local run."""

    type: str = "volume"
    source: OptName = None
    target: OptName = None
    read_only: bool = False
    bind: Any = None  # docker's, as are the rest
    volume: Any = None
    tmpfs: Any = None
    image: Any = None
    consistency: Any = None

    @model_validator(mode="after")
    def _bind_paths(self) -> Volume:
        if self.type == "bind":
            if self.source is None or self.target is None:
                raise _bad("a bind mount needs a source and a target")
            if not self.target.startswith("/"):
                raise _bad(f"target {self.target!r} must be an absolute path")
        return self

    def mount(self, base_dir: Path) -> Mount | None:
        """The bind mount, its source resolved from `base_dir`; None for a volume (a local run
        has no volume store to map it to)."""
        if self.type != "bind" or self.source is None or self.target is None:
            return None
        source = (base_dir / Path(self.source).expanduser()).resolve()
        return Mount(source, self.target.rstrip("/") or "/", self.read_only)


class Service(_Extensible):
    """A compose service: the keys mrc up reads, then docker's, accepted and left alone."""

    command: Argv = ()
    entrypoint: Argv | None = None
    environment: Environment | None = None
    depends_on: DependsOnField | None = None
    restart: Annotated[RestartPolicy, PlainValidator(_restart)] = RestartPolicy()
    stop_grace_period: SecondsIfGiven = None
    volumes: list[Annotated[Volume, BeforeValidator(_volume)]] | None = None
    stdin_open: bool = False
    # Docker's alone: a local run has no image, network or container to apply them to.
    image: Any = None
    build: Any = None
    container_name: Any = None
    hostname: Any = None
    ports: Any = None
    expose: Any = None
    networks: Any = None
    network_mode: Any = None
    extra_hosts: Any = None
    cap_add: Any = None
    cap_drop: Any = None
    privileged: Any = None
    security_opt: Any = None
    devices: Any = None
    tty: Any = None
    init: Any = None
    user: Any = None
    working_dir: Any = None
    env_file: Any = None
    labels: Any = None
    logging: Any = None
    healthcheck: Any = None
    deploy: Any = None
    profiles: Any = None
    platform: Any = None
    pull_policy: Any = None
    stop_signal: Any = None
    ulimits: Any = None
    shm_size: Any = None
    ipc: Any = None
    pid: Any = None
    sysctls: Any = None
    tmpfs: Any = None
    read_only: Any = None
    group_add: Any = None
    mem_limit: Any = None
    cpus: Any = None
    runtime: Any = None
    secrets: Any = None
    configs: Any = None


class XService(_Strict):
    """`x-mrc.services.<name>`: when the service counts as ready."""

    alive: OptName = None
    ready_line: Annotated[str | None, BeforeValidator(_regex)] = None
    ready_timeout: SecondsIfGiven = None


class XSecure(_Strict):
    """`x-mrc.secure`: what `mrc up --secure` logs in with."""

    router_config: OptName = None
    env_file: OptName = None
    users: Annotated[dict[str, Name], BeforeValidator(_or_empty)] = Field(default_factory=dict)
    watcher: OptName = None


class XBackoff(_Strict):
    """`x-mrc.backoff`: restart delays."""

    initial: Seconds = _BACKOFF.initial
    maximum: Seconds = Field(_BACKOFF.maximum, alias="max")
    reset: Seconds = _BACKOFF.reset


class XMrc(_Strict):
    """`x-mrc`: what `mrc up` needs beyond compose."""

    router: Name = "router"
    robot: Name = DEFAULT_ROBOT
    ready_timeout: Seconds = DEFAULT_READY_TIMEOUT
    stop_timeout: Seconds = DEFAULT_STOP_TIMEOUT
    kill_timeout: Seconds = DEFAULT_KILL_TIMEOUT
    stop_order: list[Name] | None = None
    backoff: XBackoff | None = None
    secure: Annotated[XSecure, BeforeValidator(_or_empty)] = Field(default_factory=XSecure)
    services: Annotated[
        dict[str, Annotated[XService, BeforeValidator(_or_empty)]], BeforeValidator(_or_empty)
    ] = Field(default_factory=dict)


def _some(services: dict[str, Service]) -> dict[str, Service]:
    if not services:
        raise _bad("no services")
    return services


class ComposeFile(_Extensible):
    """A compose file as mrc up reads it."""

    # Required, and a missing one says so as a null one does: "expected a mapping".
    services: Annotated[dict[str, Service], AfterValidator(_some)] = Field(
        None, validate_default=True
    )
    x_mrc: Annotated[XMrc, BeforeValidator(_or_empty)] = Field(default_factory=XMrc, alias="x-mrc")
    name: Any = None  # docker's, as are the rest
    version: Any = None
    networks: Any = None
    volumes: Any = None
    configs: Any = None
    secrets: Any = None


# ---------------------------------------------------------------- parsing


def load_compose(path: Path, variables: Mapping[str, str] | None = None) -> ComposeSpec:
    """Read and parse the compose file at `path` (without `variables`: compose_variables',
    which reads the `.env` beside it); errors name the file and the key."""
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
    if not isinstance(data, dict):
        raise ConfigError(source, "<root>", f"expected a mapping, got {_got(data)}")
    data = interpolate_tree(data, variables, source, "")
    try:
        file = ComposeFile.model_validate(data)
    except ValidationError as err:
        raise _config_error(err.errors(include_url=False)[0], source) from err
    x = file.x_mrc
    for name in x.services:
        if name not in file.services:
            raise ConfigError(source, f"x-mrc.services.{name}", "names no service of the file")
    parsed = {
        name: _service_spec(name, svc, x, variables, base_dir)
        for name, svc in file.services.items()
    }
    for name, s in parsed.items():
        for dep in s.depends_on:
            if dep not in parsed:
                raise ConfigError(source, f"services.{name}.depends_on", f"unknown service '{dep}'")
            if dep == name:
                raise ConfigError(
                    source, f"services.{name}.depends_on", "a service cannot depend on itself"
                )
    order = start_order({n: s.depends_on for n, s in parsed.items()}, source)
    stop = stop_order(x.stop_order, order, x.router, source)
    for name in x.secure.users:
        if name not in parsed:
            raise ConfigError(source, f"x-mrc.secure.users.{name}", "names no service of the file")
    secure, b = x.secure, x.backoff
    return ComposeSpec(
        source=source,
        base_dir=base_dir,
        services={n: parsed[n] for n in order},
        router=x.router,
        stop_order=stop,
        kill_timeout=x.kill_timeout,
        backoff=_BACKOFF if b is None else Backoff(b.initial, b.maximum, b.reset),
        secure_router_config=(
            None if secure.router_config is None else base_dir / secure.router_config
        ),
        robot=x.robot,
        secure_env_file=None if secure.env_file is None else base_dir / secure.env_file,
        secure_users=dict(secure.users),
        secure_watcher=secure.watcher,
    )


def _service_spec(
    name: str, svc: Service, x: XMrc, variables: Mapping[str, str], base_dir: Path
) -> ServiceSpec:
    xs = x.services.get(name, XService())
    pairs = svc.environment.items() if isinstance(svc.environment, dict) else svc.environment
    # A key without a value passes the variable through, if it is set.
    env = {
        k: variables[k] if v is None else v
        for k, v in pairs or ()
        if v is not None or k in variables
    }
    return ServiceSpec(
        name=name,
        command=svc.command,
        entrypoint=svc.entrypoint,
        environment=env,
        depends_on=tuple(svc.depends_on or ()),
        restart=svc.restart,
        readiness=Readiness(
            alive=xs.alive,
            line=xs.ready_line,
            timeout=x.ready_timeout if xs.ready_timeout is None else xs.ready_timeout,
        ),
        stop_timeout=x.stop_timeout if svc.stop_grace_period is None else svc.stop_grace_period,
        volumes=tuple(m for v in svc.volumes or () if (m := v.mount(base_dir)) is not None),
        robot=env.get("MRC_ROBOT", x.robot),
        stdin_open=svc.stdin_open,
    )


def parse_restart(value: Any, source: str, where: str) -> RestartPolicy:
    """`no` (YAML may read it as false), `on-failure[:N]`, `always`, `unless-stopped`."""
    return _checked(_restart, value, source, where)


def parse_duration(value: Any, source: str, where: str) -> float:
    """Seconds from a number or a compose duration string (`10s`, `1m30s`, `500ms`)."""
    return _checked(_seconds, value, source, where)


def _checked(check: Callable[[Any], T], value: Any, source: str, where: str) -> T:
    try:
        return check(value)
    except PydanticCustomError as err:
        raise ConfigError(source, where, err.message()) from err


# ---------------------------------------------------------------- errors


def _config_error(error: ErrorDetails, source: str) -> ConfigError:
    """A pydantic error as a ConfigError naming the key path (`services.a.command[1]`)."""
    kind, loc, value = error["type"], error["loc"], error.get("input")
    reason = error["msg"]
    if kind == "invalid_key":  # of a model: the key ends `loc`
        loc, reason = loc[:-1], f"keys must be strings, got {value!r}"
    elif kind == "string_type" and loc[-1:] == ("[key]",):  # of a dict: (key, "[key]")
        loc, reason = loc[:-2], f"keys must be strings, got {value!r}"
    elif kind == "extra_forbidden":
        reason = f"unknown key (known: {', '.join(sorted(_known_keys(loc[:-1])))})"
    elif kind in ("model_type", "dict_type"):
        reason = f"expected a mapping, got {_got(value)}"
    elif kind in ("list_type", "tuple_type"):
        reason = f"expected a list, got {_got(value)}"
    elif kind == "compose_form":
        reason = f"{reason}, got {_got(value)}"
    elif kind == "string_type":
        reason = f"expected a string, got {_got(value)}"
    path = ""
    for part in loc:
        if part in (_MAPPING, _LIST, "[key]"):
            continue
        path += f"[{part}]" if isinstance(part, int) else f".{part}" if path else part
    return ConfigError(source, path or "<root>", reason)


def _known_keys(loc: Sequence[int | str]) -> list[str]:
    """The keys of the model at `loc` of a ComposeFile (none if no model is there)."""
    node: Any = ComposeFile
    for part in loc:
        node = _unwrap(node)
        args = get_args(node)
        if isinstance(node, type) and issubclass(node, BaseModel):
            fields = node.model_fields.items()
            node = next((f.annotation for n, f in fields if (f.alias or n) == part), None)
        elif get_origin(node) in (Union, UnionType):  # a tagged one: the tag is in `loc`
            node = next((a for a in args if Tag(str(part)) in get_args(a)[1:]), None)
        elif get_origin(node) is dict:
            node = args[1]
        elif get_origin(node) in (list, tuple):
            node = args[0]
        else:
            return []
    node = _unwrap(node)
    if isinstance(node, type) and issubclass(node, BaseModel):
        return [f.alias or n for n, f in node.model_fields.items()]
    return []


def _unwrap(tp: Any) -> Any:
    """`tp` without Annotated's metadata and without `| None`."""
    while True:
        if get_origin(tp) is Annotated:
            tp = get_args(tp)[0]
            continue
        if get_origin(tp) in (Union, UnionType):
            members = [a for a in get_args(tp) if a is not type(None)]
            if len(members) == 1:
                tp = members[0]
                continue
        return tp
