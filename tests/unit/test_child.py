"""The one way to start a child process: its whole group is signalled and nothing outlives a
stop, its environment is explicit, its output goes to a log or to a line callback."""

from __future__ import annotations

import signal
import sys
import threading
from pathlib import Path

import pytest

from services.launch.child import Child, child_env, group_alive
from tests.support.procs import wait_until

# A leader that starts a helper ignoring SIGINT and SIGTERM (as a wedged worker might), says
# so, and exits on SIGINT itself: the helper is left in the leader's process group.
LEADER = """
import os, signal, subprocess, sys, time
helper = subprocess.Popen([sys.executable, "-c",
    "import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); "
    "signal.signal(signal.SIGTERM, signal.SIG_IGN); print('helper up', flush=True); "
    "time.sleep(600)"], stdout=sys.stdout)
print("helper", helper.pid, flush=True)
try:
    time.sleep(600)
except KeyboardInterrupt:
    sys.exit(0)
"""

STUBBORN = """
import signal, sys, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
print("up", flush=True)
time.sleep(600)
"""


def pid_alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"  # a zombie is gone but for its entry


def lines_of(child_lines: list[str], lock: threading.Lock) -> list[str]:
    with lock:
        return list(child_lines)


def test_stop_leaves_no_process_of_the_group_behind(tmp_path: Path) -> None:
    log = tmp_path / "leader.log"
    child = Child("leader", [sys.executable, "-c", LEADER], env=child_env(), log=log)
    wait_until(lambda: "helper up" in log.read_text(), 20.0, "the helper to start")
    helper = int(next(ln for ln in log.read_text().splitlines() if ln.startswith("helper ")
                      and ln.split()[1].isdigit()).split()[1])  # fmt: skip
    assert pid_alive(helper)
    code = child.stop(timeout=5.0, term_timeout=1.0)
    assert code == 0  # the leader itself stopped on SIGINT
    wait_until(lambda: not pid_alive(helper), 10.0, "the helper to be killed")
    wait_until(lambda: not group_alive(child.pid), 10.0, "the group to be empty")


def test_a_child_that_ignores_sigint_gets_sigterm_then_is_gone() -> None:
    lines: list[str] = []
    lock = threading.Lock()

    def on_line(stream: str, text: str) -> None:
        with lock:
            lines.append(f"{stream}:{text}")

    child = Child("stubborn", [sys.executable, "-c", STUBBORN], env=child_env(), on_line=on_line)
    wait_until(lambda: "out:up" in lines_of(lines, lock), 20.0, "the child to start")
    steps: list[str] = []
    code = child.stop(timeout=0.3, term_timeout=5.0, on_step=steps.append)
    assert steps == ["SIGTERM"]
    assert code == -signal.SIGTERM
    assert not child.alive()


def test_hurry_skips_to_the_next_signal(tmp_path: Path) -> None:
    log = tmp_path / "stubborn.log"
    child = Child("stubborn", [sys.executable, "-c", STUBBORN], env=child_env(), log=log)
    wait_until(lambda: "up" in log.read_text(), 20.0, "the child to ignore SIGINT")
    steps: list[str] = []
    # A second Ctrl-C at the parent: do not wait out a 60 s grace period.
    code = child.stop(timeout=60.0, term_timeout=60.0, hurry=lambda: True, on_step=steps.append)
    assert steps in (["SIGTERM"], ["SIGTERM", "SIGKILL"])
    assert code in (-signal.SIGTERM, -signal.SIGKILL)


def test_child_env_drops_every_inherited_mrc_setting() -> None:
    base = {"PATH": "/bin", "MRC_CONFIG": "/x.toml", "MRC_ROBOT": "r9", "HOME": "/h"}
    env = child_env({"MRC_USER": "controller"}, base=base)
    assert env == {"PATH": "/bin", "HOME": "/h", "PYTHONUNBUFFERED": "1", "MRC_USER": "controller"}


def test_output_goes_to_the_log_and_a_start_failure_names_the_program(tmp_path: Path) -> None:
    log = tmp_path / "out.log"
    child = Child(
        "echo",
        [sys.executable, "-c", "import sys; print('to out'); print('to err', file=sys.stderr)"],
        env=child_env(),
        log=log,
    )
    assert child.wait(20.0) == 0
    child.stop()
    assert sorted(log.read_text().splitlines()) == ["to err", "to out"]
    with pytest.raises(Exception, match="no-such-program"):
        Child("ghost", ["/nonexistent/no-such-program"], env=child_env())
