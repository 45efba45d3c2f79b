"""`mrc up` end to end: an embedded router, small Zenoh services from a compose file in tmp_path."""

from __future__ import annotations

import json
import signal
import sys
import textwrap
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mrc_cli import commands  # noqa: F401  (registers the commands)
from mrc_cli.app import app
from tests.support.procs import Proc, mrc

# A stand-in for an mrc service: joins the bus at MRC_CONNECT, declares its liveliness token
# (unless told not to), and reacts to trigger files so that a test decides when it crashes.
SERVICE = textwrap.dedent(
    """
    import argparse, os, signal, sys, time
    from pathlib import Path
    from schemas.topics import alive_key
    from services.bus import BusSettings, open_bus

    ap = argparse.ArgumentParser()
    ap.add_argument("name")
    ap.add_argument("--dir", type=Path, required=True)
    ap.add_argument("--crash-first", type=int, default=0)  # runs that exit 3 before the token
    ap.add_argument("--exit-now", type=int)  # exit with this code right after the token
    ap.add_argument("--no-token", action="store_true")
    ap.add_argument("--ignore-sigint", action="store_true")
    a = ap.parse_args()

    runs = a.dir / f"{a.name}.runs"
    n = int(runs.read_text()) + 1 if runs.exists() else 1
    runs.write_text(str(n))
    print(f"hello from {a.name}, run {n}", flush=True)
    print(f"{a.name} warns on stderr", file=sys.stderr, flush=True)
    if n <= a.crash_first:
        print(f"{a.name} crashing on purpose", flush=True)
        sys.exit(3)

    stop = []
    def on_signal(signum, frame):
        if signum == signal.SIGINT and a.ignore_sigint:
            print(f"{a.name} ignores SIGINT", flush=True)
            return
        with open(a.dir / "stops.log", "a") as f:
            f.write(f"{a.name} {signal.Signals(signum).name}\\n")
        stop.append(signum)
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    bus = open_bus(BusSettings(connect=(os.environ["MRC_CONNECT"],)))
    token = None if a.no_token else bus.token(alive_key(a.name, os.environ.get("MRC_ROBOT", "r1")))
    print(f"{a.name} joined {os.environ['MRC_CONNECT']} as robot {os.environ.get('MRC_ROBOT')}",
          flush=True)
    if a.exit_now is not None:
        bus.close()
        sys.exit(a.exit_now)
    crash = a.dir / f"{a.name}.crash"
    parent = os.getppid()
    while not stop:
        if os.getppid() != parent:  # mrc up was killed: do not outlive a failed test
            os._exit(1)
        if crash.exists():
            crash.unlink()
            print(f"{a.name} crashing after start", flush=True)
            os._exit(3)
        time.sleep(0.01)
    if token is not None:
        token.close()
    bus.close()
    print(f"{a.name} stopped cleanly", flush=True)
    """
)


def compose(
    tmp_path: Path, services: dict[str, dict[str, object]], x_mrc: dict[str, object]
) -> Path:
    """A compose file whose services run SERVICE with `sys.executable` (JSON is valid YAML)."""
    script = tmp_path / "service.py"
    script.write_text(SERVICE)
    body: dict[str, object] = {"x-mrc": x_mrc, "services": {}}
    for name, opts in services.items():
        args = [str(a) for a in opts.pop("args", [])]  # type: ignore[attr-defined]
        body["services"][name] = {  # type: ignore[index]
            "entrypoint": [sys.executable, str(script)],
            "command": [name, "--dir", str(tmp_path), *args],
            "environment": {"MRC_CONNECT": "tcp/router:7447", "MRC_ROBOT": "${ROBOT:-r1}"},
            **opts,
        }
    path = tmp_path / "compose.yaml"
    path.write_text(json.dumps(body, indent=2))
    return path


def up(path: Path, *args: str) -> Proc:
    return mrc("up", "-f", str(path), *args, name="mrc up")


def ups(p: Proc) -> list[str]:
    """The supervisor's own lines, prefix removed."""
    return [s.split("| ", 1)[1] for s in p.lines() if s.startswith("up ")]


def index_of(lines: list[str], needle: str) -> int:
    for i, s in enumerate(lines):
        if needle in s:
            return i
    raise AssertionError(f"no line with {needle!r} in {lines}")


def finish(p: Proc, timeout: float = 40.0) -> int:
    try:
        return p.popen.wait(timeout)
    finally:
        p.kill()


@pytest.mark.slow
def test_up_starts_in_order_waits_for_tokens_prefixes_output_and_stops_in_order(
    tmp_path: Path,
) -> None:
    path = compose(
        tmp_path,
        {
            "alpha": {"restart": "on-failure"},
            "beta": {"depends_on": ["alpha"], "restart": "on-failure"},
            # Ignores SIGINT: stopped by SIGTERM after its grace period.
            "gamma": {
                "depends_on": ["beta"],
                "args": ["--ignore-sigint"],
                "stop_grace_period": "300ms",
            },
        },
        {
            "robot": "${ROBOT:-r1}",
            "services": {n: {"alive": n} for n in ("alpha", "beta", "gamma")},
        },
    )
    p = up(path, "--env", "ROBOT=r7")
    try:
        p.wait_line(lambda s: "all services ready" in s, 60.0)
        log = ups(p)
        for name in ("alpha", "beta", "gamma"):
            assert (
                f"{name} ready (liveliness token mrc/r7/alive/{name}"
                in log[index_of(log, f"{name} ready")]
            )
        # Dependencies first: each starts only once the one it depends on is ready.
        assert index_of(log, "router ready") < index_of(log, "alpha started")
        assert index_of(log, "alpha ready") < index_of(log, "beta started")
        assert index_of(log, "beta ready") < index_of(log, "gamma started")
        # Output lines carry the service's name, padded to one width; stderr too.
        lines = p.lines()
        assert "alpha  | hello from alpha, run 1" in lines
        assert "gamma  | gamma warns on stderr" in lines
        assert any(s.startswith("router | ") and "ready" in s for s in lines)
        # The embedded router's endpoint replaced tcp/router:7447; --env reached the services.
        joined = next(s for s in lines if s.startswith("beta   | beta joined"))
        assert "tcp/127.0.0.1:" in joined
        assert joined.endswith("as robot r7")
        p.signal(signal.SIGINT)
        code = finish(p)
    finally:
        p.kill()
    assert code == 0, p.lines()[-30:]
    assert (tmp_path / "stops.log").read_text().split("\n") == [
        "gamma SIGTERM",
        "beta SIGINT",
        "alpha SIGINT",
        "",
    ]
    log = ups(p)
    order = [index_of(log, f"{n} stopped (code 0)") for n in ("gamma", "beta", "alpha", "router")]
    assert order == sorted(order)
    assert "gamma still running: SIGTERM" in log
    assert any(s.startswith("router | router stopped") for s in p.lines())


@pytest.mark.slow
def test_crashing_service_is_restarted_per_policy(tmp_path: Path) -> None:
    path = compose(
        tmp_path,
        {
            # Crashes twice before its token, then runs: restarted with backoff.
            "flaky": {"restart": "on-failure:5", "args": ["--crash-first", "2"]},
            "once": {"restart": "no"},
            "capped": {"restart": "on-failure:1"},
        },
        {
            "backoff": {"initial": "50ms", "max": "200ms"},
            "services": {n: {"alive": n} for n in ("flaky", "once", "capped")},
        },
    )
    p = up(path)
    try:
        p.wait_line(lambda s: "all services ready" in s, 60.0)
        log = ups(p)
        assert "flaky exited with code 3" in log
        assert "flaky: restart 1 in 0.05 s (restart: on-failure:5)" in log
        assert "flaky: restart 2 in 0.10 s (restart: on-failure:5)" in log
        assert (tmp_path / "flaky.runs").read_text() == "3"
        # A crash while running: restarted, and ready again once its token is back.
        (tmp_path / "flaky.crash").touch()
        p.wait_line(lambda s: "flaky ready again" in s, 30.0)
        assert "flaky: restart 3 in 0.20 s (restart: on-failure:5)" in ups(p)
        # restart: no -> left exited; on-failure:1 -> restarted once, then left.
        (tmp_path / "once.crash").touch()
        p.wait_line(lambda s: "once: not restarted (restart: no)" in s, 30.0)
        (tmp_path / "capped.crash").touch()
        p.wait_line(lambda s: "capped ready again" in s, 30.0)
        (tmp_path / "capped.crash").touch()
        p.wait_line(lambda s: "capped: not restarted (restart: on-failure:1)" in s, 30.0)
        assert p.alive()
        p.signal(signal.SIGTERM)
        code = finish(p)
    finally:
        p.kill()
    assert code == 0
    assert (tmp_path / "once.runs").read_text() == "1"
    assert (tmp_path / "capped.runs").read_text() == "2"
    assert (tmp_path / "flaky.runs").read_text() == "4"


@pytest.mark.slow
def test_exit_with_propagates_the_exit_code(tmp_path: Path) -> None:
    path = compose(
        tmp_path,
        {
            "base": {"restart": "always"},
            "job": {"depends_on": ["base"], "args": ["--exit-now", "7"], "restart": "always"},
        },
        {"services": {"base": {"alive": "base"}, "job": {"alive": "job"}}},
    )
    p = up(path, "--exit-with", "job")
    code = finish(p, 60.0)
    assert code == 7, p.lines()[-30:]
    log = ups(p)
    assert "job was --exit-with: stopping the rest, exit code 7" in log
    assert index_of(log, "job exited with code 7") < index_of(log, "base stopped (code 0)")
    assert "job: restart" not in "\n".join(log)  # --exit-with wins over restart: always
    assert (tmp_path / "stops.log").read_text() == "base SIGINT\n"


@pytest.mark.slow
def test_service_not_ready_in_time_is_named_and_everything_stops(tmp_path: Path) -> None:
    path = compose(
        tmp_path,
        {"alpha": {}, "mute": {"depends_on": ["alpha"], "args": ["--no-token"]}},
        {"services": {"alpha": {"alive": "alpha"}, "mute": {"alive": "mute", "ready_timeout": 4}}},
    )
    p = up(path)
    code = finish(p, 60.0)
    assert code == 1
    err = "\n".join(p.lines("err"))
    assert (
        "error: mute: not ready within 4 s (waiting for liveliness token mrc/r1/alive/mute)" in err
    )
    log = ups(p)
    order = [index_of(log, f"{n} stopped") for n in ("mute", "alpha", "router")]
    assert order == sorted(order)
    assert "alpha stopped (code 0)" in log
    assert "router stopped (code 0)" in log
    assert "all services ready" not in log


@pytest.mark.slow
def test_only_starts_the_named_services_plus_the_router(tmp_path: Path) -> None:
    path = compose(
        tmp_path,
        {"alpha": {}, "beta": {"depends_on": ["alpha"]}},
        {"services": {"alpha": {"alive": "alpha"}, "beta": {"alive": "beta"}}},
    )
    p = up(path, "--only", "beta")
    try:
        p.wait_line(lambda s: "all services ready" in s, 60.0)
        assert not (tmp_path / "alpha.runs").exists()
        p.signal(signal.SIGINT)
        code = finish(p)
    finally:
        p.kill()
    assert code == 0
    assert (tmp_path / "stops.log").read_text() == "beta SIGINT\n"


# ------------------------------------------------------------------ errors before anything runs

runner = CliRunner()


def test_bad_compose_file_is_named(tmp_path: Path) -> None:
    path = tmp_path / "compose.yaml"
    path.write_text("services:\n  sim:\n    command: 3\n")
    result = runner.invoke(app, ["up", "-f", str(path)])
    assert result.exit_code == 1
    assert f"error: {path}: field 'services.sim.command'" in result.output


def test_secure_without_a_secure_router_config_fails_clearly(tmp_path: Path) -> None:
    path = tmp_path / "compose.yaml"
    path.write_text("services:\n  sim:\n    command: [simulator]\n")
    result = runner.invoke(app, ["up", "-f", str(path), "--secure"])
    assert result.exit_code == 1
    assert "x-mrc.secure.router_config" in result.output
    assert "--secure needs" in result.output


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--exit-with", "ghost"], "--exit-with: no service 'ghost'"),
        (["--only", "ghost"], "--only: no service 'ghost'"),
        (["--env", "NOEQUALS"], "--env: expected KEY=VALUE"),
    ],
)
def test_bad_options_fail_before_starting(tmp_path: Path, args: list[str], needle: str) -> None:
    path = tmp_path / "compose.yaml"
    path.write_text("services:\n  sim:\n    command: [simulator]\n")
    result = runner.invoke(app, ["up", "-f", str(path), *args])
    assert result.exit_code == 1
    assert needle in result.output
