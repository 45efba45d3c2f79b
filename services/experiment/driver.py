"""The experiment driver: every trial of a plan through the distributed system.

A router, the recorder and the safety monitor run for the whole study; each round of trials
gets its own simulator, controller and stick reader, serving that round's robots side by
side (lockstep group `round<j>`, or real time). The driver announces each trial with a `run`
start event; the simulator ends it at the goal line or the time limit; the driver then sends
`end` (the recorder closes the trial's file) and stops the round.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from schemas.codec import decode_as, encode
from schemas.config import Config
from schemas.errors import DecodeError, MrcError
from schemas.messages import RunEvent
from schemas.topics import key, parse_alive
from services.bus import BusSettings, ZenohBus, open_bus
from services.experiment.plan import Plan
from services.launch.supervisor import mrc_command
from services.ports import free_port
from services.trial import TrialSpec, software_version


class ExperimentError(MrcError):
    """A study could not run: a service failed, or a round did not finish."""


@dataclass(frozen=True)
class StudySettings:
    out_dir: Path
    config_path: Path | None
    lockstep: bool = True
    course: str = "corridor"  # name or file, for the services' start-up checks
    force: bool = False  # run even if Eq. (15) fails for the course
    round_timeout: float = 900.0  # s of wall time a round may take
    ready_timeout: float = 60.0
    rt_priority: int = 0  # real time: SCHED_FIFO for router, simulators, controllers


@dataclass
class TrialEnd:
    spec: TrialSpec
    kind: str
    t: float
    detail: str


class Child:
    """One service process; its output goes to `log` (and never blocks it)."""

    def __init__(self, name: str, args: list[str], log: Path, env: dict[str, str]) -> None:
        self.name = name
        self.log_path = log
        self._log = log.open("ab")
        self.proc = subprocess.Popen(
            args, stdout=self._log, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode

    def tail(self, lines: int = 15) -> str:
        try:
            text = self.log_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])


@dataclass
class _Watch:
    alive: set[tuple[str, str]] = field(default_factory=set)
    ends: dict[str, TrialEnd] = field(default_factory=dict)
    cond: threading.Condition = field(default_factory=threading.Condition)


class Study:
    """Runs a Plan; `on_trial_end(TrialEnd)` is called as each trial ends."""

    def __init__(
        self,
        plan: Plan,
        cfg: Config,
        settings: StudySettings,
        on_trial_end: Callable[[TrialEnd], None] | None = None,
        on_status: Callable[[str], None] | None = None,
    ) -> None:
        self.plan = plan
        self.cfg = cfg
        self.s = settings
        self.on_trial_end = on_trial_end or (lambda e: None)
        self.on_status = on_status or (lambda s: None)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.logs = settings.out_dir / "logs"
        self._children: list[Child] = []
        self._watch = _Watch()
        self._specs = {t.robot: t for t in plan.trials}

    # --- processes ---------------------------------------------------------------------
    def _env(self) -> dict[str, str]:
        env = dict(os.environ)
        for k in ("MRC_ROBOT", "MRC_GROUP", "MRC_CONNECT", "MRC_LOCKSTEP", "MRC_RT_PRIORITY"):
            env.pop(k, None)
        return env

    def _start(self, name: str, *args: str) -> Child:
        cmd = [*mrc_command(), *args]
        if args[0] != "router":
            cmd += ["-e", self.endpoint]
        if self.s.config_path is not None and args[0] not in ("router", "record"):
            cmd += ["--config", str(self.s.config_path)]
        child = Child(name, cmd, self.logs / f"{name}.log", self._env())
        self._children.append(child)
        return child

    def _wait(
        self, what: str, pred: Callable[[], bool], timeout: float, watch: list[Child]
    ) -> None:
        deadline = time.monotonic() + timeout
        with self._watch.cond:
            while not pred():
                for c in watch:
                    if not c.alive() and c.proc.returncode not in (0, None):
                        raise ExperimentError(
                            f"{c.name} exited with {c.proc.returncode} while waiting for "
                            f"{what}; its log {c.log_path}:\n{c.tail()}"
                        )
                if time.monotonic() > deadline:
                    raise ExperimentError(f"timed out after {timeout:.0f} s waiting for {what}")
                self._watch.cond.wait(0.1)

    # --- bus ---------------------------------------------------------------------------
    def _on_alive(self, k: str, up: bool) -> None:
        parsed = parse_alive(k)
        if parsed is None:
            return
        with self._watch.cond:
            (self._watch.alive.add if up else self._watch.alive.discard)(parsed)
            self._watch.cond.notify_all()

    def _on_run(self, k: str, payload: bytes) -> None:
        try:
            ev = decode_as(RunEvent, payload, k)
        except DecodeError:
            return
        robot = k.split("/")[1]
        spec = self._specs.get(robot)
        if spec is None or ev.kind not in ("goal", "timeout", "abort"):
            return
        end = TrialEnd(spec, ev.kind, ev.t, ev.detail)
        with self._watch.cond:
            if robot not in self._watch.ends:
                self._watch.ends[robot] = end
                self.on_trial_end(end)
            self._watch.cond.notify_all()

    # --- the study -----------------------------------------------------------------------
    def run(self) -> list[TrialEnd]:
        self.logs.mkdir(parents=True, exist_ok=True)
        router = self._start("router", "router", "--listen", self.endpoint, *self._rt())
        bus = self._open_bus_when_up(router)
        try:
            bus.watch_alive("mrc/*/alive/*", self._on_alive)
            bus.subscribe("mrc/*/run", self._on_run)
            rec = self._start("recorder", "record", "--out", str(self.s.out_dir))
            saf = self._start("safety", "safety", *([] if not self.s.lockstep else ["--no-stale"]))
            self.on_status("waiting for the recorder and the safety monitor")
            self._wait(
                "recorder and safety monitor",
                lambda: (
                    any(s == "recorder" for _, s in self._watch.alive)
                    and any(s == "safety" for _, s in self._watch.alive)
                ),
                self.s.ready_timeout,
                [router, rec, saf],
            )
            for j, trials in enumerate(self.plan.rounds):
                self._round(bus, j, trials, [router, rec, saf])
            return [self._watch.ends[t.robot] for t in self.plan.trials]
        finally:
            for c in reversed(self._children):
                if c.name not in ("router",):
                    c.stop()
            bus.close()
            router.stop()

    def _open_bus_when_up(self, router: Child) -> ZenohBus:
        deadline = time.monotonic() + self.s.ready_timeout
        last: Exception | None = None
        while time.monotonic() < deadline:
            if not router.alive():
                raise ExperimentError(f"router exited: {router.tail()}")
            try:
                return open_bus(BusSettings(connect=(self.endpoint,), open_timeout=2.0))
            except MrcError as exc:
                last = exc
                time.sleep(0.1)
        raise ExperimentError(f"router at {self.endpoint} not reachable: {last}")

    def _rt(self) -> list[str]:
        """Real time only: a lockstep tick is a chain of hand-offs, which SCHED_FIFO slows."""
        if self.s.lockstep or not self.s.rt_priority:
            return []
        return ["--rt-priority", str(self.s.rt_priority)]

    def _round(self, bus: ZenohBus, j: int, trials: list[TrialSpec], keep: list[Child]) -> None:
        group = f"round{j + 1}"
        robots = [t.robot for t in trials]
        common = ["--group", group, *[a for r in robots for a in ("--robot", r)]]
        mode = ["--lockstep"] if self.s.lockstep else ["--realtime"]
        rt = self._rt()
        self.on_status(f"round {j + 1}/{len(self.plan.rounds)}: starting services")
        course = ["--course", self.s.course]
        sim = self._start(
            f"simulator-{group}",
            "simulator",
            *common,
            *mode,
            *rt,
            *course,
            "--await-runs",
            "--exit-when-done",
        )
        ctl = self._start(
            f"controller-{group}",
            "controller",
            *common,
            *mode,
            *rt,
            *course,
            *(["--force"] if self.s.force else []),
            "--await-runs",
        )
        stk = self._start(f"stick-{group}", "stick", "--source", "run", *common, *mode)
        round_children = [sim, ctl, stk]
        try:
            self._wait(
                f"{group}'s services",
                lambda: (
                    {("simulator"), ("controller"), ("stick")}
                    <= {s for g, s in self._watch.alive if g == group}
                ),
                self.s.ready_timeout,
                [*keep, *round_children],
            )
            software = software_version()
            for t in trials:
                ev = t.start_event(0, 0.0, self.cfg, software)
                bus.put(key("run", t.robot), encode(ev))
            self.on_status(f"round {j + 1}/{len(self.plan.rounds)}: running {len(trials)} trials")
            self._wait(
                f"the trials of {group} to end",
                lambda: all(r in self._watch.ends for r in robots),
                self.s.round_timeout,
                [*keep, *round_children],
            )
            for t in trials:
                end = self._watch.ends[t.robot]
                place = self.plan.position[t.run_id]
                ev = RunEvent(
                    seq=1,
                    t=end.t,
                    run_id=t.run_id,
                    operator=t.operator,
                    condition=t.condition,
                    course=t.course_name,
                    seed=t.seed,
                    kind="end",
                    detail=f"{end.kind}; round {j + 1}, position {place} in the operator's order",
                )
                bus.put(key("run", t.robot), encode(ev))
        finally:
            for c in reversed(round_children):
                c.stop()
            self._children = [c for c in self._children if c not in round_children]
