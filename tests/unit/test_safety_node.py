"""The safety monitor on the in-memory bus: collisions (start, and end when clear), a toppled
object, the tumble threshold g cot δ, a lost controller or simulator (service_lost and an
e-stop for exactly the robots the lost process served, released when it is back) and stale
topics under a short stale_timeout."""

from __future__ import annotations

import math
import threading

import pytest

from schemas.codec import decode_as, encode
from schemas.config import Config, G
from schemas.messages import (
    EncoderReading,
    IrScan,
    MotorCommand,
    RunEvent,
    SafetyEvent,
    TruthState,
)
from schemas.topics import alive_key, key
from services.bus import MemoryBus
from services.runner import Node, NodeSettings
from services.safety.node import ESTOP_ON_STALE, STALE_TOPICS, SafetyMonitor, SafetySettings
from tests.support.nodes import serving
from tests.support.procs import wait_until
from tests.support.trials import short_spec

CFG = Config()


class Events:
    """Every safety event of one robot, decoded, in order."""

    def __init__(self, bus: MemoryBus, robot: str) -> None:
        self._lock = threading.Lock()
        self._items: list[SafetyEvent] = []
        bus.subscribe(key("safety", robot), self._on)

    def _on(self, k: str, payload: bytes) -> None:
        ev = decode_as(SafetyEvent, payload, k)
        with self._lock:
            self._items.append(ev)

    @property
    def all(self) -> list[SafetyEvent]:
        with self._lock:
            return list(self._items)

    def kinds(self) -> list[tuple[str, str]]:
        return [(e.kind, e.phase) for e in self.all]


def truth(seq: int, t: float, **over: object) -> TruthState:
    base = TruthState(
        seq=seq, t=t, x=0.0, y=0.0, phi=0.0, v=0.0, omega=0.0, accel=0.0, lat_accel=0.0,
        tilt=0.0, slide=0.0, toppled=False, contact=False, clearance=0.2,
    )  # fmt: skip
    return base.model_copy(update=over)


def monitor(**settings: object) -> tuple[SafetyMonitor, NodeSettings]:
    s = SafetySettings.model_validate({"stale": False, **settings})
    return SafetyMonitor(s, CFG), NodeSettings(name="safety")


def test_collision_starts_on_contact_and_ends_when_clear() -> None:
    bus = MemoryBus()
    ev = Events(bus, "r1")
    svc, settings = monitor()
    k = key("truth", "r1")
    with serving(svc, settings, bus):
        bus.put(k, encode(truth(0, 0.000, clearance=0.01)))
        assert ev.all == []
        bus.put(k, encode(truth(1, 0.005, clearance=-0.002, contact=True)))
        bus.put(k, encode(truth(2, 0.010, clearance=0.0)))  # touching: clearance <= 0
        bus.put(k, encode(truth(3, 0.015, clearance=0.004)))
        # A touch between two messages: its least clearance is in the message's aggregate.
        bus.put(k, encode(truth(4, 0.020, clearance=0.004, min_clearance=-0.001)))
    got = ev.all
    assert [(e.kind, e.phase, e.t) for e in got] == [
        ("collision", "start", 0.005),
        ("collision", "end", 0.015),
        ("collision", "start", 0.020),
        ("collision", "end", 0.020),
    ]
    assert got[0].value == -0.002
    assert got[1].value == -0.002  # the episode's least clearance


def test_toppled_object_is_reported_once() -> None:
    bus = MemoryBus()
    ev = Events(bus, "r1")
    svc, settings = monitor()
    k = key("truth", "r1")
    with serving(svc, settings, bus):
        bus.put(k, encode(truth(0, 0.0)))
        bus.put(k, encode(truth(1, 0.005, toppled=True, tilt=1.3)))
        bus.put(k, encode(truth(2, 0.010, toppled=True, tilt=1.5)))
    (e,) = ev.all
    assert (e.kind, e.phase, e.t, e.value) == ("toppled", "instant", 0.005, 1.3)


def test_tumble_onset_is_above_g_cot_delta() -> None:
    """Eq. (18): the object starts to tip above g cot δ (2.63 m/s² at δ = 75°)."""
    tip = G / math.tan(math.radians(CFG.object.delta_deg))
    assert tip == pytest.approx(CFG.object.tip_accel)
    bus = MemoryBus()
    ev = Events(bus, "r1")
    svc, settings = monitor()
    k = key("truth", "r1")
    with serving(svc, settings, bus):
        bus.put(k, encode(truth(0, 0.000, accel=-tip)))  # at the limit: not over it
        assert ev.all == []
        bus.put(k, encode(truth(1, 0.005, accel=-tip * 1.001)))
        bus.put(k, encode(truth(2, 0.010, accel=0.5, peak_accel=tip * 1.2)))
        bus.put(k, encode(truth(3, 0.015, accel=0.5)))
    assert [(e.kind, e.phase, e.t) for e in ev.all] == [
        ("tumble_onset", "start", 0.005),
        ("tumble_onset", "end", 0.010),
    ]
    assert ev.all[1].value == pytest.approx(tip * 1.2)  # the episode's peak


def test_lost_controller_stops_exactly_the_robots_it_served_until_it_is_back() -> None:
    bus = MemoryBus()
    robots = ("r1", "r2", "r3")
    ev = {r: Events(bus, r) for r in robots}
    svc, settings = monitor()
    # One controller process serves r1 and r2 as group g1 (a token for the group and one per
    # robot); another serves r3 alone.
    pair = Node(NodeSettings(name="controller", robot="g1", serves=("r1", "r2")), bus)
    alone = Node(NodeSettings(name="controller", robot="r3"), bus)
    stick = Node(NodeSettings(name="stick", robot="g1", serves=("r1", "r2")), bus)
    with serving(svc, settings, bus):
        pair_token = pair.token()
        alone.token()
        stick_token = stick.token()
        assert {alive_key("controller", r) for r in ("g1", *robots)} <= set(bus.tokens)
        for r in robots:  # the monitor learns of the robots from their truth
            bus.put(key("truth", r), encode(truth(0, 1.0)))
        assert all(e.all == [] for e in ev.values())
        stick_token.close()  # a stick reader lost: no e-stop
        assert all(e.all == [] for e in ev.values())
        pair_token.close()
        for r in ("r1", "r2"):
            assert ev[r].kinds() == [("service_lost", "start"), ("estop", "start")]
            lost, estop = ev[r].all
            assert "controller lost" in lost.detail
            assert "lost:controller" in estop.detail
        assert ev["r3"].all == []  # served by another process, still there
        back = pair.token()
        for r in ("r1", "r2"):
            kinds = ev[r].kinds()
            assert kinds.count(("estop", "end")) == 1
            assert kinds.count(("estop", "start")) == 1
            assert kinds[-1] == ("service_lost", "end")
            assert kinds.index(("estop", "end")) > kinds.index(("estop", "start"))
        assert ev["r3"].all == []
        back.close()
    alone.close()
    pair.close()


def test_lost_simulator_also_asserts_the_estop() -> None:
    bus = MemoryBus()
    ev = Events(bus, "r1")
    svc, settings = monitor()
    sim = Node(NodeSettings(name="simulator", robot="r1"), bus)
    with serving(svc, settings, bus):
        token = sim.token()
        bus.put(key("truth", "r1"), encode(truth(0, 2.5)))
        token.close()
        assert ev.kinds() == [("service_lost", "start"), ("estop", "start")]
        # Stamped in the robot's run time: its latest truth's t plus the wall time since.
        assert all(e.t >= 2.5 for e in ev.all)
        sim.token()
        assert ev.kinds()[2:] == [("service_lost", "end"), ("estop", "end")]
    sim.close()


def test_stale_topics_assert_the_estop_and_release_it_when_they_are_back() -> None:
    timeout = 0.2  # s
    bus = MemoryBus()
    ev = Events(bus, "r1")
    svc, settings = monitor(stale=True, stale_timeout=timeout, check_period=0.01)
    start = short_spec(robot="r1").start_event(0, 0.0, CFG, "test")
    with serving(svc, settings, bus):
        bus.put(key("run", "r1"), encode(start))

        def starts() -> set[str]:
            return {
                e.detail.split(":")[0] for e in ev.all if (e.kind, e.phase) == ("stale", "start")
            }

        wait_until(lambda: starts() == set(STALE_TOPICS), 60.0, "every topic to go stale")
        wait_until(lambda: ("estop", "start") in ev.kinds(), 60.0, "the e-stop")
        # The sensors and the motors come back; the stick and truth stay quiet.
        bus.put(key("encoders", "r1"), encode(EncoderReading(seq=0, t=0.0, count_l=0, count_r=0)))
        bus.put(key("ir", "r1"), encode(IrScan(seq=0, t=0.0, ranges=[], angles=[])))
        bus.put(key("motor", "r1"), encode(MotorCommand(seq=0, t=0.0, torque_l=0.0, torque_r=0.0)))
        wait_until(lambda: ("estop", "end") in ev.kinds(), 60.0, "the e-stop's release")
        # The run ends: a finished robot going quiet is not stale.
        end = start.model_copy(update={"seq": 1, "kind": "end", "course_text": ""})
        bus.put(key("run", "r1"), encode(RunEvent.model_validate(end.model_dump())))
    got = ev.all
    release = next(i for i, e in enumerate(got) if (e.kind, e.phase) == ("estop", "end"))
    before = got[:release]
    stale_starts = [e for e in before if (e.kind, e.phase) == ("stale", "start")]
    assert sorted(e.detail.split(":")[0] for e in stale_starts) == sorted(STALE_TOPICS)
    assert all(e.value is not None and e.value >= timeout for e in stale_starts)  # the silence
    ends = {e.detail.split(":")[0] for e in before if (e.kind, e.phase) == ("stale", "end")}
    assert ends == set(ESTOP_ON_STALE) == {"encoders", "ir", "motor"}
    assert [e.kind for e in before].count("estop") == 1  # one start for all three reasons
    assert "stick" not in got[release].detail
    assert "truth" not in got[release].detail
