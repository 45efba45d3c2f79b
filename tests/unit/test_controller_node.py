"""The controller service on the in-memory bus, driven by messages this test publishes: one
motor command per encoder reading (lockstep), sticks applied only once stamped before the
tick, released sticks (deadman off, too old), rejected payloads, the e-stop, and the
reference mass of a1 (M0) against a3's (tumble limit, Eq. 16-20: max(M0, |F| / v̇max))."""

from __future__ import annotations

import gc
import math
import threading
import time
from typing import TypeVar

import pytest

from schemas.codec import encode
from schemas.config import Config
from schemas.messages import (
    Condition,
    EncoderReading,
    Message,
    MotorCommand,
    ReferenceState,
    SafetyEvent,
    StickInput,
)
from schemas.topics import key
from services.bus import MemoryBus
from services.controller.node import ControllerService, ControllerSettings
from services.runner import Node, NodeSettings, StopFlag, run_node
from tests.support.nodes import Inbox, serving
from tests.support.procs import wait_until
from tests.support.trials import short_spec

M = TypeVar("M", bound=Message)
DT = Config().timing.control_period  # s, the controller's period (1 ms)


def controller(
    robots: tuple[str, ...] = ("r1",),
    *,
    lockstep: bool = True,
    await_runs: bool = True,
    condition: Condition = "a3",
) -> tuple[ControllerService, NodeSettings]:
    svc = ControllerService(
        ControllerSettings(
            robots=robots,
            group=robots[0],
            lockstep=lockstep,
            await_runs=await_runs,
            condition=condition,
        ),
        Config(),
    )
    return svc, NodeSettings(name="controller", robot=robots[0], serves=robots)


def start_run(bus: MemoryBus, robot: str, condition: Condition = "a3") -> None:
    spec = short_spec(condition=condition, robot=robot, run_id=f"run-{robot}")
    bus.put(key("run", robot), encode(spec.start_event(0, 0.0, Config(), "test")))


def put_stick(
    bus: MemoryBus, seq: int, t: float, left: float, right: float, *, deadman: bool = True
) -> None:
    msg = StickInput(seq=seq, t=t, left=left, right=right, deadman=deadman, source="test")
    bus.put(key("stick", "r1"), encode(msg))


def put_encoders(bus: MemoryBus, k: int, robots: tuple[str, ...] = ("r1",)) -> None:
    """Tick k's readings (wheels at rest), stamped t_k = k·dt, every robot."""
    for r in robots:
        bus.put(key("encoders", r), encode(EncoderReading(seq=k, t=k * DT, count_l=0, count_r=0)))


def reference_at(refs: list[ReferenceState], k: int) -> ReferenceState:
    (ref,) = [r for r in refs if r.t == k * DT]
    return ref


def test_lockstep_one_motor_command_per_reading_stamped_with_its_t() -> None:
    bus = MemoryBus()
    motors = Inbox(bus, "motor", MotorCommand)
    refs = Inbox(bus, "reference", ReferenceState)
    svc, settings = controller()
    force = Config().reference.stick_force
    with serving(svc, settings, bus):
        put_encoders(bus, 0)
        assert motors.msgs == []  # await_runs: no run start yet, nothing to control
        start_run(bus, "r1")
        # Half sticks stamped between ticks 5 and 6, full sticks stamped exactly at tick 10.
        put_stick(bus, 0, 5.5 * DT, 0.5, 0.5)
        put_stick(bus, 1, 10 * DT, 1.0, 1.0)
        for k in range(21):
            put_encoders(bus, k)
            # Lockstep: the step runs in the callback of the reading, so its command is out
            # by the time the put returns: exactly one per reading.
            assert len(motors.msgs) == k + 1
    got = motors.msgs
    assert [m.t for m in got] == [k * DT for k in range(21)]
    assert [m.seq for m in got] == list(range(21))
    assert all(math.isfinite(m.torque_l) and math.isfinite(m.torque_r) for m in got)
    assert not any(m.estop for m in got)
    limit = Config().servo.torque_limit
    assert all(abs(m.torque_l) <= limit and abs(m.torque_r) <= limit for m in got)
    assert got[-1].torque_l > 0.0  # sticks forward: drive forward
    assert got[-1].torque_r > 0.0
    # References every reference_period (10 ticks): at tick 0 no stick is older than the
    # tick; at tick 10 the half stick is applied but the one stamped at t_10 is not yet;
    # at tick 20 the full stick is.
    r = refs.msgs
    assert [x.t for x in r] == [0.0, 10 * DT, 20 * DT]
    assert [(x.u_l, x.u_r) for x in r] == [(0.0, 0.0), (0.5 * force, 0.5 * force), (force, force)]


def test_lockstep_sticks_are_applied_in_stamp_order_the_same_every_time() -> None:
    """Deterministic: two runs fed the same messages give the same torques, bit for bit."""

    def one_run() -> list[tuple[float, float]]:
        bus = MemoryBus()
        motors = Inbox(bus, "motor", MotorCommand)
        svc, settings = controller()
        with serving(svc, settings, bus):
            start_run(bus, "r1")
            for k in range(40):
                if k % 10 == 0:
                    put_stick(bus, k // 10, k * DT, 0.2 * (k // 10), -0.1 * (k // 10))
                put_encoders(bus, k)
        return [(m.torque_l, m.torque_r) for m in motors.msgs]

    first = one_run()
    assert len(first) == 40
    assert first == one_run()


def test_deadman_off_is_released() -> None:
    bus = MemoryBus()
    refs = Inbox(bus, "reference", ReferenceState)
    svc, settings = controller()
    with serving(svc, settings, bus):
        start_run(bus, "r1")
        put_stick(bus, 0, 0.0, 1.0, 1.0, deadman=False)
        for k in range(11):
            put_encoders(bus, k)
    ref = reference_at(refs.msgs, 10)
    assert (ref.u_l, ref.u_r) == (0.0, 0.0)
    assert ref.v == 0.0


def test_lockstep_stick_older_than_the_timeout_is_released() -> None:
    bus = MemoryBus()
    refs = Inbox(bus, "reference", ReferenceState)
    svc, settings = controller()
    timeout = Config().timing.stick_timeout
    force = Config().reference.stick_force
    last = round(timeout / DT)  # the last tick at which a stick stamped 0 still counts
    with serving(svc, settings, bus):
        start_run(bus, "r1")
        put_stick(bus, 0, 0.0, 1.0, 0.5)
        for k in (1, 10, last, last + 10):
            put_encoders(bus, k)
    by_k = {round(r.t / DT): r for r in refs.msgs}
    assert (by_k[10].u_l, by_k[10].u_r) == (force, 0.5 * force)
    assert (by_k[last].u_l, by_k[last].u_r) == (force, 0.5 * force)  # age == timeout: held
    assert (by_k[last + 10].u_l, by_k[last + 10].u_r) == (0.0, 0.0)  # older: released


def test_realtime_stick_older_than_the_timeout_is_released() -> None:
    """Real time judges a stick's age by when it arrived (the wall clock)."""
    bus = MemoryBus()
    motors = Inbox(bus, "motor", MotorCommand)
    refs = Inbox(bus, "reference", ReferenceState)
    svc, settings = controller(lockstep=False, await_runs=False)
    cfg = Config()
    every = round(cfg.timing.reference_period / DT)
    seq = 0

    def one_step() -> None:
        nonlocal seq
        n = len(motors.msgs)
        put_encoders(bus, seq)
        seq += 1
        wait_until(lambda: len(motors.msgs) > n, 30.0, "a motor command for the reading")

    with serving(svc, settings, bus):
        put_stick(bus, 0, 0.0, 0.8, 0.8)
        arrived = time.monotonic()
        one_step()  # step 0 publishes a reference: the stick is fresh
        # Let the stick age past the timeout (the behaviour under test is about time).
        wait_until(
            lambda: time.monotonic() > arrived + cfg.timing.stick_timeout + 0.05,
            30.0,
            "the stick to age",
        )
        for _ in range(every):
            one_step()
    r = refs.msgs
    assert len(r) == 2
    assert r[0].u_l == pytest.approx(0.8 * cfg.reference.stick_force)
    assert (r[1].u_l, r[1].u_r) == (0.0, 0.0)


@pytest.mark.parametrize(
    "payload",
    [
        b"\xff\xfe not json",
        b'{"seq":0,"t":0.0,"left":0.5,"right":0.5,"turbo":true}',
        b'{"seq":0,"t":0.0,"left":NaN,"right":0.5}',
        b'{"seq":0,"t":0.0,"left":1.5,"right":0.5}',
        b'{"seq":0,"t":0.0,"left":0.5}',
        b'{"seq":-1,"t":0.0,"left":0.5,"right":0.5}',
    ],
)
def test_malformed_stick_is_rejected_and_never_drives(payload: bytes) -> None:
    bus = MemoryBus()
    motors = Inbox(bus, "motor", MotorCommand)
    refs = Inbox(bus, "reference", ReferenceState)
    svc, settings = controller()
    with serving(svc, settings, bus) as served:
        start_run(bus, "r1")
        bus.put(key("stick", "r1"), payload)
        assert motors.msgs == []  # a stick alone never produces a command
        for k in range(11):
            put_encoders(bus, k)
    counters = served.node.counters
    assert counters.rejected == {"stick": 1}
    assert "stick" not in counters.received
    assert len(motors.msgs) == 11  # the service went on
    ref = reference_at(refs.msgs, 10)
    assert (ref.u_l, ref.u_r) == (0.0, 0.0)  # nothing of the bad payload was applied


def test_estop_event_sets_estop_on_the_motor_command_and_its_end_clears_it() -> None:
    bus = MemoryBus()
    motors = Inbox(bus, "motor", MotorCommand)
    svc, settings = controller()

    def safety(seq: int, phase: str) -> None:
        ev = SafetyEvent(seq=seq, t=0.0, kind="estop", phase=phase, detail="test")  # type: ignore[arg-type]
        bus.put(key("safety", "r1"), encode(ev))

    with serving(svc, settings, bus):
        start_run(bus, "r1")
        put_encoders(bus, 0)
        safety(0, "start")
        put_encoders(bus, 1)
        # Another kind of event does not touch the e-stop.
        other = SafetyEvent(seq=1, t=0.0, kind="collision", phase="start")
        bus.put(key("safety", "r1"), encode(other))
        put_encoders(bus, 2)
        safety(2, "end")
        put_encoders(bus, 3)
    assert [m.estop for m in motors.msgs] == [False, True, True, False]


def test_a1_reference_mass_is_m0_and_a3_follows_the_tumble_limit() -> None:
    """a1: M = M0 (Table 1: 5.4 kg) always. a3: M = max(M0, |F| / v̇max), F the net force
    u_l + u_r − C_v v at the start of the step, v̇max = min(μs g, g cot δ) (Eq. 16-20)."""
    cfg = Config()
    m0 = cfg.robot.mass0
    assert m0 == 5.4
    bus = MemoryBus()
    robots = ("r1", "r2")
    refs = {r: Inbox(bus, "reference", ReferenceState, r) for r in robots}
    svc, settings = controller(robots)
    with serving(svc, settings, bus):
        start_run(bus, "r1", "a1")
        start_run(bus, "r2", "a3")
        for r in robots:
            ev = StickInput(seq=0, t=0.0, left=1.0, right=1.0, source="test")
            bus.put(key("stick", r), encode(ev))
        for k in range(41):
            put_encoders(bus, k, robots)
    a1, a3 = refs["r1"].msgs, refs["r2"].msgs
    assert len(a1) == len(a3) == 5
    assert {x.condition for x in a1} == {"a1"}
    assert {x.condition for x in a3} == {"a3"}
    assert all(x.mass == m0 for x in a1)
    assert all(x.mass >= m0 for x in a3)
    assert a3[0].mass == m0  # tick 0: no stick applied yet, F = 0
    full = 2.0 * cfg.reference.stick_force
    vmax = min(cfg.object.mu_static * 9.81, 9.81 / math.tan(math.radians(cfg.object.delta_deg)))
    assert vmax == pytest.approx(cfg.accel_limit)
    for ref in a3[1:]:
        v_start = ref.v - ref.v_dot * DT  # the speed the step began with
        force = full - cfg.reference.c_v * v_start
        assert ref.mass == pytest.approx(max(m0, abs(force) / vmax), rel=1e-9)
        assert ref.mass > m0  # full sticks ask for more than v̇max at M0
        assert ref.v_dot <= vmax * (1 + 1e-9)  # so the reference never exceeds the limit
    assert a1[1].v_dot > vmax  # a1 has no tumble limit: M0 accelerates past it


def test_an_encoder_count_outside_int64_does_not_stop_the_controller() -> None:
    bus = MemoryBus()
    motors = Inbox(bus, "motor", MotorCommand)
    svc, settings = controller()
    with serving(svc, settings, bus) as served:
        start_run(bus, "r1")
        put_encoders(bus, 0)
        # Beyond a 64-bit counter: refused by the schema, never reaches the numpy step.
        huge = b'{"seq":1,"t":%r,"count_l":%d,"count_r":0}' % (DT, 2**63)
        bus.put(key("encoders", "r1"), huge)
        for k in range(2, 5):
            put_encoders(bus, k)
    assert served.node.counters.rejected == {"encoders": 1}
    assert [m.t for m in motors.msgs] == [0.0, 2 * DT, 3 * DT, 4 * DT]


class Idle:
    """The smallest real Service: nothing to set up; run waits for its stop flag (or for
    `release`, so that the test can always end it)."""

    name = "idle"

    def __init__(self) -> None:
        self.given: StopFlag | None = None
        self.ran = threading.Event()
        self.release = threading.Event()

    def setup(self, node: Node) -> None:
        pass

    def run(self, node: Node, stop: StopFlag) -> None:
        self.given = stop
        self.ran.set()
        while not stop and not self.release.wait(0.01):
            pass


def test_run_node_stops_when_the_callers_stop_flag_is_set() -> None:
    bus = MemoryBus()
    svc = Idle()
    stop = StopFlag()
    returned = threading.Event()

    def target() -> None:
        run_node(svc, NodeSettings(name="idle"), lambda _s: bus, stop)
        returned.set()

    th = threading.Thread(target=target, daemon=True)
    th.start()
    try:
        wait_until(svc.ran.is_set, 30.0, "run to begin")
        assert svc.given is stop, "run_node ran the service with another StopFlag"
        stop.set()
        wait_until(returned.is_set, 30.0, "run_node to return once its stop flag was set")
    finally:
        svc.release.set()
        th.join(30.0)
        gc.unfreeze()  # run_node froze the test process's objects for the collector
