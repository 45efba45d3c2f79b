"""What `mrc` loads to start: its help and the services' start-up leave the heavy libraries
(scipy, matplotlib, the analysis, the recorder's MCAP, the launcher...) to the commands that
use them. Each check runs in a fresh interpreter and looks at `sys.modules`; no timing."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# Not loaded by `mrc --help`, nor by any command's `--help`. (pydantic is: typer itself
# loads it to parse a command's options.)
NOT_FOR_HELP = (
    "scipy",
    "matplotlib",
    "mcap",
    "zstandard",
    "numpy",
    "jsonschema",
    "aiohttp",
    "foxglove",
    "selenium",
    "services.analysis",
    "services.launch",
    "services.bench",
    "services.recorder.routing",
    "services.operator",
)
# Not loaded on the way to a service's liveliness token.
NOT_FOR_SERVICES = ("scipy", "matplotlib", "services.analysis", "selenium")


def _loaded(code: str) -> dict[str, list[str]]:
    """Run `code` in a fresh interpreter; it prints a JSON object of lists of module names."""
    result = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    data: dict[str, list[str]] = json.loads(result.stdout.splitlines()[-1])
    return data


def assert_none_of(prefixes: tuple[str, ...], modules: list[str]) -> None:
    """No module of `modules` is one of `prefixes` or inside one."""
    found = sorted(m for m in modules if any(m == p or m.startswith(p + ".") for p in prefixes))
    tops = sorted({next(p for p in prefixes if m == p or m.startswith(p + ".")) for m in found})
    assert not found, f"loaded {', '.join(tops)}: {', '.join(found[:12])}..."


HELP = """
    import json, sys

    import typer.main
    from typer.testing import CliRunner

    from mrc_cli import commands  # noqa: F401  (registers the commands)
    from mrc_cli.app import app

    def paths(cmd, prefix):
        yield prefix
        for name, sub in getattr(cmd, "commands", {}).items():  # a group's commands
            yield from paths(sub, [*prefix, name])

    runner = CliRunner()
    out = {"top": None, "every": []}
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0, result.output
    out["top"] = sorted(sys.modules)
    for path in paths(typer.main.get_command(app), []):
        result = runner.invoke(app, [*path, "--help"])
        assert result.exit_code == 0, (path, result.output)
        out["every"].append(" ".join(path))
    out["all"] = sorted(sys.modules)
    print(json.dumps(out))
"""


def test_help_loads_no_heavy_library() -> None:
    """`mrc --help`, then every command's and group's `--help`, in one interpreter."""
    loaded = _loaded(HELP)
    assert {"report", "bench", "log info", "course check"} <= set(loaded["every"])
    assert_none_of((*NOT_FOR_HELP, "pydantic", "zenoh"), loaded["top"])
    assert_none_of(NOT_FOR_HELP, loaded["all"])


def test_the_entry_point_help_loads_no_heavy_library() -> None:
    """`python -m mrc_cli --help` itself, as a user runs it (the modules seen at exit)."""
    loaded = _loaded(
        """
        import atexit, json, runpy, sys
        atexit.register(lambda: print(json.dumps({"at_exit": sorted(sys.modules)})))
        sys.argv = ["mrc", "--help"]
        runpy.run_module("mrc_cli", run_name="__main__")
        """
    )
    assert_none_of(NOT_FOR_HELP, loaded["at_exit"])


SERVICE = """
    import json, sys

    from typer.testing import CliRunner

    from mrc_cli import commands  # noqa: F401  (registers the commands)
    from mrc_cli.app import app
    from mrc_cli.commands import services

    def up(svc, group, connect, user, pw, robots, rt_priority=0):
        # What run_node does up to the liveliness token, on the in-memory bus.
        from services.bus import MemoryBus
        from services.runner import Node, NodeSettings

        node = Node(NodeSettings(name=svc.name, robot=group, serves=robots), MemoryBus())
        svc.setup(node)
        node.token()
        node.close()
        print("token", svc.name)

    services.serve_node = up
    result = CliRunner().invoke(app, [*sys.argv[1:], "--robot", "r1"])
    assert result.exit_code == 0, result.output
    assert "token" in result.output, result.output
    print(json.dumps({"loaded": sorted(sys.modules)}))
"""


@pytest.mark.parametrize("command", ["controller", "simulator", "safety", "stick"])
def test_a_service_starts_without_scipy_or_matplotlib(command: str) -> None:
    """The command's start path: options, configuration, course, the service, its setup on
    a bus and its liveliness token."""
    result = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(SERVICE), command],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    loaded = json.loads(result.stdout.splitlines()[-1])["loaded"]
    assert f"services.{command}.node" in loaded
    assert_none_of(NOT_FOR_SERVICES, loaded)


def test_service_modules_load_no_scipy_or_matplotlib() -> None:
    """The nodes `mrc controller`, `mrc simulator`, `mrc safety` and `mrc stick` run, imported
    alone."""
    loaded = _loaded(
        """
        import json, sys
        import services.controller.node, services.simulator.node, services.safety.node
        import services.stick.node
        import services.controller.guard, services.controller.passability
        import mrc_cli.serve
        print(json.dumps({"loaded": sorted(sys.modules)}))
        """
    )
    assert_none_of(NOT_FOR_SERVICES, loaded["loaded"])
