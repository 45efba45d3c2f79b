"""Supervise a LaunchPlan's processes: dependency order, readiness, restarts, ordered stop."""

from __future__ import annotations

import queue
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import IO, Protocol

from schemas.errors import MrcError
from services.bus import Bus, BusSettings, open_bus
from services.launch.child import Child, ChildError, requested_priority
from services.launch.plan import LaunchPlan, ProcessSpec
from services.launch.readiness import AliveWatcher, LineMatcher, describe

SUPERVISOR = "up"  # the prefix of the supervisor's own lines
_PALETTE = ("cyan", "green", "yellow", "magenta", "blue", "bright_red", "bright_cyan")


class LaunchError(MrcError):
    """A supervised service could not be started (not ready in time, exited early)."""


class Output(Protocol):
    """Where prefixed lines go: `emit(name, text)` may be called from any thread."""

    def emit(self, name: str, text: str) -> None: ...


class PrefixedOutput:
    """Lines as `name | text`, names padded to one width; coloured with rich on a terminal."""

    def __init__(
        self, names: Sequence[str], stream: IO[str] | None = None, color: bool | None = None
    ) -> None:
        self._stream = stream or sys.stdout
        self._width = max((len(n) for n in (*names, SUPERVISOR)), default=0)
        self._lock = threading.Lock()
        use_color = self._stream.isatty() if color is None else color
        self._console = None
        if use_color:
            from rich.console import Console

            self._console = Console(file=self._stream, highlight=False, force_terminal=True)
        self._styles = {n: _PALETTE[i % len(_PALETTE)] for i, n in enumerate(names)}

    def emit(self, name: str, text: str) -> None:
        prefix = f"{name:<{self._width}} |"
        with self._lock:
            if self._console is None:
                self._stream.write(f"{prefix} {text}\n")
                self._stream.flush()
            else:
                from rich.text import Text

                style = "bold" if name == SUPERVISOR else self._styles.get(name, "white")
                self._console.print(Text(prefix, style=style), Text(text), soft_wrap=True)


@dataclass
class _Run:
    """One spawned process of a service (a restart is a new run)."""

    child: Child
    generation: int
    started_at: float
    done: threading.Event = field(default_factory=threading.Event)
    code: int | None = None


@dataclass
class _Child:
    spec: ProcessSpec
    state: str = "pending"  # pending, starting, ready, backoff, exited
    run: _Run | None = None
    generation: int = 0
    first_start: float | None = None
    ever_ready: bool = False
    restarts: int = 0
    quick_failures: int = 0
    restart_at: float | None = None
    code: int | None = None


Event = tuple[object, ...]


class Supervisor:
    """Runs a LaunchPlan as local processes.

    start(): spawn the router, then each service once its dependencies are ready; return when
    every service has been ready (LaunchError, after stopping everything, if one is not ready
    within its timeout or exits first without a restart). wait(): restart per policy until a
    stop request, the `exit_with` service exiting, or nothing left running; then stop() and
    give the exit code. stop(): SIGINT, SIGTERM, SIGKILL after deadlines, in the plan's stop
    order, router last. request_stop() is safe from a signal handler.
    """

    def __init__(
        self,
        plan: LaunchPlan,
        output: Output,
        *,
        exit_with: str | None = None,
        bus_settings: BusSettings | None = None,
        bus_factory: Callable[[BusSettings], Bus] = open_bus,
        cwd: str | None = None,
    ) -> None:
        if exit_with is not None and exit_with not in {p.name for p in plan.processes}:
            raise LaunchError(f"--exit-with: no service '{exit_with}' is being started")
        self.plan = plan
        self.output = output
        self.exit_with = exit_with
        self._bus_settings = bus_settings or BusSettings(connect=(plan.endpoint,))
        if plan.watch_user is not None:  # --secure: watch liveliness as the plan's own user
            self._bus_settings = self._bus_settings.model_copy(
                update={"user": plan.watch_user, "password": plan.watch_password}
            )
        self._bus_factory = bus_factory
        self._cwd = cwd
        self._children = {p.name: _Child(p) for p in plan.processes}
        self._events: queue.SimpleQueue[Event] = queue.SimpleQueue()
        self._watcher: AliveWatcher | None = None
        self._result: int | None = None
        self._stopping = False
        self._stopped = False
        self._hurry = False  # a second stop request: skip to SIGKILL
        self.restarts: dict[str, int] = {}

    # ------------------------------------------------------------ public

    def request_stop(self, why: str = "stop requested") -> None:
        """Ask for an orderly stop (a second request while stopping kills what is left)."""
        if self._stopping:
            self._hurry = True
        self._events.put(("stop", why))

    def run(self) -> int:
        """start() then wait(): the exit code."""
        self.start()
        return self.wait()

    def start(self) -> None:
        """Start everything in dependency order and return once each service was ready."""
        try:
            while self._result is None:
                self._launch_ready_ones()
                if all(c.ever_ready for c in self._children.values()):
                    self._log("all services ready")
                    return
                self._check_deadlines()
                self._process(self._timeout())
        except BaseException:
            self.stop()
            raise

    def wait(self) -> int:
        """Supervise until done; stop everything; the exit code."""
        try:
            while self._result is None:
                self._process(self._timeout())
                self._check_finished()
        finally:
            self.stop()
        return self._result if self._result is not None else 1

    def stop(self) -> None:
        """Stop every process in order, router last (idempotent)."""
        if self._stopped:
            return
        self._stopping = True
        for c in self._children.values():
            if c.state == "backoff":
                c.state, c.restart_at = "exited", None
        try:
            for name in self.plan.stop_order:
                if name == self.plan.router:
                    self._close_watcher()
                self._stop_one(self._children[name])
        finally:
            self._close_watcher()
            self._stopped = True

    def state(self, name: str) -> str:
        """pending, starting, ready, backoff or exited."""
        return self._children[name].state

    # ------------------------------------------------------------ events

    def _process(self, timeout: float) -> None:
        try:
            ev = self._events.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            ev = None
        while ev is not None:
            self._handle(ev)
            try:
                ev = self._events.get_nowait()
            except queue.Empty:
                ev = None
        now = time.monotonic()
        for c in self._children.values():
            if c.state == "backoff" and c.restart_at is not None and now >= c.restart_at:
                c.restart_at = None
                self._spawn(c)

    def _handle(self, ev: Event) -> None:
        kind = ev[0]
        if kind == "stop":
            if self._result is None:
                self._log(f"{ev[1]}: stopping")
                self._result = 0
        elif kind == "exit":
            name, gen, code = str(ev[1]), ev[2], ev[3]
            c = self._children[name]
            if c.run is not None and c.run.generation == gen and isinstance(code, int):
                self._exited(c, code)
        elif kind == "line":
            c = self._children[str(ev[1])]
            if c.generation == ev[2] and c.state == "starting":
                self._ready(c)
        elif kind == "alive":
            robot, service, present = str(ev[1]), str(ev[2]), bool(ev[3])
            for c in self._children.values():
                if c.spec.readiness.alive != service or c.spec.robot != robot:
                    continue
                if present and c.state == "starting":
                    self._ready(c)
                elif not present and c.state == "ready" and not self._stopping:
                    self._log(f"{c.spec.name}: liveliness token gone")

    def _ready(self, c: _Child) -> None:
        c.state = "ready"
        again = " again" if c.ever_ready else ""
        c.ever_ready = True
        took = time.monotonic() - (c.run.started_at if c.run else time.monotonic())
        self._log(
            f"{c.spec.name} ready{again} ({describe(c.spec.readiness, c.spec.robot)}, {took:.2f} s)"
        )
        if (
            c.spec.name == self.plan.router
            and self._watcher is None
            and any(p.readiness.alive for p in self.plan.processes)
        ):
            self._open_watcher()

    def _exited(self, c: _Child, code: int) -> None:
        name = c.spec.name
        c.code = code
        c.state = "exited"
        self._log(f"{name} exited with {_describe_code(code)}")
        if self._stopping:
            return
        if name == self.exit_with:
            self._result = code if code >= 0 else 128 - code
            self._log(f"{name} was --exit-with: stopping the rest, exit code {self._result}")
            return
        assert c.run is not None
        if time.monotonic() - c.run.started_at >= self.plan.backoff.reset:
            c.quick_failures = 0
        policy = c.spec.restart
        if policy.should_restart(code, c.restarts):
            delay = self.plan.backoff.delay(c.quick_failures)
            c.quick_failures += 1
            c.restarts += 1
            self.restarts[name] = c.restarts
            c.state, c.restart_at = "backoff", time.monotonic() + delay
            self._log(f"{name}: restart {c.restarts} in {delay:.2f} s (restart: {policy})")
        elif not c.ever_ready:
            raise LaunchError(
                f"{name} exited with {_describe_code(code)} before it was ready "
                f"(restart: {policy}); see its output above"
            )
        else:
            self._log(f"{name}: not restarted (restart: {policy})")

    # ------------------------------------------------------------ starting

    def _launch_ready_ones(self) -> None:
        for c in self._children.values():
            if c.state != "pending":
                continue
            if all(self._children[d].ever_ready for d in c.spec.depends_on):
                self._spawn(c)

    def _spawn(self, c: _Child) -> None:
        spec = c.spec
        for d in spec.mkdirs:
            d.mkdir(parents=True, exist_ok=True)
        c.generation += 1
        gen = c.generation
        matcher = LineMatcher(spec.readiness.line) if spec.readiness.line else None
        matched = threading.Event()

        def on_line(_stream: str, text: str) -> None:
            self.output.emit(spec.name, text)
            if matcher is not None and not matched.is_set() and matcher(text):
                matched.set()
                self._events.put(("line", spec.name, gen))

        try:
            child = Child(
                spec.name,
                spec.argv,
                env=spec.env,
                on_line=on_line,
                stdin_open=spec.stdin_open,
                cwd=spec.cwd if spec.cwd is not None else self._cwd,
                rt_priority=requested_priority(spec.argv, spec.env),
            )
        except ChildError as exc:
            raise LaunchError(str(exc)) from exc
        now = time.monotonic()
        run = _Run(child, gen, now)
        c.run = run
        c.state = "starting"
        if c.first_start is None:
            c.first_start = now
        what = "restarted" if c.restarts else "started"
        self._log(f"{spec.name} {what} (pid {child.pid}): {' '.join(spec.argv)}")
        threading.Thread(target=self._reap, args=(spec.name, run), daemon=True).start()
        if spec.readiness.alive is None and spec.readiness.line is None:
            self._ready(c)
        elif (
            spec.readiness.alive is not None
            and self._watcher is not None
            and c.restarts == 0
            and self._watcher.present(spec.robot, spec.readiness.alive)
        ):
            self._log(f"{spec.name}: its liveliness token is already there (another instance?)")

    def _reap(self, name: str, run: _Run) -> None:
        code = run.child.popen.wait()
        for t in run.child.pumps:  # print its last lines before saying it exited
            t.join(2.0)
        run.code = code
        run.done.set()
        self._events.put(("exit", name, run.generation, code))

    def _open_watcher(self) -> None:
        def on_change(robot: str, service: str, present: bool) -> None:
            self._events.put(("alive", robot, service, present))

        try:
            self._watcher = AliveWatcher(self._bus_settings, on_change, self._bus_factory)
        except MrcError as exc:
            raise LaunchError(f"cannot watch liveliness on {self.plan.endpoint}: {exc}") from exc

    def _close_watcher(self) -> None:
        if self._watcher is not None:
            self._watcher.close()
            self._watcher = None

    def _timeout(self) -> float:
        now = time.monotonic()
        soonest = now + 0.25
        for c in self._children.values():
            if c.restart_at is not None:
                soonest = min(soonest, c.restart_at)
            if c.state == "starting" and not c.ever_ready and c.first_start is not None:
                soonest = min(soonest, c.first_start + c.spec.readiness.timeout)
        return max(0.0, soonest - now)

    def _check_deadlines(self) -> None:
        now = time.monotonic()
        for c in self._children.values():
            if c.ever_ready or c.first_start is None:
                continue
            if now >= c.first_start + c.spec.readiness.timeout:
                raise LaunchError(
                    f"{c.spec.name}: not ready within {c.spec.readiness.timeout:g} s "
                    f"(waiting for {describe(c.spec.readiness, c.spec.robot)})"
                )

    def _check_finished(self) -> None:
        services = [c for n, c in self._children.items() if n != self.plan.router]
        if self._result is not None or not services:
            return
        if all(c.state == "exited" for c in services):
            failed = [c.spec.name for c in services if c.code != 0]
            self._result = 1 if failed else 0
            why = f"failed: {', '.join(failed)}" if failed else "all exited 0"
            self._log(f"no service left running ({why})")

    # ------------------------------------------------------------ stopping

    def _stop_one(self, c: _Child) -> None:
        run = c.run
        if run is None or run.done.is_set():
            return
        name = c.spec.name
        self._log(f"stopping {name} (SIGINT)")
        run.child.stop(
            timeout=c.spec.stop_timeout,
            term_timeout=self.plan.kill_timeout,
            hurry=lambda: self._hurry,
            on_step=lambda sig: self._log(f"{name} still running: {sig}"),
        )
        run.done.wait(10.0)
        c.state, c.code = "exited", run.code
        self._log(f"{name} stopped ({_describe_code(run.code)})")

    def _log(self, text: str) -> None:
        self.output.emit(SUPERVISOR, text)


def _describe_code(code: int | None) -> str:
    if code is None:
        return "no exit code"
    if code < 0:
        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"code {code}"
