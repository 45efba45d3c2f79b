"""Test support: real `mrc` subprocesses, free ports, and waiting with deadlines (no sleeps)."""

from __future__ import annotations

import shutil
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from services.launch.child import Child, child_env, requested_priority
from services.ports import free_port

MRC = shutil.which("mrc", path=str(Path(sys.executable).parent)) or "mrc"


def wait_until(pred: Callable[[], bool], timeout: float, what: str, poll: float = 0.01) -> None:
    """Poll `pred` until true; fail with `what` after `timeout` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(poll)
    if pred():
        return
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class Proc:
    """A child process (services.launch.child.Child) whose stdout and stderr lines are
    collected; the environment is the test's with every MRC_* setting dropped, plus `env`."""

    def __init__(
        self,
        args: Sequence[str],
        name: str,
        env: dict[str, str] | None = None,
        rt_priority: int = 0,
    ) -> None:
        self.name = name
        self.args = list(args)
        self.out: list[str] = []
        self.err: list[str] = []
        self._lock = threading.Lock()
        self.child = Child(
            name, self.args, env=child_env(env), on_line=self._line, rt_priority=rt_priority
        )
        self.popen = self.child.popen

    def _line(self, stream: str, text: str) -> None:
        with self._lock:
            (self.out if stream == "out" else self.err).append(text)

    def lines(self, which: str = "out") -> list[str]:
        with self._lock:
            return list(self.out if which == "out" else self.err)

    def wait_line(self, pred: Callable[[str], bool], timeout: float, which: str = "out") -> str:
        """The first line of stdout (or stderr) matching `pred`, polled up to `timeout` s."""
        found: list[str] = []

        def check() -> bool:
            for line in self.lines(which):
                if pred(line):
                    found.append(line)
                    return True
            return False

        try:
            wait_until(check, timeout, f"a matching line from {self.name}")
        except AssertionError:
            raise AssertionError(
                f"{self.name}: no matching line in {timeout} s; exit={self.popen.poll()}\n"
                f"stdout: {self.lines('out')[-20:]}\nstderr: {self.lines('err')[-20:]}"
            ) from None
        return found[0]

    def alive(self) -> bool:
        return self.child.alive()

    def signal(self, sig: int) -> None:
        """`sig` to the process alone (SIGSTOP a service, say), not to its group."""
        if self.alive():
            self.popen.send_signal(sig)

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT to its group, then SIGTERM and SIGKILL after deadlines; the exit code."""
        return self.child.stop(timeout=timeout, term_timeout=5.0)

    def kill(self) -> None:
        self.child.kill()


# Real-time services get the scheduling a deployment gives them (README: --rt-priority), so
# that a test of their 1 kHz loops does not depend on an idle machine; refused (no right to
# it), they warn and run at normal priority.
RT_PRIORITY = "50"
# The console is not among them: beside them its frames took the browser's CPU.
REAL_TIME_SERVICES = frozenset({"router", "simulator", "controller", "stick", "safety"})


def mrc(*args: str, name: str | None = None, env: dict[str, str] | None = None) -> Proc:
    """Start `mrc ARGS...` as a subprocess; a router, and a simulator, controller, stick
    reader or safety monitor on the wall clock (not --lockstep), at real-time priority unless
    `env` says otherwise."""
    env = dict(env or {})
    rt = 0
    if args and args[0] in REAL_TIME_SERVICES and "--lockstep" not in args:
        env.setdefault("MRC_RT_PRIORITY", RT_PRIORITY)
        rt = requested_priority(args, env)  # from its start, as mrc up starts it
    return Proc([MRC, *args], name or " ".join(args[:2]), env, rt)


def start_router(port: int | None = None, env: dict[str, str] | None = None) -> tuple[Proc, str]:
    """`mrc router` on a free port; returns it once it says it is ready, and its endpoint."""
    port = port or free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = mrc("router", "--listen", endpoint, name="router", env=env)
    proc.wait_line(lambda s: "ready" in s, 20.0)
    return proc, endpoint
