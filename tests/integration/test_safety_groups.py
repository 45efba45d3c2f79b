"""The safety monitor as a process on a real router: when one group's controller dies, the
e-stop goes to that group's robots only, not to robots another controller still serves; a
topic that goes quiet is reported stale and e-stops its robot alone, until it comes back."""

from __future__ import annotations

import threading
import time

import pytest

from schemas.codec import decode_as, encode
from schemas.messages import (
    EncoderReading,
    IrScan,
    Message,
    MotorCommand,
    SafetyEvent,
    StickInput,
    TruthState,
)
from schemas.topics import key
from services.bus import BusSettings, open_bus
from tests.support.procs import Proc, mrc, wait_until
from tests.support.trials import wait_alive

pytestmark = pytest.mark.slow

GROUPS = {"gA": ("a1", "a2"), "gB": ("b1",)}


def _touching(seq: int) -> TruthState:
    """A robot against a wall: the monitor reports a collision, so it knows the robot."""
    return TruthState(
        seq=seq, t=0.0, x=0.0, y=0.0, phi=0.0, v=0.0, omega=0.0, accel=0.0, lat_accel=0.0,
        tilt=0.0, slide=0.0, toppled=False, contact=True, clearance=0.0,
    )  # fmt: skip


def test_a_lost_group_estops_its_own_robots_only(endpoint: str) -> None:
    bus = open_bus(BusSettings(connect=(endpoint,)))
    events: list[tuple[float, str, SafetyEvent]] = []
    lock = threading.Lock()

    def on_event(k: str, payload: bytes) -> None:
        msg = decode_as(SafetyEvent, payload, k)
        with lock:
            events.append((time.monotonic(), k.split("/")[1], msg))

    def of(robot: str, kind: str, phase: str = "start") -> list[tuple[float, SafetyEvent]]:
        with lock:
            want = (kind, phase)
            return [(at, e) for at, r, e in events if r == robot and (e.kind, e.phase) == want]

    procs: dict[str, Proc] = {}
    try:
        bus.subscribe("mrc/*/safety", on_event)
        procs["safety"] = mrc("safety", "-e", endpoint, name="safety")
        wait_alive(bus, "r1", ["safety"], 30.0)
        for g, robots in GROUPS.items():
            args = [a for r in robots for a in ("--robot", r)]
            procs[g] = mrc("controller", "--group", g, *args, "-e", endpoint, name=f"ctl-{g}")
        for g, robots in GROUPS.items():
            wait_alive(bus, g, ["controller"], 30.0)
            for r in robots:  # a service of several robots declares a token per robot
                wait_alive(bus, r, ["controller"], 30.0)
        everyone = [r for rs in GROUPS.values() for r in rs]
        for i, r in enumerate(everyone):
            bus.put(key("truth", r), encode(_touching(i)))
        wait_until(
            lambda: all(of(r, "collision") for r in everyone), 10.0, "the monitor knowing robots"
        )

        procs["gA"].kill()
        wait_until(
            lambda: all(of(r, "estop") for r in GROUPS["gA"]), 10.0, "e-stops of gA's robots"
        )
        killed_b = time.monotonic()
        procs["gB"].kill()
        wait_until(lambda: bool(of("b1", "estop")), 10.0, "the e-stop of gB's robot")
        # b1 kept its controller while gA's went: its first e-stop came with gB's loss.
        first_b1 = min(at for at, _ in of("b1", "estop"))
        assert first_b1 > killed_b, "b1 was e-stopped for the loss of another group's controller"
        for _, e in of("b1", "service_lost"):
            assert "gA" not in e.detail, e.detail
        for r in GROUPS["gA"]:
            [(_, lost)] = of(r, "service_lost")[:1]
            assert "controller lost" in lost.detail
    finally:
        for p in procs.values():
            p.stop()
            p.kill()
        bus.close()


def _beat(robot: str, seq: int, topics: set[str]) -> list[tuple[str, Message]]:
    t = seq * 0.005
    msgs: dict[str, Message] = {
        "encoders": EncoderReading(seq=seq, t=t, count_l=0, count_r=0),
        "motor": MotorCommand(seq=seq, t=t, torque_l=0.0, torque_r=0.0),
        "ir": IrScan(seq=seq, t=t, ranges=[None], angles=[0.0]),
        "stick": StickInput(seq=seq, t=t, left=0.0, right=0.0),
        "truth": _touching(seq).model_copy(update={"t": t, "contact": False, "clearance": 1.0}),
    }
    return [(key(n, robot), m) for n, m in msgs.items() if n in topics]


def test_a_quiet_topic_is_stale_and_estops_its_robot_until_it_returns(endpoint: str) -> None:
    bus = open_bus(BusSettings(connect=(endpoint,)))
    events: list[tuple[str, SafetyEvent]] = []
    lock = threading.Lock()

    def on_event(k: str, payload: bytes) -> None:
        with lock:
            events.append((k.split("/")[1], decode_as(SafetyEvent, payload, k)))

    def of(robot: str, kind: str, phase: str) -> list[SafetyEvent]:
        with lock:
            return [e for r, e in events if r == robot and (e.kind, e.phase) == (kind, phase)]

    all_topics = {"encoders", "motor", "ir", "stick", "truth"}
    topics = {"s1": set(all_topics), "s2": set(all_topics)}
    quiet = threading.Event()
    done = threading.Event()

    def publish() -> None:
        seq = 0
        next_at = time.monotonic()
        while not done.is_set():
            topics["s1"] = all_topics - {"encoders"} if quiet.is_set() else set(all_topics)
            for robot, names in topics.items():
                for k, m in _beat(robot, seq, names):
                    bus.put(k, encode(m))
            seq += 1
            next_at += 0.005  # 200 Hz: well inside the 0.25 s timeout
            time.sleep(max(0.0, next_at - time.monotonic()))

    feeder = threading.Thread(target=publish, daemon=True)
    proc: Proc | None = None
    try:
        bus.subscribe("mrc/*/safety", on_event)
        feeder.start()
        proc = mrc("safety", "-e", endpoint, name="safety")
        wait_alive(bus, "r1", ["safety"], 30.0)
        # Every topic of both robots heard: nothing stale over four timeouts (an observation
        # window for something that must not happen, not a wait for something that must).
        started = time.monotonic()
        wait_until(lambda: time.monotonic() - started > 1.0, 5.0, "a second of traffic")
        with lock:
            early = [(r, e.kind, e.detail) for r, e in events if e.kind in ("stale", "estop")]
        assert early == [], early

        quiet.set()
        wait_until(lambda: bool(of("s1", "estop", "start")), 5.0, "s1's e-stop for encoders")
        [stale] = of("s1", "stale", "start")
        assert stale.detail.startswith("encoders"), stale.detail
        assert "stale:encoders" in of("s1", "estop", "start")[0].detail
        quiet.clear()
        wait_until(lambda: bool(of("s1", "estop", "end")), 5.0, "s1's e-stop to clear")
        assert of("s1", "stale", "end")
        # s2 was heard all along: never stale, never stopped.
        with lock:
            s2 = [(e.kind, e.phase, e.detail) for r, e in events if r == "s2"]
        assert s2 == [], s2
    finally:
        done.set()
        feeder.join(5.0)
        if proc is not None:
            proc.stop()
            proc.kill()
        bus.close()
