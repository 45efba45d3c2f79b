"""Test support for trials: a short course, stick scripts, a bus collector, one lockstep trial.

`run_lockstep_trial` runs one trial through real `mrc simulator|controller|stick` processes
in lockstep, the way `Study._round` does, and returns every message of the robot as seen by
a Zenoh subscriber on `mrc/R/**`, in arrival order.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from schemas.codec import decode, encode
from schemas.config import Config
from schemas.errors import MrcError
from schemas.messages import Message, RunEvent
from schemas.topics import key
from services.bus import BusSettings, ZenohBus, open_bus
from services.trial import TrialSpec, software_version
from tests.support.procs import Proc, mrc, wait_until

# A straight corridor 0.64 m wide with the goal line 1.8 m ahead of the start: the fast
# synthetic operators cross it in about 2 s of simulated time, the slow ones time out. It is
# narrow enough that the IR sensors at ±50° see the walls from the centreline (0.27 m), so
# their readings take part in every trial.
GOAL_X = 1.8  # m
HALF_WIDTH = 0.32  # m
TIME_LIMIT = 3.5  # s
SHORT_COURSE = f"""\
name: short
description: straight corridor, {2 * HALF_WIDTH} m wide, goal line {GOAL_X} m ahead
time_limit: {TIME_LIMIT}
start: {{x: 0.0, y: 0.0, phi: 0.0}}
goal: [[{GOAL_X}, -{HALF_WIDTH}], [{GOAL_X}, {HALF_WIDTH}]]
walls:
  - [[-0.5, {HALF_WIDTH}], [3.0, {HALF_WIDTH}]]
  - [[-0.5, -{HALF_WIDTH}], [3.0, -{HALF_WIDTH}]]
  - [[-0.5, -{HALF_WIDTH}], [-0.5, {HALF_WIDTH}]]
centreline: [[0.0, 0.0], [3.0, 0.0]]
"""
# A bend narrow enough for a4's memory and turning guard to take part (walls within its
# reach): 0.6 m wide, 1.2 m straight, a left bend, 1.2 m to the goal line.
BEND_COURSE = """\
name: bend
description: 0.6 m wide corridor with one left bend
time_limit: 30.0
start: {x: 0.0, y: 0.0, phi: 0.0}
goal: [[1.2, 1.2], [1.8, 1.2]]
walls:
  - [[-0.5, 0.3], [1.2, 0.3], [1.2, 1.6]]
  - [[-0.5, -0.3], [1.8, -0.3], [1.8, 1.6]]
  - [[-0.5, -0.3], [-0.5, 0.3]]
centreline: [[0.0, 0.0], [1.5, 0.0], [1.5, 1.6]]
"""
END_KINDS = ("goal", "timeout", "abort")


def write_course(directory: Path) -> Path:
    """The short course as a file in `directory`."""
    path = directory / "short.yaml"
    path.write_text(SHORT_COURSE, encoding="utf-8")
    return path


def write_straight_script(directory: Path, stick: float, duration: float) -> Path:
    """A CSV stick script: both sticks at `stick` from t = 0 to `duration` s, then released."""
    path = directory / "straight.csv"
    path.write_text(
        f"# interpolate: hold\nt,left,right\n0.0,{stick},{stick}\n{duration},{stick},{stick}\n",
        encoding="utf-8",
    )
    return path


def short_spec(
    operator: str = "10",
    condition: str = "a3",
    seed: int = 7,
    robot: str = "r7",
    run_id: str = "short-run",
    course: str = SHORT_COURSE,
) -> TrialSpec:
    """A trial on the short course (or another course's text)."""
    assert condition in ("a1", "a2", "a3", "a4")
    return TrialSpec(
        run_id=run_id,
        robot=robot,
        operator=operator,
        condition=condition,  # type: ignore[arg-type]
        course_name="short" if course == SHORT_COURSE else "bend",
        course_text=course,
        seed=seed,
    )


@dataclass
class Received:
    """One sample as the collector got it: key, decoded message, monotonic arrival time (s)."""

    key: str
    msg: Message
    at: float


@dataclass
class Collector:
    """Every sample on `mrc/{robot}/**`, decoded; payloads that fail decoding are kept too."""

    bus: ZenohBus
    robot: str
    received: list[Received] = field(default_factory=list)
    bad: list[tuple[str, str]] = field(default_factory=list)  # (key, error)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _sync: set[str] = field(default_factory=set)

    def start(self) -> None:
        self.bus.subscribe(f"mrc/{self.robot}/**", self._on_sample)
        self.bus.subscribe("mrctest/sync/*", self._on_sync)

    def _on_sample(self, k: str, payload: bytes) -> None:
        at = time.monotonic()
        try:
            msg = decode(k, payload)
        except MrcError as exc:
            with self._lock:
                self.bad.append((k, str(exc)))
            return
        with self._lock:
            self.received.append(Received(k, msg, at))

    def _on_sync(self, k: str, payload: bytes) -> None:
        with self._lock:
            self._sync.add(k)

    def snapshot(self) -> list[Received]:
        with self._lock:
            return list(self.received)

    def messages(self) -> list[tuple[str, Message]]:
        """(key, message) in arrival order."""
        return [(r.key, r.msg) for r in self.snapshot()]

    def of(self, name: str) -> list[Message]:
        """The messages of topic `name` (`truth`, `motor`, ...), in arrival order."""
        k = key(name, self.robot)
        return [r.msg for r in self.snapshot() if r.key == k]

    def count(self, name: str) -> int:
        return len(self.of(name))

    def wait_for(self, pred: Callable[[], bool], timeout: float, what: str) -> None:
        wait_until(pred, timeout, what, poll=0.02)

    def flush(self, endpoint: str, timeout: float = 10.0) -> None:
        """Wait until everything the router had before now has reached this collector.

        A sentinel put from another session goes through the router and behind everything
        already queued there for this session (one link, in order).
        """
        name = f"mrctest/sync/{uuid.uuid4().hex}"
        other = open_bus(BusSettings(connect=(endpoint,)))
        try:

            def arrived() -> bool:
                other.put(name, b"sync")
                with self._lock:
                    return name in self._sync

            wait_until(arrived, timeout, "the collector's sync sentinel", poll=0.05)
        finally:
            other.close()


@contextmanager
def collecting(endpoint: str, robot: str) -> Iterator[Collector]:
    """A Collector on its own Zenoh session; closed afterwards."""
    bus = open_bus(BusSettings(connect=(endpoint,)))
    try:
        c = Collector(bus, robot)
        c.start()
        yield c
    finally:
        bus.close()


def wait_alive(bus: ZenohBus, group: str, services: Sequence[str], timeout: float) -> None:
    """Block until `mrc/{group}/alive/{service}` is up for every service."""
    up: set[str] = set()
    lock = threading.Lock()

    def on_alive(k: str, is_up: bool) -> None:
        with lock:
            (up.add if is_up else up.discard)(k.rsplit("/", 1)[-1])

    handle = bus.watch_alive(f"mrc/{group}/alive/*", on_alive)
    try:

        def ready() -> bool:
            with lock:
                return set(services) <= up

        wait_until(ready, timeout, f"liveliness of {', '.join(services)} in group {group}")
    finally:
        handle.close()


def describe(procs: Sequence[Proc]) -> str:
    """Exit codes and the last stderr lines of `procs`, for a failure message."""
    return "\n".join(f"{p.name}: exit={p.popen.poll()} stderr={p.lines('err')[-8:]}" for p in procs)


@dataclass
class LockstepRun:
    """What one distributed lockstep trial gave."""

    messages: list[tuple[str, Message]]  # every message of the robot, in arrival order
    end: RunEvent  # the simulator's goal / timeout event
    wall: float  # s from the run start event to the simulator's exit
    exit_codes: dict[str, int]

    def of(self, name: str, robot: str) -> list[Message]:
        k = key(name, robot)
        return [m for kk, m in self.messages if kk == k]


def run_lockstep_trial(
    endpoint: str,
    spec: TrialSpec,
    cfg: Config,
    group: str,
    timeout: float = 60.0,
    env: dict[str, str] | None = None,
) -> LockstepRun:
    """One trial through `mrc simulator|controller|stick --lockstep` on router `endpoint`."""
    common = ["--lockstep", "--group", group, "--robot", spec.robot, "-e", endpoint]
    with collecting(endpoint, spec.robot) as col:
        procs = [
            mrc(
                "simulator", *common, "--await-runs", "--exit-when-done", name="simulator", env=env
            ),
            mrc("controller", *common, "--await-runs", name="controller", env=env),
            mrc("stick", "--source", "run", *common, name="stick", env=env),
        ]
        sim, ctl, stk = procs
        try:
            wait_alive(col.bus, group, ("simulator", "controller", "stick"), 30.0)
            start = spec.start_event(0, 0.0, cfg, software_version())
            col.bus.put(key("run", spec.robot), encode(start))
            t0 = time.monotonic()

            def ended() -> bool:
                if any(not p.alive() and p.popen.returncode != 0 for p in procs):
                    raise AssertionError(f"a service failed:\n{describe(procs)}")
                return any(isinstance(m, RunEvent) and m.kind in END_KINDS for m in col.of("run"))

            col.wait_for(ended, timeout, f"the end of run {spec.run_id}")
            sim.popen.wait(20.0)
            wall = time.monotonic() - t0
            codes = {"simulator": int(sim.popen.returncode)}
            codes["controller"] = ctl.stop()
            codes["stick"] = stk.stop()
            col.flush(endpoint)
        finally:
            for p in procs:
                p.kill()
        ends = [m for m in col.of("run") if isinstance(m, RunEvent) and m.kind in END_KINDS]
        assert not col.bad, f"undecodable messages: {col.bad[:5]}"
        return LockstepRun(col.messages(), ends[0], wall, codes)


def start_realtime(
    endpoint: str, robot: str, course: Path, script: Path, env: dict[str, str] | None = None
) -> dict[str, Proc]:
    """`mrc simulator`, `mrc controller` and `mrc stick --source script:FILE` in real time
    on router `endpoint`."""
    common = ["--realtime", "--robot", robot, "-e", endpoint]
    return {
        "simulator": mrc("simulator", "--course", str(course), *common, env=env),
        "controller": mrc("controller", *common, name="controller", env=env),
        "stick": mrc("stick", "--source", f"script:{script}", *common, name="stick", env=env),
    }


def stop_all(procs: dict[str, Proc]) -> None:
    """SIGINT each (then SIGKILL); never leaves a process behind."""
    for p in procs.values():
        try:
            p.stop(5.0)
        finally:
            p.kill()


def rates(
    received: Sequence[Received], key_of: dict[str, str], t0: float, t1: float
) -> dict[str, float]:
    """Messages per second of each topic (name -> key) by arrival time within [t0, t1)."""
    span = t1 - t0
    out = {}
    for name, k in key_of.items():
        n = sum(1 for r in received if r.key == k and t0 <= r.at < t1)
        out[name] = n / span
    return out
