"""Test support: real `mrc` subprocesses, free ports, and waiting with deadlines (no sleeps)."""

from __future__ import annotations

import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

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
    """A subprocess whose stdout and stderr lines are collected by reader threads."""

    def __init__(self, args: Sequence[str], name: str, env: dict[str, str] | None = None) -> None:
        self.name = name
        self.args = list(args)
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.popen = subprocess.Popen(
            self.args,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=full_env,
            start_new_session=True,
        )
        self.out: list[str] = []
        self.err: list[str] = []
        self._lines: queue.Queue[tuple[str, str]] = queue.Queue()
        self._lock = threading.Lock()
        for stream, sink, tag in (
            (self.popen.stdout, self.out, "out"),
            (self.popen.stderr, self.err, "err"),
        ):
            threading.Thread(target=self._pump, args=(stream, sink, tag), daemon=True).start()

    def _pump(self, stream: object, sink: list[str], tag: str) -> None:
        assert stream is not None
        for line in stream:  # type: ignore[attr-defined]
            with self._lock:
                sink.append(line.rstrip("\n"))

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
            if self.popen.poll() is not None:
                # Drain what the pumps still hold before giving up.
                return False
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
        return self.popen.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            self.popen.send_signal(sig)

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, then SIGKILL after `timeout` s; the exit code."""
        if self.alive():
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.popen.pid, signal.SIGKILL)
                self.popen.wait(5)
        return int(self.popen.returncode)

    def kill(self) -> None:
        if self.alive():
            os.killpg(self.popen.pid, signal.SIGKILL)
            self.popen.wait(5)


def mrc(*args: str, name: str | None = None, env: dict[str, str] | None = None) -> Proc:
    """Start `mrc ARGS...` as a subprocess."""
    return Proc([MRC, *args], name or " ".join(args[:2]), env)


def start_router(port: int | None = None) -> tuple[Proc, str]:
    """`mrc router` on a free port; returns it once it says it is ready, and its endpoint."""
    port = port or free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = mrc("router", "--listen", endpoint, name="router")
    proc.wait_line(lambda s: "ready" in s, 20.0)
    return proc, endpoint
