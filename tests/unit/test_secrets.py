"""`mrc secrets` and `mrc up --secure`'s credentials: one password per ACL user, per service."""

from __future__ import annotations

import json
import re
import shutil
import textwrap
from pathlib import Path

import pytest
import yaml
import zenoh
from typer.testing import CliRunner

from mrc_cli import commands  # noqa: F401  (registers the commands)
from mrc_cli.app import app
from mrc_cli.options import bus_settings
from schemas.errors import ConfigError
from services.bus.settings import password_var
from services.launch import load_compose, parse_compose, plan_launch
from services.launch.interpolation import read_env_file
from services.launch.secrets import (
    ENV_FILE,
    PASSWORDS_FILE,
    acl_users,
    make_secrets,
    read_passwords,
)

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "deploy" / "router-secure.json5"
MRC = ("/venv/bin/mrc",)
EP = "tcp/127.0.0.1:40001"


@pytest.fixture
def config(tmp_path: Path) -> Path:
    path = tmp_path / "router-secure.json5"
    shutil.copy(SHIPPED, path)
    return path


def test_users_are_the_acl_subjects_usernames() -> None:
    assert acl_users(SHIPPED) == (
        "controller",
        "stick",
        "simulator",
        "driver",
        "safety",
        "recorder",
        "experiment",
        "monitor",
    )


def test_make_secrets_writes_both_files_privately(config: Path) -> None:
    made = make_secrets(config, config.parent / "secrets")
    passwords = read_passwords(made.passwords)
    assert tuple(passwords) == made.users == made.created
    assert all(re.fullmatch(r"[0-9a-f]{48}", p) for p in passwords.values())
    assert len(set(passwords.values())) == len(passwords)
    env = read_env_file(made.env)
    assert env == {password_var(u): p for u, p in passwords.items()}
    assert password_var("controller") == "MRC_PASSWORD_CONTROLLER"
    for p in (made.passwords, made.env):
        assert p.stat().st_mode & 0o777 == 0o600
    assert made.passwords.parent.stat().st_mode & 0o777 == 0o700


def test_make_secrets_keeps_passwords_unless_rotated(config: Path) -> None:
    out = config.parent / "secrets"
    first = read_passwords(make_secrets(config, out).passwords)
    again = make_secrets(config, out)
    assert read_passwords(again.passwords) == first
    assert again.created == ()
    rotated = read_passwords(make_secrets(config, out, rotate=True).passwords)
    assert set(rotated) == set(first)
    assert all(rotated[u] != first[u] for u in first)


def test_a_new_acl_user_gets_a_password_and_the_rest_are_kept(config: Path) -> None:
    out = config.parent / "secrets"
    first = read_passwords(make_secrets(config, out).passwords)
    config.write_text(
        config.read_text().replace('usernames: ["monitor"]', 'usernames: ["monitor", "viewer"]')
    )
    made = make_secrets(config, out)
    assert made.created == ("viewer",)
    after = read_passwords(made.passwords)
    assert {u: after[u] for u in first} == first


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("{}", "access_control.subjects"),
        (
            "{access_control: {subjects: [{id: 'x', interfaces: ['lo']}]}}",
            "access_control.subjects",
        ),
        (
            "{access_control: {subjects: [{id: 'x', usernames: ['a:b']}]}}",
            "access_control.subjects[0].usernames[0]",
        ),
        ("{not json5", "<file>"),
    ],
)
def test_bad_router_configs_are_named(tmp_path: Path, text: str, field: str) -> None:
    path = tmp_path / "r.json5"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        make_secrets(path, tmp_path / "secrets")
    assert err.value.field == field
    assert err.value.source == str(path)


def test_secrets_command(config: Path) -> None:
    result = CliRunner().invoke(app, ["secrets", "-c", str(config)])
    assert result.exit_code == 0, result.output
    assert "new passwords: controller, stick" in result.output
    assert (config.parent / "secrets" / "passwords.txt").is_file()
    result = CliRunner().invoke(app, ["secrets", "-c", str(config)])
    assert "kept: controller" in result.output


# ------------------------------------------------------------------ mrc up --secure


def spec_with_secrets(tmp_path: Path, x_secure: str) -> tuple[Path, dict[str, str]]:
    """A compose file (three services) beside a router config and its made secrets."""
    config = tmp_path / "sec.json5"
    shutil.copy(SHIPPED, config)
    made = make_secrets(config, tmp_path / "secrets")
    compose = tmp_path / "compose.yaml"
    compose.write_text(
        textwrap.dedent(
            f"""
            x-mrc:
              secure: {x_secure}
            services:
              controller: {{command: [controller], environment: {{MRC_USER: shell}}}}
              stick: {{command: [stick], depends_on: [controller], environment: [MRC_PASSWORD]}}
              viewer: {{command: [echo, stick]}}
            """
        )
    )
    return compose, read_passwords(made.passwords)


def test_secure_plan_gives_each_service_its_user_and_the_router_its_folder(
    tmp_path: Path,
) -> None:
    compose, pw = spec_with_secrets(
        tmp_path,
        "{router_config: sec.json5, env_file: secrets/credentials.env, watcher: monitor,"
        " users: {viewer: recorder}}",
    )
    shell = {"MRC_PASSWORD": "from-shell"}
    spec = load_compose(compose, shell)
    plan = plan_launch(spec, EP, mrc=MRC, environ=shell, secure=True)
    router = plan.process("router")
    assert router.argv[-2:] == ("--config", str(tmp_path / "sec.json5"))
    assert router.cwd == tmp_path  # the config's `secrets/passwords.txt` resolves from here
    for name, user in (("controller", "controller"), ("stick", "stick"), ("viewer", "recorder")):
        env = plan.process(name).env
        assert (env["MRC_USER"], env["MRC_PASSWORD"]) == (user, pw[user])
    assert (plan.watch_user, plan.watch_password) == ("monitor", pw["monitor"])
    # Without --secure nothing changes: the file's values, and the shell's where the file
    # passes them on (`environment: [MRC_PASSWORD]`); no other MRC_* setting leaks through.
    plain = plan_launch(spec, EP, mrc=MRC, environ=shell)
    assert plain.process("controller").env["MRC_USER"] == "shell"
    assert plain.process("stick").env["MRC_PASSWORD"] == "from-shell"
    assert "MRC_PASSWORD" not in plain.process("controller").env
    assert plain.process("router").cwd is None
    assert plain.watch_user is None


def test_secure_plan_refuses_a_service_without_a_password(tmp_path: Path) -> None:
    compose, _ = spec_with_secrets(
        tmp_path, "{router_config: sec.json5, env_file: secrets/credentials.env}"
    )
    spec = load_compose(compose, {})
    with pytest.raises(ConfigError) as err:
        plan_launch(spec, EP, mrc=MRC, environ={}, secure=True)
    assert err.value.field == "x-mrc.secure.env_file"
    assert "MRC_PASSWORD_VIEWER for service 'viewer'" in str(err.value)
    # --only leaves it out: fine.
    plan = plan_launch(spec, EP, mrc=MRC, environ={}, secure=True, only=["controller"])
    assert plan.process("controller").env["MRC_USER"] == "controller"


def test_secure_plan_without_the_env_file_says_how_to_make_it(tmp_path: Path) -> None:
    compose, _ = spec_with_secrets(tmp_path, "{router_config: sec.json5, env_file: nowhere.env}")
    with pytest.raises(
        ConfigError, match=r"nowhere\.env does not exist \(make it with `mrc secrets`\)"
    ):
        plan_launch(load_compose(compose, {}), EP, mrc=MRC, environ={}, secure=True)


@pytest.mark.parametrize(
    ("x_secure", "field"),
    [
        ("{colour: red}", "x-mrc.secure.colour"),
        ("{users: {ghost: x}}", "x-mrc.secure.users.ghost"),
        ("{users: {a: ''}}", "x-mrc.secure.users.a"),
        ("{watcher: [1]}", "x-mrc.secure.watcher"),
    ],
)
def test_bad_secure_blocks_are_named(x_secure: str, field: str) -> None:
    data = yaml.safe_load(f"x-mrc: {{secure: {x_secure}}}\nservices: {{a: {{}}}}")
    with pytest.raises(ConfigError) as err:
        parse_compose(data, "c.yaml", {}, Path("/base"))
    assert err.value.field == field


def test_every_shipped_service_has_a_user_in_the_shipped_acl(tmp_path: Path) -> None:
    cfg = tmp_path / "mrc.toml"
    cfg.write_text("")
    spec = load_compose(
        REPO / "deploy" / "compose.yaml",
        {"MRC_CONFIG_FILE": str(cfg), "MRC_RUNS_DIR": str(tmp_path / "runs")},
    )
    assert spec.secure_router_config == (REPO / "deploy" / "router-secure.json5")
    assert spec.secure_env_file == (REPO / "deploy" / "secrets" / "credentials.env")
    users = set(acl_users(SHIPPED))
    services = {spec.secure_users.get(n, n) for n in spec.services if n != spec.router}
    assert services <= users
    assert spec.secure_watcher in users


def test_docker_secure_overlay_logs_every_service_in_as_an_acl_user() -> None:
    """deploy/compose.secure.yaml over compose.yaml: every service but the router gets the
    credentials file and a user the ACL names; the router reads the shipped ACL with its
    password file where the config looks for it (relative to the router's working dir)."""
    base = yaml.safe_load((REPO / "deploy" / "compose.yaml").read_text())
    over = yaml.safe_load((REPO / "deploy" / "compose.secure.yaml").read_text())
    users = set(acl_users(SHIPPED))
    services = set(base["services"]) - {"router"}
    assert set(over["services"]) - {"router"} == services
    # A service logs in as the user of its name, or as the one x-mrc.secure.users gives it
    # (the Foxglove view, which only reads, as the read-only monitor).
    given = base["x-mrc"]["secure"].get("users", {})
    assert given == {"view": "monitor"}
    for name in services:
        s = over["services"][name]
        assert s["env_file"] == ["./secrets/" + ENV_FILE]
        user = given.get(name, name)
        assert s["environment"]["MRC_USER"] == user
        assert user in users
    router = over["services"]["router"]
    argv = router["command"]
    config_in = argv[argv.index("--config") + 1]
    mounts = dict(v.removesuffix(":ro").split(":", 1)[::-1] for v in router["volumes"])
    assert mounts[config_in] == "./" + SHIPPED.name
    dictionary = _dictionary_path(SHIPPED)
    assert mounts[f"{router['working_dir']}/{dictionary}"] == "./secrets/" + PASSWORDS_FILE


def _dictionary_path(config: Path) -> str:
    conf = zenoh.Config.from_file(str(config))
    return str(json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file")))


def test_a_user_without_a_password_takes_its_credentials_variable(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv(password_var("controller"), "s3cret")
    assert bus_settings(None, "controller").password == "s3cret"
    assert bus_settings(None, "controller", "given").password == "given"
    assert bus_settings(None, "stick").password is None
    assert bus_settings(None, None).password is None
