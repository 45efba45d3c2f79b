"""The supervisor with a LaunchPlan of tiny real child processes (`python -c`), readiness by
a printed line: start order by depends_on, restart policies with backoff, exit_with's code,
the ordered stop (SIGINT first, SIGTERM and SIGKILL after the stop timeouts, router last)
and a second stop request that hurries."""

from __future__ import annotations

import re
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path

import pytest

from services.bus import MemoryBus
from services.launch.child import child_env
from services.launch.plan import Backoff, LaunchPlan, ProcessSpec, Readiness, RestartPolicy
from services.launch.supervisor import SUPERVISOR, LaunchError, Supervisor
from tests.support.procs import wait_until

# A service: signal handlers first (so that a stop after its ready line finds them), then,
# if asked, whether a file exists (NEED), a pause (DELAY s), a file made (MARK), the ready
# line, and a wait for signals. polite: exits 0 on SIGINT; term: ignores SIGINT, exits 0 on
# SIGTERM; stubborn: ignores both (only SIGKILL ends it). It says what it got.
SERVICE = """
import os, signal, sys, time
name, mode = sys.argv[1], sys.argv[2]
def on_int(signum, frame):
    print(name, "got SIGINT", flush=True)
    if mode == "polite":
        sys.exit(0)
def on_term(signum, frame):
    print(name, "got SIGTERM", flush=True)
    if mode != "stubborn":
        sys.exit(0)
signal.signal(signal.SIGINT, on_int)
signal.signal(signal.SIGTERM, on_term)
need = os.environ.get("NEED")
if need:
    print(name, "found mark:", os.path.exists(need), flush=True)
if os.environ.get("DELAY"):
    time.sleep(float(os.environ["DELAY"]))
if os.environ.get("MARK"):
    open(os.environ["MARK"], "w").close()
print(name, "ready", flush=True)
while True:
    signal.pause()
"""

# A service that ends by itself: says so, then runs ACTION (`sys.exit(3)`, a signal...).
ENDS = """
import os, signal, sys
print(sys.argv[1], "ready", flush=True)
exec(sys.argv[2])
"""

NO_RESTART = RestartPolicy()
DEFAULT_BACKOFF = Backoff()


class Lines:
    """What the supervisor emits (its own lines under SUPERVISOR, its children's under their
    names), with the monotonic time of each."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: list[tuple[float, str, str]] = []

    def emit(self, name: str, text: str) -> None:
        with self._lock:
            self._items.append((time.monotonic(), name, text))

    @property
    def items(self) -> list[tuple[float, str, str]]:
        with self._lock:
            return list(self._items)

    def own(self) -> list[str]:
        """The supervisor's own lines, in order."""
        return [text for _, name, text in self.items if name == SUPERVISOR]

    def of(self, name: str) -> list[str]:
        return [text for _, n, text in self.items if n == name]

    def first(self, name: str, pattern: str) -> int:
        """Index in `items` of the first line of `name` matching `pattern`."""
        for i, (_, n, text) in enumerate(self.items):
            if n == name and re.search(pattern, text):
                return i
        raise AssertionError(f"no line of {name} matches /{pattern}/: {self.items}")

    def has(self, name: str, pattern: str) -> bool:
        return any(n == name and re.search(pattern, t) for _, n, t in self.items)


def service(
    name: str,
    mode: str = "polite",
    *,
    deps: tuple[str, ...] = ("router",),
    env: Mapping[str, str] | None = None,
    stop_timeout: float = 30.0,
) -> ProcessSpec:
    return ProcessSpec(
        name=name,
        argv=(sys.executable, "-c", SERVICE, name, mode),
        env=child_env(env),
        depends_on=deps,
        readiness=Readiness(line=rf"^{name} ready$", timeout=60.0),
        stop_timeout=stop_timeout,
    )


def ending(
    name: str,
    action: str,
    restart: RestartPolicy = NO_RESTART,
    ready_line: bool = True,
    deps: tuple[str, ...] = ("router",),
) -> ProcessSpec:
    return ProcessSpec(
        name=name,
        argv=(sys.executable, "-c", ENDS, name, action),
        env=child_env(),
        depends_on=deps,
        restart=restart,
        readiness=Readiness(line=rf"^{name} ready$", timeout=60.0) if ready_line else Readiness(),
    )


def plan(
    *services: ProcessSpec,
    stop_order: tuple[str, ...] | None = None,
    kill_timeout: float = 5.0,
    backoff: Backoff = DEFAULT_BACKOFF,
) -> LaunchPlan:
    router = service("router", deps=())
    names = tuple(s.name for s in services)
    return LaunchPlan(
        processes=(router, *services),
        stop_order=(*(stop_order or tuple(reversed(names))), "router"),
        endpoint="tcp/127.0.0.1:7447",  # never dialled: no service is ready by liveliness
        router="router",
        kill_timeout=kill_timeout,
        backoff=backoff,
    )


def supervisor(p: LaunchPlan, out: Lines, exit_with: str | None = None) -> Supervisor:
    return Supervisor(p, out, exit_with=exit_with, bus_factory=lambda _s: MemoryBus())


def test_a_dependant_starts_only_after_its_dependency_printed_its_ready_line(
    tmp_path: Path,
) -> None:
    mark = tmp_path / "b.mark"  # made by b just before its ready line
    out = Lines()
    p = plan(
        service("b", env={"DELAY": "0.3", "MARK": str(mark)}),
        service("c", deps=("router", "b"), env={"NEED": str(mark)}),
    )
    sup = supervisor(p, out)
    try:
        sup.start()
        assert {sup.state(n) for n in ("router", "b", "c")} == {"ready"}
    finally:
        sup.stop()
    # In the supervisor's log: each one started only once what it depends on was ready.
    assert out.first(SUPERVISOR, r"^router ready") < out.first(SUPERVISOR, r"^b started")
    assert out.first("b", r"^b ready$") < out.first(SUPERVISOR, r"^b ready")
    assert out.first(SUPERVISOR, r"^b ready") < out.first(SUPERVISOR, r"^c started")
    # And from c's side: b's mark (made just before b's ready line) was there when c began.
    assert out.of("c")[0] == "c found mark: True"
    assert out.own()[-1] == "router stopped (code 0)"


def test_on_failure_restarts_with_backoff_and_no_does_not(tmp_path: Path) -> None:
    backoff = Backoff(initial=0.1, maximum=0.15, reset=30.0)
    out = Lines()
    p = plan(
        ending("crasher", "sys.exit(3)", RestartPolicy("on-failure", max_retries=2), False),
        ending("once", "sys.exit(4)", RestartPolicy("no"), False),
        ending("clean", "sys.exit(0)", RestartPolicy("on-failure"), False),
        backoff=backoff,
    )
    sup = supervisor(p, out)
    code = sup.run()  # every service ends by itself: wait() returns when none is left
    assert code == 1  # some failed
    assert sup.restarts == {"crasher": 2}
    own = out.own()
    assert sum(bool(re.match(r"crasher (started|restarted) ", ln)) for ln in own) == 3
    assert sum(bool(re.match(r"once (started|restarted) ", ln)) for ln in own) == 1
    assert sum(bool(re.match(r"clean (started|restarted) ", ln)) for ln in own) == 1
    # Delays initial · 2^k, at most `maximum`: 0.1 s, then 0.15 s (not 0.2).
    delays = [backoff.delay(k) for k in range(2)]
    assert delays == [0.1, 0.15]
    assert "crasher: restart 1 in 0.10 s (restart: on-failure:2)" in own
    assert "crasher: restart 2 in 0.15 s (restart: on-failure:2)" in own
    assert "crasher: not restarted (restart: on-failure:2)" in own
    assert "once: not restarted (restart: no)" in own
    assert "clean: not restarted (restart: on-failure)" in own  # exit 0 is no failure
    assert own.count("crasher exited with code 3") == 3
    # Each restart waited at least its delay after the exit before it.
    items = out.items
    exits = [t for t, n, s in items if n == SUPERVISOR and s == "crasher exited with code 3"]
    restarts = [t for t, n, s in items if n == SUPERVISOR and s.startswith("crasher restarted")]
    assert len(restarts) == 2
    for exited, restarted, delay in zip(exits, restarts, delays, strict=False):
        assert restarted - exited >= delay
    assert {sup.state(n) for n in ("crasher", "once", "clean")} == {"exited"}
    assert out.own()[-1] == "router stopped (code 0)"


@pytest.mark.parametrize(
    ("action", "expected"),
    [("sys.exit(7)", 7), ("os.kill(os.getpid(), signal.SIGTERM)", 128 + 15)],
)
def test_exit_with_gives_the_exit_code_of_that_service(action: str, expected: int) -> None:
    out = Lines()
    # job starts once other is ready (its handlers are in): the stop it causes is orderly.
    p = plan(service("other"), ending("job", action, deps=("router", "other")))
    sup = supervisor(p, out, exit_with="job")
    assert sup.run() == expected
    assert out.has(SUPERVISOR, rf"^job was --exit-with: stopping the rest, exit code {expected}$")
    assert "other got SIGINT" in out.of("other")  # the rest stopped, in order
    own = out.own()
    assert own.index("other stopped (code 0)") < own.index("router stopped (code 0)")


def test_exit_with_an_unknown_service_is_refused() -> None:
    with pytest.raises(LaunchError, match="no service 'nope'"):
        supervisor(plan(service("a")), Lines(), exit_with="nope")


def test_stop_follows_the_stop_order_router_last_and_escalates() -> None:
    out = Lines()
    p = plan(
        service("polite"),
        service("term", "term", stop_timeout=0.3),
        service("stubborn", "stubborn", stop_timeout=0.3),
        stop_order=("term", "polite", "stubborn"),  # not the reverse of the start order
        kill_timeout=3.0,  # from SIGTERM to SIGKILL
    )
    sup = supervisor(p, out)
    try:
        sup.start()
    finally:
        sup.stop()
    own = [ln for ln in out.own() if re.match(r"^(stopping|\w+ still running|\w+ stopped)", ln)]
    assert own == [
        "stopping term (SIGINT)",
        "term still running: SIGTERM",  # it ignored SIGINT for its stop timeout
        "term stopped (code 0)",  # and went on SIGTERM
        "stopping polite (SIGINT)",
        "polite stopped (code 0)",
        "stopping stubborn (SIGINT)",
        "stubborn still running: SIGTERM",
        "stubborn still running: SIGKILL",  # it ignored SIGTERM for the kill timeout
        "stubborn stopped (signal SIGKILL)",
        "stopping router (SIGINT)",
        "router stopped (code 0)",
    ]
    assert out.of("polite")[-1] == "polite got SIGINT"
    assert out.of("term")[-1] == "term got SIGTERM"
    assert out.of("router")[-1] == "router got SIGINT"
    assert {sup.state(n) for n in ("term", "polite", "stubborn", "router")} == {"exited"}
    sup.stop()  # idempotent
    assert out.own()[-1] == "router stopped (code 0)"


def test_a_second_stop_request_hurries_past_the_stop_timeouts() -> None:
    out = Lines()
    slow = 120.0  # s: what an orderly stop of the stubborn service would wait, twice over
    p = plan(service("stubborn", "stubborn", stop_timeout=slow), kill_timeout=slow)
    sup = supervisor(p, out)
    codes: list[int] = []
    runner = threading.Thread(target=lambda: codes.append(sup.run()), daemon=True)
    runner.start()
    try:
        wait_until(lambda: "all services ready" in out.own(), 60.0, "every service ready")
        sup.request_stop("first request")
        wait_until(lambda: "stopping stubborn (SIGINT)" in out.own(), 60.0, "the stop to begin")
        assert runner.is_alive()  # waiting out the stubborn service's stop timeout
        hurried = time.monotonic()
        sup.request_stop("second request")
        wait_until(lambda: not runner.is_alive(), 60.0, "the hurried stop to finish")
    finally:
        if runner.is_alive():
            sup.request_stop("cleanup")
            runner.join(60.0)
    assert time.monotonic() - hurried < slow  # far from 2 x 120 s of deadlines
    assert codes == [0]  # a requested stop
    own = out.own()
    i = own.index("stopping stubborn (SIGINT)")
    assert own[i + 1 : i + 4] == [
        "stubborn still running: SIGTERM",
        "stubborn still running: SIGKILL",
        "stubborn stopped (signal SIGKILL)",
    ]
    assert own[-1].startswith("router stopped")
