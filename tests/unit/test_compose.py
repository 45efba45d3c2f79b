"""Compose parsing for `mrc up`: interpolation, commands, restart policies, order, bad files."""

from __future__ import annotations

import io
import textwrap
from pathlib import Path

import pytest
import yaml

from schemas.errors import ConfigError
from services.launch import (
    Backoff,
    ComposeSpec,
    PrefixedOutput,
    RestartPolicy,
    compose_variables,
    interpolate,
    load_compose,
    parse_compose,
    parse_restart,
    plan_launch,
    start_order,
)
from services.launch.compose_file import parse_duration
from services.launch.interpolation import read_env_file

REPO = Path(__file__).resolve().parents[2]
A = "\nservices: {a: {}}"  # a file's one service, after an x-mrc line
MRC = ("/venv/bin/mrc",)
EP = "tcp/127.0.0.1:40001"


def write(tmp_path: Path, text: str, name: str = "compose.yaml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def spec_of(
    text: str, variables: dict[str, str] | None = None, base: Path = Path("/base")
) -> ComposeSpec:
    return parse_compose(yaml.safe_load(textwrap.dedent(text)), "c.yaml", variables or {}, base)


# ------------------------------------------------------------------ interpolation


@pytest.mark.parametrize(
    ("text", "variables", "expected"),
    [
        ("${X:-d}", {}, "d"),
        ("${X:-d}", {"X": ""}, "d"),
        ("${X:-d}", {"X": "v"}, "v"),
        ("${X-d}", {"X": ""}, ""),  # without the colon only unset counts
        ("${X-d}", {}, "d"),
        ("${X}", {}, ""),
        ("$X/y", {"X": "a"}, "a/y"),
        ("a$$b", {"X": "a"}, "a$b"),
        ("$$X", {"X": "a"}, "$X"),
        ("${X:+alt}", {"X": "v"}, "alt"),
        ("${X:+alt}", {"X": ""}, ""),
        ("${X+alt}", {"X": ""}, "alt"),
        ("operator:${N:-${M:-1}}", {}, "operator:1"),
        ("operator:${N:-${M:-1}}", {"M": "7"}, "operator:7"),
        ("operator:${N:-${M:-1}}", {"N": "3", "M": "7"}, "operator:3"),
        ("tcp/${HOST:-router}:${PORT:-7447}", {"PORT": "1"}, "tcp/router:1"),
        ("100$", {}, "100$"),
    ],
)
def test_interpolate(text: str, variables: dict[str, str], expected: str) -> None:
    assert interpolate(text, variables, "c.yaml", "f") == expected


@pytest.mark.parametrize(
    ("text", "variables", "needle"),
    [
        ("${X:?set X please}", {}, "required variable X: set X please"),
        ("${X:?}", {"X": ""}, "required variable X: not set"),
        ("${X", {}, "unclosed"),
        ("${1X}", {}, "invalid interpolation"),
        ("${X*y}", {}, "invalid interpolation"),
    ],
)
def test_interpolate_errors_name_the_field(
    text: str, variables: dict[str, str], needle: str
) -> None:
    with pytest.raises(ConfigError, match=r"services\.a\.command") as err:
        interpolate(text, variables, "c.yaml", "services.a.command")
    assert needle in str(err.value)
    assert str(err.value).startswith("c.yaml:")


def test_interpolation_reaches_commands_environment_and_x_mrc() -> None:
    spec = spec_of(
        """
        x-mrc:
          ready_timeout: ${T:-7}
          services: {a: {alive: "${ALIVE:-sim}"}}
        services:
          a:
            command: [simulator, --course, "${COURSE:-corridor}"]
            environment: {MRC_ROBOT: "${R:-r9}"}
        """,
        {"COURSE": "obstacles"},
    )
    a = spec.services["a"]
    assert a.command == ("simulator", "--course", "obstacles")
    assert a.environment == {"MRC_ROBOT": "r9"}
    assert a.robot == "r9"
    assert a.readiness.alive == "sim"
    assert a.readiness.timeout == 7.0


def test_required_variable_error_names_the_service_field() -> None:
    with pytest.raises(ConfigError) as err:
        spec_of("services: {a: {command: [stick, --source, '${SRC:?choose a source}']}}")
    assert err.value.field == "services.a.command[2]"
    assert "choose a source" in str(err.value)


def test_variables_dotenv_then_environment_then_overrides(tmp_path: Path) -> None:
    path = write(tmp_path, "services: {a: {command: [x]}}")
    (tmp_path / ".env").write_text(
        "# comment\nA=from-dotenv\nB='quoted'\nexport C=c1\n\nD=from-dotenv\n"
    )
    v = compose_variables(path, {"D": "from-env", "E": "e"}, {"E": "from-override"})
    assert v["A"] == "from-dotenv"
    assert v["B"] == "quoted"
    assert v["C"] == "c1"
    assert v["D"] == "from-env"
    assert v["E"] == "from-override"


def test_bad_env_file_line_is_named(tmp_path: Path) -> None:
    p = tmp_path / ".env"
    p.write_text("A=1\nnot a pair\n")
    with pytest.raises(ConfigError, match="line 2"):
        read_env_file(p)


# ------------------------------------------------------------------ commands, environment


def test_list_and_string_commands() -> None:
    spec = spec_of(
        """
        services:
          a: {command: [controller, --condition, a2, 3]}
          b: {command: "stick --source 'script:my file.csv'"}
          c: {}
          d: {entrypoint: [/usr/bin/python3, -c], command: ["print(1)"]}
        """
    )
    assert spec.services["a"].command == ("controller", "--condition", "a2", "3")
    assert spec.services["b"].command == ("stick", "--source", "script:my file.csv")
    assert spec.services["c"].command == ()
    assert spec.services["a"].entrypoint is None
    assert spec.services["d"].entrypoint == ("/usr/bin/python3", "-c")


def test_environment_mapping_and_list_forms_pass_unset_keys_through() -> None:
    spec = spec_of(
        """
        services:
          a:
            environment: {A: 1, B: true, C: text, USER_SET:, USER_UNSET:}
          b:
            environment: [A=1, "B=x=y", USER_SET, USER_UNSET]
        """,
        {"USER_SET": "alice"},
    )
    assert spec.services["a"].environment == {
        "A": "1",
        "B": "true",
        "C": "text",
        "USER_SET": "alice",
    }
    assert spec.services["b"].environment == {"A": "1", "B": "x=y", "USER_SET": "alice"}


# ------------------------------------------------------------------ restart policies


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        ("no", RestartPolicy("no")),
        (False, RestartPolicy("no")),  # YAML 1.1 reads an unquoted `no` as false
        ("always", RestartPolicy("always")),
        ("unless-stopped", RestartPolicy("unless-stopped")),
        ("on-failure", RestartPolicy("on-failure")),
        ("on-failure:3", RestartPolicy("on-failure", 3)),
    ],
)
def test_restart_policies(value: object, expected: RestartPolicy) -> None:
    assert parse_restart(value, "c.yaml", "services.a.restart") == expected


@pytest.mark.parametrize("value", ["sometimes", "on-failure:x", "always:2", 3, ["no"]])
def test_bad_restart_policy_named(value: object) -> None:
    with pytest.raises(ConfigError, match=r"c\.yaml: field 'services\.a\.restart'"):
        parse_restart(value, "c.yaml", "services.a.restart")


def test_unquoted_no_in_a_file() -> None:
    spec = spec_of("services: {a: {restart: no}, b: {restart: on-failure:2}}")
    assert spec.services["a"].restart == RestartPolicy("no")
    assert spec.services["b"].restart == RestartPolicy("on-failure", 2)


@pytest.mark.parametrize(
    ("policy", "code", "restarts", "expected"),
    [
        (RestartPolicy("no"), 1, 0, False),
        (RestartPolicy("on-failure"), 0, 0, False),
        (RestartPolicy("on-failure"), 1, 100, True),
        (RestartPolicy("on-failure", 2), 1, 1, True),
        (RestartPolicy("on-failure", 2), 1, 2, False),
        (RestartPolicy("on-failure", 2), -9, 0, True),  # killed by a signal is a failure
        (RestartPolicy("always"), 0, 5, True),
        (RestartPolicy("unless-stopped"), 0, 5, True),
    ],
)
def test_should_restart(policy: RestartPolicy, code: int, restarts: int, expected: bool) -> None:
    assert policy.should_restart(code, restarts) is expected


def test_backoff_doubles_up_to_the_maximum() -> None:
    b = Backoff(initial=0.5, maximum=3.0)
    assert [b.delay(k) for k in range(5)] == [0.5, 1.0, 2.0, 3.0, 3.0]
    assert b.delay(10_000) == 3.0


def test_backoff_from_x_mrc() -> None:
    spec = spec_of("x-mrc: {backoff: {initial: 100ms, max: 2s}}" + A)
    assert spec.backoff == Backoff(initial=0.1, maximum=2.0, reset=Backoff().reset)


@pytest.mark.parametrize(
    ("value", "seconds"), [(10, 10.0), ("10", 10.0), ("10s", 10.0), ("1m30s", 90.0), ("500ms", 0.5)]
)
def test_durations(value: object, seconds: float) -> None:
    assert parse_duration(value, "c.yaml", "f") == pytest.approx(seconds)


@pytest.mark.parametrize("value", ["ten", "10x", "-1", 0, True, "1m30"])
def test_bad_durations(value: object) -> None:
    with pytest.raises(ConfigError, match="field 'f'"):
        parse_duration(value, "c.yaml", "f")


def test_stop_grace_period_is_the_sigint_deadline() -> None:
    spec = spec_of("x-mrc: {stop_timeout: 4}\nservices: {a: {stop_grace_period: 1m}, b: {}}")
    assert spec.services["a"].stop_timeout == 60.0
    assert spec.services["b"].stop_timeout == 4.0


# ------------------------------------------------------------------ dependency order


def test_start_order_dependencies_first_otherwise_file_order() -> None:
    deps = {"stick": ["controller"], "controller": ["sim", "router"], "sim": ["router"],
            "router": [], "rec": ["router"]}  # fmt: skip
    order = start_order(deps, "c.yaml")
    assert order == ("router", "sim", "controller", "stick", "rec")
    for name, ds in deps.items():
        assert all(order.index(d) < order.index(name) for d in ds)


def test_compose_services_come_in_start_order_and_stop_in_reverse() -> None:
    spec = spec_of(
        """
        services:
          stick: {depends_on: [controller]}
          controller: {depends_on: {simulator: {condition: service_started}}}
          simulator: {depends_on: [router]}
          router: {}
        """
    )
    assert list(spec.services) == ["router", "simulator", "controller", "stick"]
    assert spec.services["controller"].depends_on == ("simulator",)
    assert spec.stop_order == ("stick", "controller", "simulator")  # router not in it


def test_explicit_stop_order_goes_first() -> None:
    spec = spec_of(
        """
        x-mrc: {stop_order: [b]}
        services: {router: {}, a: {depends_on: [router]}, b: {depends_on: [a]}, c: {}}
        """
    )
    assert spec.stop_order == ("b", "c", "a")


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        (
            "services: {a: {depends_on: [b]}, b: {depends_on: [c]}, c: {depends_on: [a]}}",
            "dependency cycle: a -> b -> c -> a",
        ),
        ("services: {a: {depends_on: [a]}}", "cannot depend on itself"),
        ("services: {a: {depends_on: [ghost]}}", "unknown service 'ghost'"),
        (
            "services: {a: {depends_on: {b: {condition: service_completed_successfully}}}, b: {}}",
            "not supported",
        ),
    ],
)
def test_bad_dependencies_refused(text: str, needle: str) -> None:
    with pytest.raises(ConfigError, match="depends_on") as err:
        spec_of(text)
    assert needle in str(err.value)


# ------------------------------------------------------------------ bad files


@pytest.mark.parametrize(
    ("text", "field", "needle"),
    [
        ("[1, 2]", "<root>", "expected a mapping"),
        ("name: x", "services", "expected a mapping, got nothing"),
        ("services: {}", "services", "no services"),
        ("services: {a: [1]}", "services.a", "expected a mapping"),
        ("services: {a: {command: 3}}", "services.a.command", "list of strings or a string"),
        ("services: {a: {command: [x, {y: 1}]}}", "services.a.command[1]", "expected a string"),
        ("services: {a: {command: 'x \"unclosed'}}", "services.a.command", "cannot split"),
        ("services: {a: {environment: 3}}", "services.a.environment", "mapping or a list"),
        ("services: {a: {environment: [3]}}", "services.a.environment[0]", "KEY=VALUE"),
        ("services: {a: {volumes: [nocolon]}}", "services.a.volumes[0]", "SOURCE:TARGET"),
        ("services: {a: {volumes: ['./x:rel']}}", "services.a.volumes[0]", "absolute"),
        ("x-mrc: {turbo: 1}" + A, "x-mrc.turbo", "unknown key"),
        ("x-mrc: {services: {b: {}}}" + A, "x-mrc.services.b", "names no service"),
        ("x-mrc: {services: {a: {alive: [x]}}}" + A, "x-mrc.services.a.alive", "string"),
        ("x-mrc: {services: {a: {ready_line: '('}}}" + A, "x-mrc.services.a.ready_line", "regular"),
        ("x-mrc: {services: {a: {ready: 1}}}" + A, "x-mrc.services.a.ready", "unknown key"),
        ("x-mrc: {ready_timeout: -1}" + A, "x-mrc.ready_timeout", "positive"),
        ("x-mrc: {stop_order: [ghost]}" + A, "x-mrc.stop_order[0]", "unknown service"),
        ("x-mrc: {stop_order: [router]}\nservices: {router: {}}", "x-mrc.stop_order[0]", "router"),
        ("x-mrc: {backoff: {slow: 1}}" + A, "x-mrc.backoff.slow", "unknown key"),
    ],
)
def test_bad_file_names_the_field(text: str, field: str, needle: str) -> None:
    with pytest.raises(ConfigError) as err:
        spec_of(text)
    assert err.value.field == field
    assert needle in str(err.value)
    assert str(err.value).startswith("c.yaml: field")


def test_bad_yaml_and_missing_file_name_the_file(tmp_path: Path) -> None:
    bad = write(tmp_path, "services: {a: [\n")
    with pytest.raises(ConfigError, match=r"compose\.yaml: field '<syntax>'"):
        load_compose(bad, {})
    with pytest.raises(ConfigError, match=r"nope\.yaml: field '<file>': cannot read"):
        load_compose(tmp_path / "nope.yaml", {})


@pytest.mark.parametrize(
    ("text", "field", "known"),
    [
        ("turbo: 1\nservices: {controller: {}}", "turbo", "x-mrc"),
        ("services: {controller: {colour: red}}", "services.controller.colour", "command"),
        # Per-service settings live in x-mrc.services.<name>; a service's own x-mrc is refused.
        ("services: {controller: {x-mrc: {ready_timeout: 3}}}", "services.controller.x-mrc", "tty"),
        ("x-mrc: {turbo: 1}\nservices: {controller: {}}", "x-mrc.turbo", "stop_order"),
        (
            "x-mrc: {services: {controller: {ready: 1}}}\nservices: {controller: {}}",
            "x-mrc.services.controller.ready",
            "ready_timeout",
        ),
        ("x-mrc: {secure: {colour: red}}\nservices: {a: {}}", "x-mrc.secure.colour", "watcher"),
        ("x-mrc: {backoff: {maximum: 1}}\nservices: {a: {}}", "x-mrc.backoff.maximum", "max"),
        (
            "services: {a: {depends_on: {b: {cond: x}}}, b: {}}",
            "services.a.depends_on.b.cond",
            "condition",
        ),
        (
            "services: {a: {volumes: [{type: bind, source: ., target: /x, mode: ro}]}}",
            "services.a.volumes[0].mode",
            "read_only",
        ),
    ],
)
def test_unknown_key_is_refused_with_file_and_key_path(
    tmp_path: Path, text: str, field: str, known: str
) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_compose(path, {})
    assert err.value.field == field
    assert str(err.value).startswith(f"{path}: field '{field}': unknown key (known: ")
    assert known in err.value.reason


@pytest.mark.parametrize(
    ("text", "field", "needle"),
    [
        ("x-mrc: {ready_timeout: abc}" + A, "x-mrc.ready_timeout", "not a duration: 'abc'"),
        (
            "x-mrc: {services: {a: {ready_timeout: abc}}}" + A,
            "x-mrc.services.a.ready_timeout",
            "not a duration: 'abc'",
        ),
        (
            "x-mrc: {services: {a: {ready_timeout: null}}}" + A,
            "x-mrc.services.a.ready_timeout",
            "expected a duration",
        ),
        ("services: {a: {stop_grace_period: [1]}}", "services.a.stop_grace_period", "duration"),
        ("x-mrc: {router: [r]}" + A, "x-mrc.router", "expected a string, got list"),
        ("x-mrc: {secure: [1]}" + A, "x-mrc.secure", "expected a mapping, got list"),
        ("x-mrc: {stop_order: a}" + A, "x-mrc.stop_order", "expected a list, got str"),
        ("services: {a: {environment: {A: {b: 1}}}}", "services.a.environment.A", "string"),
        ("services: {a: {environment: {1A: x}}}", "services.a.environment.1A", "variable name"),
        ("services: {a: {depends_on: 3}}", "services.a.depends_on", "a list or a mapping, got int"),
        ("services: {a: {depends_on: [[b]]}, b: {}}", "services.a.depends_on[0]", "string"),
        ("services: {a: {stdin_open: maybe}}", "services.a.stdin_open", "boolean"),
        ("services: {a: {volumes: [{type: bind, target: /x}]}}", "services.a.volumes[0]", "source"),
        ("services: {1: {}}", "services", "keys must be strings, got 1"),
    ],
)
def test_wrong_type_names_file_and_key_path(
    tmp_path: Path, text: str, field: str, needle: str
) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_compose(path, {})
    assert err.value.field == field
    assert str(err.value).startswith(f"{path}: field '{field}': ")
    assert needle in err.value.reason


def test_x_extension_keys_are_left_alone() -> None:
    spec = spec_of(
        """
        x-anchor: &env {A: "1"}
        name: demo
        services:
          a: {environment: *env, x-note: for humans, image: mrc, ports: ["1:1"]}
        """
    )
    assert spec.services["a"].environment == {"A": "1"}


# ------------------------------------------------------------------ planning the local run


def test_plan_replaces_router_and_rewrites_endpoints_and_mounts(tmp_path: Path) -> None:
    (tmp_path / "mrc.toml").write_text("")
    path = write(
        tmp_path,
        """
        x-mrc: {services: {rec: {alive: recorder}}}
        services:
          router:
            command: [router, --listen, tcp/0.0.0.0:7447]
            restart: unless-stopped
          rec:
            command: [record, --out, /data/runs, -e, tcp/router:7447, --log=/data/runs/x.log]
            environment:
              MRC_CONNECT: tcp/router:7447
              MRC_CONFIG: /etc/mrc/mrc.toml
              OTHER: tls/router:7448
            volumes: [./mrc.toml:/etc/mrc/mrc.toml:ro, ./runs:/data/runs]
            restart: on-failure:2
        """,
    )
    plan = plan_launch(load_compose(path, {}), EP, mrc=MRC, environ={"HOME": "/h"})
    assert [p.name for p in plan.processes] == ["router", "rec"]
    router = plan.process("router")
    assert router.argv == (*MRC, "router", "--listen", EP)
    assert router.readiness.line is not None
    assert router.restart == RestartPolicy("unless-stopped")
    rec = plan.process("rec")
    runs = str(tmp_path.resolve() / "runs")
    assert rec.argv == (*MRC, "record", "--out", runs, "-e", EP, f"--log={runs}/x.log")
    assert rec.env["MRC_CONNECT"] == EP
    assert rec.env["MRC_CONFIG"] == str(tmp_path.resolve() / "mrc.toml")
    assert rec.env["OTHER"] == EP
    assert rec.env["HOME"] == "/h"
    assert rec.env["PYTHONUNBUFFERED"] == "1"
    assert rec.mkdirs == (tmp_path.resolve() / "runs",)
    assert rec.depends_on == ("router",)
    assert rec.restart == RestartPolicy("on-failure", 2)
    assert plan.stop_order == ("rec", "router")


def test_plan_missing_read_only_mount_is_named(tmp_path: Path) -> None:
    path = write(tmp_path, "services: {a: {volumes: ['./gone.toml:/etc/mrc/mrc.toml:ro']}}")
    with pytest.raises(ConfigError, match=r"services\.a\.volumes.*gone\.toml does not exist"):
        plan_launch(load_compose(path, {}), EP, mrc=MRC, environ={})


def test_plan_only_keeps_the_named_services_and_the_router() -> None:
    spec = spec_of(
        """
        services:
          router: {}
          sim: {depends_on: [router]}
          ctl: {depends_on: [sim]}
          stick: {depends_on: [ctl]}
        """
    )
    plan = plan_launch(spec, EP, mrc=MRC, environ={}, only=["stick", "sim"])
    assert [p.name for p in plan.processes] == ["router", "sim", "stick"]
    assert plan.process("stick").depends_on == ("router",)  # ctl is not started
    assert plan.stop_order == ("stick", "sim", "router")
    with pytest.raises(ConfigError, match="--only: no service 'ghost'"):
        plan_launch(spec, EP, mrc=MRC, environ={}, only=["ghost"])


def test_plan_without_a_router_service_still_starts_one() -> None:
    spec = spec_of("services: {a: {entrypoint: /bin/echo, command: hi}}")
    plan = plan_launch(spec, EP, mrc=MRC, environ={}, ready_timeout=3.0)
    assert [p.name for p in plan.processes] == ["router", "a"]
    assert plan.process("a").argv == ("/bin/echo", "hi")
    assert all(p.readiness.timeout == 3.0 for p in plan.processes)
    assert plan.stop_order == ("a", "router")


def test_secure_needs_the_file_to_name_a_router_config(tmp_path: Path) -> None:
    plain = spec_of("services: {a: {}}")
    with pytest.raises(ConfigError, match=r"x-mrc\.secure\.router_config.*--secure"):
        plan_launch(plain, EP, mrc=MRC, environ={}, secure=True)
    named = spec_of("x-mrc: {secure: {router_config: sec.json5}}" + A, base=tmp_path)
    with pytest.raises(ConfigError, match=r"sec\.json5 does not exist"):
        plan_launch(named, EP, mrc=MRC, environ={}, secure=True)
    (tmp_path / "sec.json5").write_text("{}")
    plan = plan_launch(named, EP, mrc=MRC, environ={}, secure=True)
    assert plan.process("router").argv[-2:] == ("--config", str(tmp_path / "sec.json5"))
    # Without --secure the router is the plain one.
    assert "--config" not in plan_launch(named, EP, mrc=MRC, environ={}).process("router").argv


# ------------------------------------------------------------------ the shipped file


def test_shipped_compose_file(tmp_path: Path) -> None:
    cfg = tmp_path / "mrc.toml"
    cfg.write_text("")
    variables = {"MRC_CONFIG_FILE": str(cfg), "MRC_RUNS_DIR": str(tmp_path / "runs"),
                 "MRC_OPERATOR": "4", "MRC_CONDITION": "a2"}  # fmt: skip
    spec = load_compose(REPO / "deploy" / "compose.yaml", variables)
    assert set(spec.services) == {
        "router",
        "recorder",
        "safety",
        "simulator",
        "controller",
        "stick",
        "view",
    }
    assert spec.services["router"].restart == RestartPolicy("unless-stopped")
    for name, s in spec.services.items():
        if name != "router":
            assert s.restart == RestartPolicy("on-failure")
            if name == "view":  # it declares no token it may not (secure: the read-only user)
                assert s.readiness.line is not None
            else:
                services = {"simulator", "controller", "stick", "safety", "recorder"}
                assert s.readiness.alive in services
            assert s.environment["MRC_CONNECT"] == "tcp/router:7447"
    plan = plan_launch(spec, EP, mrc=MRC, environ={})
    assert plan.process("stick").argv == (*MRC, "stick", "--source", "operator:4")
    assert plan.process("controller").argv == (*MRC, "controller", "--condition", "a2")
    assert plan.process("recorder").argv == (*MRC, "record", "--out", str(tmp_path / "runs"))
    assert plan.process("simulator").env["MRC_CONFIG"] == str(cfg)
    assert plan.stop_order[0] == "stick"
    assert plan.stop_order[-1] == "router"
    assert plan.process("view").argv == (*MRC, "view", "--host", "127.0.0.1", "--port", "8765")
    no_view = plan_launch(spec, EP, mrc=MRC, environ={}, skip=("view",))
    assert "view" not in [p.name for p in no_view.processes]
    order = [p.name for p in plan.processes]
    assert order.index("simulator") < order.index("controller") < order.index("stick")
    # Real-time priority: off unless asked, then for every service but the recorder.
    assert plan.process("simulator").env["MRC_RT_PRIORITY"] == "0"
    rt = load_compose(REPO / "deploy" / "compose.yaml", {**variables, "MRC_RT_PRIORITY": "50"})
    assert rt.services["router"].command[-2:] == ("--rt-priority", "50")
    prio = {n: s.environment.get("MRC_RT_PRIORITY") for n, s in rt.services.items()}
    assert prio == {"router": None, "recorder": None, "safety": "50", "stick": "50",
                    "simulator": "50", "controller": "50", "view": None}  # fmt: skip
    embedded = plan_launch(rt, EP, mrc=MRC, environ={}).process("router").argv
    assert embedded == (*MRC, "router", "--listen", EP, "--rt-priority", "50")


# ------------------------------------------------------------------ output


def test_prefixed_output_aligns_names() -> None:
    buf = io.StringIO()
    out = PrefixedOutput(["router", "simulator"], stream=buf, color=False)
    out.emit("router", "ready")
    out.emit("simulator", "tick")
    out.emit("up", "all ready")
    assert buf.getvalue().splitlines() == [
        "router    | ready",
        "simulator | tick",
        "up        | all ready",
    ]


def test_prefixed_output_in_colour_keeps_the_text() -> None:
    buf = io.StringIO()
    PrefixedOutput(["sim"], stream=buf, color=True).emit("sim", "[bold]not markup[/bold]")
    text = buf.getvalue()
    assert "\x1b[" in text
    assert "[bold]not markup[/bold]" in text
