"""Benchmark processes: `mrc` commands and bench peers as subprocesses logging to files,
waited for with deadlines, stopped with SIGINT (SIGKILL as the last resort)."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from schemas.errors import MrcError
from services.launch.child import Child, child_env, mrc_command, requested_priority
from services.ports import free_port


class BenchError(MrcError):
    """A benchmark could not run: a process failed or did not come up in time."""


class Proc:
    """One child process (services.launch.child.Child); stdout and stderr go to `log`
    (read back with `text()`)."""

    def __init__(self, name: str, args: list[str], log: Path) -> None:
        self.name = name
        self.args = args
        self.log = log
        log.unlink(missing_ok=True)
        # A service that asks for SCHED_FIFO on its command line has it from exec, as mrc up
        # and mrc experiment start it.
        self.child = Child(
            name, args, env=child_env(), log=log, rt_priority=requested_priority(args, {})
        )
        self.popen = self.child.popen

    @property
    def pid(self) -> int:
        return self.child.pid

    def alive(self) -> bool:
        return self.child.alive()

    def text(self) -> str:
        try:
            return self.log.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""

    def tail(self, n: int = 15) -> str:
        return "\n".join(self.text().splitlines()[-n:])

    def wait_text(self, pred: Callable[[str], bool], timeout: float, what: str) -> str:
        """Poll the log until `pred(text)`; BenchError if the process exits or time runs out."""
        wait_for(lambda: pred(self.text()), timeout, f"{self.name}: {what}", [self])
        return self.text()

    def wait_exit(self, timeout: float) -> int:
        code = self.child.wait(timeout)
        if code is None:
            raise BenchError(f"{self.name} did not exit within {timeout} s")
        return code

    def stop(self, timeout: float = 15.0) -> int:
        """SIGINT to its group, SIGTERM and SIGKILL after deadlines; the exit code."""
        return self.child.stop(timeout=timeout, term_timeout=5.0)


def wait_for(
    pred: Callable[[], bool],
    timeout: float,
    what: str,
    watch: list[Proc] | None = None,
    poll: float = 0.02,
) -> None:
    """Poll `pred` until true; BenchError naming `what` on timeout or when a watched
    process exits."""
    deadline = time.monotonic() + timeout
    while not pred():
        for p in watch or []:
            if not p.alive():
                raise BenchError(
                    f"{p.name} exited with {p.popen.returncode} while waiting for {what}; "
                    f"log {p.log}:\n{p.tail()}"
                )
        if time.monotonic() > deadline:
            raise BenchError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(poll)


class Procs(contextlib.AbstractContextManager["Procs"]):
    """The processes of one benchmark run, in `workdir`; all stopped on exit (newest first)."""

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        self.all: list[Proc] = []

    def start(self, name: str, args: list[str]) -> Proc:
        p = Proc(name, args, self.workdir / f"{name}.log")
        self.all.append(p)
        return p

    def mrc(self, name: str, *args: str) -> Proc:
        return self.start(name, [*mrc_command(), *args])

    def peer(self, name: str, *args: str) -> Proc:
        """A bench peer (`python -m services.bench.peers ...`): bare Zenoh, no mrc layers."""
        return self.start(name, [sys.executable, "-m", "services.bench.peers", *args])

    def router(self, *extra: str) -> str:
        """`mrc router` on a free port, once it says it is ready; its endpoint."""
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        p = self.mrc("router", "router", "--listen", endpoint, *extra)
        p.wait_text(lambda s: "ready" in s, 30.0, "router ready")
        return endpoint

    def stop_all(self) -> None:
        for p in reversed(self.all):
            p.stop()

    def __exit__(self, *exc: object) -> None:
        self.stop_all()


@contextlib.contextmanager
def procs(workdir: Path) -> Iterator[Procs]:
    with Procs(workdir) as ps:
        yield ps


def last_json(p: Proc) -> dict[str, float]:
    """The last line of `p`'s log that is a JSON object (a bench peer's figures)."""
    import json

    for raw in reversed(p.text().splitlines()):
        line = raw.strip()
        if line.startswith("{"):
            try:
                data = json.loads(line)
            except ValueError:
                continue
            if isinstance(data, dict):
                return data
    raise BenchError(f"{p.name} printed no figures; log {p.log}:\n{p.tail()}")
