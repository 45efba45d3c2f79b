"""One way to start a child process: its own process group (signalled whole), an explicit
environment, its output to a log file or a line callback, and a stop with deadlines."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO

from schemas.errors import MrcError

SETTINGS_PREFIX = "MRC_"  # the variables mrc's options read (typer envvars)
LineSink = Callable[[str, str], None]  # (stream "out" | "err", line without its newline)
_SLICE = 0.05  # s: how often a stop's wait looks at `hurry`


class ChildError(MrcError):
    """A child process could not be started."""


def requested_priority(argv: Sequence[str], env: Mapping[str, str]) -> int:
    """The SCHED_FIFO priority a service command asks for: `--rt-priority N` on its command
    line, else MRC_RT_PRIORITY in its environment; 0 (normal) when neither says, or when
    what they say is not a priority (the command itself then refuses it, by name)."""
    value = env.get("MRC_RT_PRIORITY", "0")
    args = list(argv)
    for i, a in enumerate(args):
        if a == "--rt-priority" and i + 1 < len(args):
            value = args[i + 1]
        elif a.startswith("--rt-priority="):
            value = a.split("=", 1)[1]
    try:
        n = int(value)
    except ValueError:
        return 0
    return n if 1 <= n <= 99 else 0


def _fifo_from_exec(pid: int, priority: int) -> None:
    """SCHED_FIFO for a child that has just been exec'd, as chrt or systemd's
    CPUSchedulingPolicy would start it: it has no other thread yet, and the threads it
    starts inherit it. Its interpreter and imports then run at the priority its loop will
    have; at normal priority, beside loops that keep two cores busy under SCHED_FIFO, they
    got 5 % of a core and took a stick reader 40-60 s. Refused (no right): the child asks
    again itself, and says so."""
    fifo = getattr(os, "SCHED_FIFO", None)
    if priority <= 0 or fifo is None or not hasattr(os, "sched_setscheduler"):
        return
    with contextlib.suppress(OSError):  # PermissionError, or the child already gone
        os.sched_setscheduler(pid, fifo, os.sched_param(priority))


def child_env(
    set_vars: Mapping[str, str] | None = None, base: Mapping[str, str] | None = None
) -> dict[str, str]:
    """A child's environment: `base` (default: this process's) without any MRC_* setting,
    unbuffered Python output, then `set_vars`. A child takes its settings from its arguments
    and `set_vars`, never from what the parent's shell happened to export (an exported
    MRC_CONFIG once made the children run another configuration than the one recorded)."""
    env = {
        k: v
        for k, v in (os.environ if base is None else base).items()
        if not k.startswith(SETTINGS_PREFIX)
    }
    env["PYTHONUNBUFFERED"] = "1"
    env.update(set_vars or {})
    return env


def mrc_command() -> tuple[str, ...]:
    """How to run `mrc` of this environment: its entry point beside the interpreter, else the
    interpreter importing the CLI."""
    exe = os.path.join(os.path.dirname(sys.executable), "mrc")
    if os.path.isfile(exe) and os.access(exe, os.X_OK):
        return (exe,)
    boot = "import sys; from mrc_cli.app import main; sys.argv[0] = 'mrc'; main()"
    return (sys.executable, "-c", boot)


class Child:
    """A child process leading its own process group.

    Output goes to `log` (appended, stdout and stderr together) or, line by line, to
    `on_line(stream, text)` from two reader threads; with neither it is discarded. A
    terminal's Ctrl-C reaches only the parent, which then stops its children in order.
    """

    def __init__(
        self,
        name: str,
        argv: Sequence[str],
        *,
        env: Mapping[str, str],
        log: Path | None = None,
        on_line: LineSink | None = None,
        stdin_open: bool = False,
        cwd: Path | str | None = None,
        rt_priority: int = 0,
    ) -> None:
        self.name = name
        self.argv = tuple(argv)
        self.log_path = log
        self._log: IO[bytes] | None = None
        if log is not None:
            log.parent.mkdir(parents=True, exist_ok=True)
            self._log = log.open("ab")
        out: int | IO[bytes] = subprocess.DEVNULL
        err: int | IO[bytes] = subprocess.DEVNULL
        if self._log is not None:
            out, err = self._log, subprocess.STDOUT
        elif on_line is not None:
            out = err = subprocess.PIPE
        try:
            self.popen = subprocess.Popen(
                list(self.argv),
                stdin=None if stdin_open else subprocess.DEVNULL,
                stdout=out,
                stderr=err,
                env=dict(env),
                cwd=str(cwd) if cwd is not None else None,
                start_new_session=True,
            )
        except OSError as exc:
            self._close_log()
            raise ChildError(f"{name}: cannot start {self.argv[0]}: {exc}") from exc
        _fifo_from_exec(self.popen.pid, rt_priority)
        self.pumps: list[threading.Thread] = []
        if self._log is None and on_line is not None:
            for tag, stream in (("out", self.popen.stdout), ("err", self.popen.stderr)):
                t = threading.Thread(
                    target=_pump, args=(stream, tag, on_line), name=f"{name}-{tag}", daemon=True
                )
                t.start()
                self.pumps.append(t)

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        return self.popen.poll()

    def alive(self) -> bool:
        return self.popen.poll() is None

    def signal(self, sig: int) -> None:
        """Send `sig` to the child's whole process group."""
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.popen.pid, sig)

    def wait(self, timeout: float | None = None) -> int | None:
        """The exit code once it exits within `timeout` s, else None."""
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(
        self,
        timeout: float = 10.0,
        term_timeout: float = 5.0,
        hurry: Callable[[], bool] | None = None,
        on_step: Callable[[str], None] | None = None,
    ) -> int:
        """SIGINT, then SIGTERM after `timeout` s, then SIGKILL after `term_timeout` s, each
        to the whole group; once the leader is gone, what is left of its group is killed.
        `hurry()` true skips to the next signal; `on_step(signal name)` hears each escalation.
        The exit code."""
        steps = ((signal.SIGINT, timeout), (signal.SIGTERM, term_timeout))
        if self.alive():
            for i, (sig, deadline) in enumerate(steps):
                if i and on_step is not None:
                    on_step(sig.name)
                self.signal(sig)
                if self._wait_or_hurry(deadline, hurry):
                    break
            else:
                if on_step is not None:
                    on_step("SIGKILL")
                self.signal(signal.SIGKILL)
                self.popen.wait(10.0)
        self._reap_group()
        for t in self.pumps:
            t.join(2.0)
        self._close_log()
        return int(self.popen.returncode)

    def kill(self) -> int:
        """SIGKILL to the whole group at once; the exit code."""
        self.signal(signal.SIGKILL)
        code = self.popen.wait(10.0)
        self._reap_group()
        return int(code)

    def tail(self, lines: int = 15) -> str:
        """The last lines of its log file ("" without one)."""
        if self.log_path is None:
            return ""
        try:
            text = self.log_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])

    def _wait_or_hurry(self, timeout: float, hurry: Callable[[], bool] | None) -> bool:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if self.wait(max(0.0, min(_SLICE, left))) is not None:
                return True
            if left <= 0 or (hurry is not None and hurry()):
                return False

    def _reap_group(self) -> None:
        # A helper the child started (and did not stop) outlives it in the group.
        if group_alive(self.popen.pid):
            self.signal(signal.SIGKILL)

    def _close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None


def group_alive(pgid: int) -> bool:
    """Whether any process is left in process group `pgid`."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _pump(stream: IO[bytes] | None, tag: str, sink: LineSink) -> None:
    if stream is None:
        return
    with stream:
        for raw in iter(stream.readline, b""):
            sink(tag, raw.decode("utf-8", errors="replace").rstrip("\r\n"))
