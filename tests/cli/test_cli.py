"""The CLI surface: help, schema export, and errors that name the thing at fault."""

from __future__ import annotations

import json
import re
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import typer.main
from typer.testing import CliRunner

from mrc_cli import commands  # noqa: F401  (registers the commands)
from mrc_cli.app import app
from schemas.topics import TOPICS
from tests.support.procs import MRC

runner = CliRunner()

ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def plain(text: str) -> str:
    """Help text without colour codes (rich adds them when it thinks it has a terminal)."""
    return ANSI.sub("", text)


def walk(cmd: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    """Every visible command under `cmd` (itself first) with its path of names, as typer
    builds them from the app: a group's commands are its sub-app's, recursively."""
    yield path, cmd
    subs: dict[str, Any] = getattr(cmd, "commands", {})
    for name, sub in subs.items():
        if not sub.hidden:
            yield from walk(sub, (*path, name))


def registered() -> list[tuple[tuple[str, ...], Any]]:
    """Every command and subcommand of `mrc`, from the app itself (the root is ())."""
    return list(walk(typer.main.get_command(app)))


def is_group(cmd: Any) -> bool:
    return hasattr(cmd, "commands")


def listed(help_text: str) -> set[str]:
    """The command names a help text lists: the first word of each row of rich's panels
    (options start with `-`, wrapped descriptions with more spaces)."""
    return set(re.findall(r"(?m)^│ ([a-z][\w-]*)", plain(help_text)))


def option_names(cmd: Any) -> list[str]:
    """Every spelling of every visible option (`--x`, `-x`, `--no-x`) of `cmd`."""
    return [
        o
        for p in cmd.params
        if p.param_type_name == "option" and not getattr(p, "hidden", False)
        for o in (*p.opts, *p.secondary_opts)
    ]


def names(text: str, word: str) -> bool:
    """Does `text` name `word` on its own (not as a part of a longer option or word)?"""
    return re.search(rf"(?<![\w-]){re.escape(word)}(?![\w-])", plain(text)) is not None


def test_the_app_registers_what_typer_was_given() -> None:
    """The walk below sees every command and group registered on the app (a cross-check of
    typer's registry against the command tree it builds)."""
    given = {
        typer.main.get_command_name(c.name or c.callback.__name__)
        for c in app.registered_commands
        if c.callback is not None and not c.hidden
    }
    given |= {g.name or g.typer_instance.info.name for g in app.registered_groups}
    top = {path[0] for path, _ in registered() if len(path) == 1}
    assert given == top
    groups = [path for path, cmd in registered() if path and is_group(cmd)]
    assert groups, "no sub-app found: `mrc log` at least is one"
    for path in groups:
        assert any(len(p) > len(path) and p[: len(path)] == path for p, _ in registered()), path


def test_top_level_help_lists_every_command() -> None:
    """`mrc --help` as the installed script runs it, in its own process."""
    result = subprocess.run(
        [MRC, "--help"], capture_output=True, text=True, timeout=120, check=False
    )
    assert result.returncode == 0, result.stderr
    top = {path[0] for path, _ in registered() if len(path) == 1}
    missing = top - listed(result.stdout)
    assert not missing, f"registered but not in `mrc --help`: {sorted(missing)}\n{result.stdout}"
    assert names(result.stdout, "--help")


@pytest.mark.parametrize(
    ("path", "cmd"), [pytest.param(p, c, id=" ".join(p)) for p, c in registered() if p]
)
def test_every_command_has_help_naming_its_options(path: tuple[str, ...], cmd: Any) -> None:
    result = runner.invoke(app, [*path, "--help"])
    assert result.exit_code == 0, result.output
    text = result.output
    assert names(text, "--help"), text
    assert f"mrc {' '.join(path)}" in plain(text), text  # its own usage line
    missing = [o for o in option_names(cmd) if not names(text, o)]
    assert not missing, f"`mrc {' '.join(path)} --help` does not name {missing}\n{text}"
    arguments = [p.name for p in cmd.params if p.param_type_name == "argument"]
    assert all(names(text, a) for a in arguments), (arguments, text)
    if is_group(cmd):
        subs = {name for name, sub in cmd.commands.items() if not sub.hidden}
        assert subs, path
        unlisted = subs - listed(text)
        assert not unlisted, f"`mrc {' '.join(path)} --help` does not list {unlisted}\n{text}"


def test_schema_export(tmp_path: Path) -> None:
    result = runner.invoke(app, ["schema", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == sorted(f"{n}.schema.json" for n in TOPICS)
    stick = json.loads((tmp_path / "stick.schema.json").read_text())
    assert stick["additionalProperties"] is False


def test_schema_stdout() -> None:
    result = runner.invoke(app, ["schema"])
    assert result.exit_code == 0
    assert set(json.loads(result.output)) == set(TOPICS)


@pytest.mark.parametrize(
    ("payload", "needle"),
    [('{"left": 2, "right": 0}', "field 'left'"), ("[]", "JSON object"), ("{", "not JSON")],
)
def test_pub_refuses_bad_message_before_connecting(payload: str, needle: str) -> None:
    result = runner.invoke(app, ["pub", "stick", payload, "-e", "tcp/127.0.0.1:1"])
    assert result.exit_code == 1
    assert needle in result.output
    assert "error:" in result.output


def test_unknown_topic() -> None:
    result = runner.invoke(app, ["pub", "nonsense", "{}"])
    assert result.exit_code == 1
    assert "unknown topic 'nonsense'" in result.output
