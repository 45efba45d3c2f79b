"""The experiment driver: every trial of a plan through the distributed system.

A router, the recorder and the safety monitor run for the whole study; each round of trials
gets its own simulator, controller and stick reader, serving that round's robots side by
side (lockstep group `round<j>`, or real time). The driver announces each trial with a `run`
start event; the simulator ends it at the goal line or the time limit; the driver then sends
`end`, and the recorder closes the trial's file and says so on `recording`: the study's
results name the files the recorder wrote, never names the driver guessed.

Every service runs the configuration file the driver writes into the study's folder, the
one the `run` events and the logs record, whatever the environment says.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from schemas.codec import decode_as, encode
from schemas.config import Config, config_from_data
from schemas.errors import DecodeError, MrcError, UnknownTopicError
from schemas.messages import RecordingEvent, RunEvent
from schemas.topics import alive_wildcard, key, parse_alive, parse_key, topic
from services.bus import BusSettings, ZenohBus, open_bus
from services.experiment.folder import CONFIG
from services.experiment.plan import Plan, participant_id
from services.launch.child import Child, child_env, mrc_command, requested_priority
from services.ports import free_port
from services.trial import TrialSpec, software_version


class ExperimentError(MrcError):
    """A study could not run: a service failed, or a round did not finish."""


@dataclass(frozen=True)
class StudySettings:
    out_dir: Path  # the study's own folder (services.experiment.folder.new_study_dir)
    lockstep: bool = True
    course: str = "corridor"  # name or file, for the services' start-up checks
    force: bool = False  # run even if Eq. (15) fails for the course
    round_timeout: float = 900.0  # s of wall time a round may take
    ready_timeout: float = 60.0
    close_timeout: float = 60.0  # s for the recorder to close every trial's file
    rt_priority: int = 0  # real time: SCHED_FIFO for every service but the recorder
    console_host: str = "127.0.0.1"  # where a participant's console listens
    console_port: int = 8090  # the first participant's; the next ones count up from it
    hide_condition: bool = False  # the participant's console does not name the condition
    start_timeout: float = 3600.0  # s a participant may take to press Start


@dataclass
class TrialEnd:
    spec: TrialSpec
    kind: str
    t: float
    detail: str


@dataclass(frozen=True)
class TrialResult:
    end: TrialEnd
    file: Path  # where the recorder wrote the trial


@dataclass
class _Watch:
    alive: set[tuple[str, str]] = field(default_factory=set)
    ends: dict[str, TrialEnd] = field(default_factory=dict)  # run id -> how it ended
    go: set[str] = field(default_factory=set)  # run ids whose participant pressed Start
    files: dict[str, Path] = field(default_factory=dict)  # run id -> closed trial file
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
        on_notice: Callable[[str], None] | None = None,
    ) -> None:
        self.plan = plan
        self.cfg = cfg
        self.s = settings
        self.on_trial_end = on_trial_end or (lambda e: None)
        self.on_status = on_status or (lambda s: None)
        self.on_notice = on_notice or self.on_status  # a line the experimenter must see
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.logs = settings.out_dir / "logs"
        self.config_file = settings.out_dir / CONFIG
        self._children: list[Child] = []
        self._watch = _Watch()
        self._specs = {t.run_id: t for t in plan.trials}
        self._consoles: dict[str, Child] = {}  # participant id -> their console

    # --- processes ---------------------------------------------------------------------
    def _start(self, name: str, *args: str) -> Child:
        cmd = [*mrc_command(), *args]
        if args[0] != "router":
            cmd += ["-e", self.endpoint]
        if args[0] not in ("router", "record"):
            cmd += ["--config", str(self.config_file)]
        child = Child(
            name,
            cmd,
            env=child_env(),
            log=self.logs / f"{name}.log",
            rt_priority=requested_priority(cmd, {}),
        )
        self._children.append(child)
        return child

    def _wait(
        self, what: str, pred: Callable[[], bool], timeout: float, watch: list[Child]
    ) -> None:
        deadline = time.monotonic() + timeout
        with self._watch.cond:
            while not pred():
                _check_alive(watch, what)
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
            robot, _ = parse_key(k)
        except (DecodeError, UnknownTopicError):
            return
        spec = self._specs.get(ev.run_id)
        if spec is None or spec.robot != robot:
            return
        if ev.kind == "go":
            with self._watch.cond:
                self._watch.go.add(ev.run_id)
                self._watch.cond.notify_all()
            return
        if ev.kind not in ("goal", "timeout", "abort"):
            return
        end = TrialEnd(spec, ev.kind, ev.t, ev.detail)
        with self._watch.cond:
            if ev.run_id not in self._watch.ends:
                self._watch.ends[ev.run_id] = end
                self.on_trial_end(end)
            self._watch.cond.notify_all()

    def _on_recording(self, k: str, payload: bytes) -> None:
        try:
            ev = decode_as(RecordingEvent, payload, k)
        except DecodeError:
            return
        if ev.kind != "closed" or not ev.run_id:
            return
        with self._watch.cond:
            self._watch.files[ev.run_id] = Path(ev.path)
            self._watch.cond.notify_all()

    # --- the study -----------------------------------------------------------------------
    def run(self) -> list[TrialResult]:
        """Run every round; the trials' ends and files, in the plan's order."""
        self.logs.mkdir(parents=True, exist_ok=True)
        self._write_config()
        router = self._start("router", "router", "--listen", self.endpoint, *self._rt())
        bus = self._open_bus_when_up(router)
        try:
            bus.watch_alive(alive_wildcard("*"), self._on_alive)
            bus.subscribe(topic("run").wildcard(), self._on_run)
            bus.subscribe(topic("recording").wildcard(), self._on_recording)
            rec = self._start("recorder", "record", "--out", str(self.s.out_dir))
            watch = ["--no-stale"] if self.s.lockstep else self._rt()
            saf = self._start("safety", "safety", *watch)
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
            self._wait(
                "the recorder to close every trial's file",
                lambda: all(t.run_id in self._watch.files for t in self.plan.trials),
                self.s.close_timeout,
                [router, rec],
            )
            return [
                TrialResult(self._watch.ends[t.run_id], self._watch.files[t.run_id])
                for t in self.plan.trials
            ]
        finally:
            for c in reversed(self._children):
                if c.name not in ("router",):
                    c.stop()
            bus.close()
            router.stop()

    def _write_config(self) -> None:
        """The configuration every service runs, as the file they are given."""
        text = self.cfg.model_dump_json(indent=2)
        if config_from_data(json.loads(text), str(self.config_file)) != self.cfg:
            raise ExperimentError(f"{self.config_file}: the configuration does not round-trip")
        self.config_file.write_text(text + "\n", encoding="utf-8")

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
        person = participant_id(trials[0].operator)
        round_children = [sim, ctl]
        if person is None:
            stk = self._start(f"stick-{group}", "stick", "--source", "run", *common, *mode, *rt)
            round_children.append(stk)
        else:
            keep = [*keep, self._console(person)]
        try:
            self._wait(
                f"{group}'s services",
                lambda: (
                    {"simulator", "controller"} <= {s for g, s in self._watch.alive if g == group}
                    and all((r, "stick") in self._watch.alive for r in robots)
                ),
                self.s.ready_timeout,
                [*keep, *round_children],
            )
            if person is not None:
                self._wait_for_start(bus, trials[0], j, [*keep, *round_children])
            software = software_version()
            for t in trials:
                ev = t.start_event(0, 0.0, self.cfg, software)
                bus.put(key("run", t.robot), encode(ev))
            self.on_status(f"round {j + 1}/{len(self.plan.rounds)}: running {len(trials)} trials")
            self._wait(
                f"the trials of {group} to end",
                lambda: all(t.run_id in self._watch.ends for t in trials),
                self.s.round_timeout,
                [*keep, *round_children],
            )
            for t in trials:
                end = self._watch.ends[t.run_id]
                place = self.plan.position.get(t.run_id)
                where = "a practice trial" if place is None else f"position {place}"
                why = f"{end.kind}; round {j + 1}, {where} in the operator's order"
                ev = t.event("end", 1, end.t, why)
                bus.put(key("run", t.robot), encode(ev))
        finally:
            for c in reversed(round_children):
                c.stop()
            self._children = [c for c in self._children if c not in round_children]

    # --- people ------------------------------------------------------------------------
    def _console(self, person: str) -> Child:
        """The participant's console, started at their first trial and kept for the study:
        the same page shows each trial's ready screen and drives each trial's robot."""
        child = self._consoles.get(person)
        if child is not None:
            return child
        port = self.s.console_port + len(self._consoles)
        args = ["console", "--robot", person, "--host", self.s.console_host, "--port", str(port)]
        args += ["--course", self.s.course]
        if self.s.hide_condition:
            args.append("--hide-condition")
        child = self._start(f"console-{person}", *args)
        self._consoles[person] = child
        found: list[str] = []

        def url() -> bool:
            assert child.log_path is not None
            text = child.log_path.read_text(encoding="utf-8", errors="replace")
            lines = [ln for ln in text.splitlines() if "open http" in ln]
            found[:] = [ln.split("open ", 1)[1].strip() for ln in lines]
            return bool(found)

        self._wait(f"the console of {person}", url, self.s.ready_timeout, [child])
        self.on_notice(f"participant {person}: open {found[0]}")
        return child

    def _wait_for_start(self, bus: ZenohBus, t: TrialSpec, j: int, watch: list[Child]) -> None:
        """Announce the trial (`ready`, again every second, for a page that opens late) until
        the participant presses Start on the console (`go`)."""
        label = "practice trial" if t.practice else "trial"
        self.on_status(f"round {j + 1}/{len(self.plan.rounds)}: {t.run_id}: waiting for Start")
        theirs = [u for u in self.plan.trials if u.operator == t.operator]
        same = [u for u in theirs if u.practice == t.practice]
        detail = f"{label} {same.index(t) + 1} of {len(same)}"
        what = f"{t.operator} to press Start for {t.run_id}"
        deadline = time.monotonic() + self.s.start_timeout
        seq = 0
        while time.monotonic() < deadline:
            bus.put(key("run", t.robot), encode(t.event("ready", seq, 0.0, detail)))
            seq += 1
            again = time.monotonic() + 1.0
            with self._watch.cond:
                while t.run_id not in self._watch.go and time.monotonic() < again:
                    _check_alive(watch, what)
                    self._watch.cond.wait(0.1)
                if t.run_id in self._watch.go:
                    return
        raise ExperimentError(f"timed out after {self.s.start_timeout:.0f} s waiting for {what}")


def _check_alive(watch: list[Child], what: str) -> None:
    """ExperimentError naming the first child of `watch` that failed."""
    for c in watch:
        code = c.returncode
        if code not in (0, None):
            raise ExperimentError(
                f"{c.name} exited with {code} while waiting for {what}; its log "
                f"{c.log_path}:\n{c.tail()}"
            )
