"""The simulator service on the in-memory bus: as lockstep master it publishes encoders every
tick and steps to k+1 only once the motor command for k is in; truth every truth_period and
IR when a sample is due; in real time a motor command older than the watchdog brakes the
wheels; with exit_when_done its run ends once every trial has ended (goal or time limit)."""

from __future__ import annotations

import itertools
import math
import threading
import time
from pathlib import Path
from typing import TypeVar

import pytest

from schemas.codec import encode
from schemas.config import Config
from schemas.messages import (
    ClockTick,
    EncoderReading,
    IrScan,
    Message,
    MotorCommand,
    RunEvent,
    TruthState,
)
from schemas.topics import alive_key, key
from services.bus import MemoryBus
from services.lockstep_clock import LockstepFollower
from services.runner import Node, NodeSettings
from services.simulator.node import SimulatorService, SimulatorSettings
from services.trial import TrialSpec
from tests.support.nodes import Inbox, serving
from tests.support.procs import wait_until

M = TypeVar("M", bound=Message)
CFG = Config()
DT = CFG.timing.control_period  # s, one tick


def put_motor(bus: MemoryBus, robot: str, seq: int, t: float, torque: float) -> None:
    cmd = MotorCommand(seq=seq, t=t, torque_l=torque, torque_r=torque)
    bus.put(key("motor", robot), encode(cmd))


def ticks_of(msgs: list[EncoderReading] | list[TruthState] | list[IrScan]) -> list[int]:
    return [round(m.t / DT) for m in msgs]


def test_lockstep_master_steps_only_once_the_motor_command_of_the_tick_is_in() -> None:
    bus = MemoryBus()
    enc = Inbox(bus, "encoders", EncoderReading)
    truth = Inbox(bus, "truth", TruthState)
    ir = Inbox(bus, "ir", IrScan)
    svc = SimulatorService(
        SimulatorSettings(lockstep=True, participants={"stick": 10}, tick_timeout=60.0), CFG
    )
    # The stick's part: a real follower clocked every 10 ticks; the controller's token.
    stick_node = Node(NodeSettings(name="stick"), bus)
    clocked: list[int] = []
    LockstepFollower(stick_node, "r1", "stick", lambda c: clocked.append(c.tick), period=10)
    stick_node.token()
    bus.token(alive_key("controller", "r1"))
    torque = 0.1  # N m per wheel, held from tick 0
    n = 60
    with serving(svc, NodeSettings(name="simulator"), bus) as served:
        wait_until(lambda: len(enc) >= 1, 30.0, "the readings of tick 0")
        for k in range(n):
            assert len(enc) == k + 1, f"tick {k}: stepped without the motor command of tick {k}"
            if k > 0:  # the command of the tick before does not complete this one
                put_motor(bus, "r1", 2 * k, (k - 1) * DT, torque)
                assert len(enc) == k + 1
            put_motor(bus, "r1", 2 * k + 1, k * DT, torque)
            # MemoryBus delivers synchronously: the command completed tick k, so the master
            # stepped (in this thread) and tick k+1's readings are out when the put returns.
            assert len(enc) == k + 2
        assert not served.errors
    readings = enc.msgs
    assert ticks_of(readings) == list(range(n + 1))
    assert [r.seq for r in readings] == list(range(n + 1))
    # Each reading reports what the driver applied over the period before it: the command
    # of the tick before (nothing before tick 0).
    assert (readings[0].torque_l, readings[0].torque_r) == (0.0, 0.0)
    assert all((r.torque_l, r.torque_r) == (torque, torque) for r in readings[1:])
    # Truth every truth_period (5 ticks).
    every = round(CFG.timing.truth_period / DT)
    assert every == 5
    truths = truth.msgs
    assert ticks_of(truths) == [k for k in range(n + 1) if k % every == 0]
    # Eq. (1) with the plant's viscous friction, torque held from t = 0 (exact per step):
    # v(t) = F/f_v (1 − exp(−f_v t / M)), F = 2τ/R_w, M = robot + object.
    force = 2.0 * torque / CFG.robot.wheel_radius
    fv, mass = CFG.plant.friction_v, CFG.plant_mass
    for tr in truths:
        expected = force / fv * -math.expm1(-fv * tr.t / mass)
        assert tr.v == pytest.approx(expected, rel=1e-9, abs=1e-12)
        assert tr.omega == pytest.approx(0.0, abs=1e-12)
    # IR: sample j is due at j·period (16.5 ms): the first tick at or after it.
    period = CFG.sensors.period
    due = sorted({math.ceil(j * period / DT - 1e-6) for j in range(int(n * DT / period) + 1)})
    assert ticks_of(ir.msgs) == due == [0, 17, 33, 50]
    assert all(len(s.ranges) == len(s.angles) == 4 * CFG.reference.m for s in ir.msgs)
    # The stick was clocked on its ticks only, each before the step past it.
    assert clocked == [k for k in range(n + 1) if k % 10 == 0]
    stick_node.close()


def test_realtime_watchdog_brakes_when_motor_commands_stop() -> None:
    bus = MemoryBus()
    truth = Inbox(bus, "truth", TruthState)
    enc = Inbox(bus, "encoders", EncoderReading)
    svc = SimulatorService(SimulatorSettings(lockstep=False), CFG)
    torque = 0.15  # N m: 1.9 m/s², gentle
    brake = CFG.plant.brake_torque
    watchdog = CFG.plant.watchdog
    driving = threading.Event()
    driving.set()
    last_put = [0.0]  # monotonic time just before the last command was put
    seq = [0]

    def respond(k: str, payload: bytes) -> None:
        # The controller's part: a command for every reading while `driving`.
        if driving.is_set():
            last_put[0] = time.monotonic()
            put_motor(bus, "r1", seq[0], 0.0, torque)
            seq[0] += 1

    bus.subscribe(key("encoders", "r1"), respond)
    with serving(svc, NodeSettings(name="simulator"), bus):
        wait_until(
            lambda: any(t.v > 0.05 for t in truth.msgs), 60.0, "the robot to move under the motors"
        )
        driving.clear()
        stopped_at = time.monotonic()
        n_truth = len(truth)

        def braked() -> bool:
            return any(
                at > stopped_at and r.torque_l == -brake and r.torque_r == -brake
                for r, at in enc.timed
            )

        wait_until(braked, 60.0, "the watchdog brake")
        wait_until(lambda: len(truth) > n_truth + 20, 60.0, "truth while braking")
    timed = enc.timed
    assert any(r.torque_l == torque for r, _ in timed)  # commands were applied while fresh
    first, at = next((r, at) for r, at in timed if at > stopped_at and r.torque_l == -brake)
    # Never before the watchdog: the brake's reading comes at least `watchdog` after the
    # last command was put (until then the last command still drives).
    assert at - last_put[0] >= watchdog
    # Braking: from the first braked tick on, the speed only falls.
    after = [t for t in truth.msgs if t.t >= first.t]
    assert len(after) >= 2
    assert after[0].v > 0.0
    assert after[-1].v < after[0].v
    assert all(b.v <= a.v + 1e-12 for a, b in itertools.pairwise(after))


SHORT_GOAL = """\
name: tiny
time_limit: {limit}
start: {{x: 0.0, y: 0.0, phi: 0.0}}
goal: [[{goal}, -0.32], [{goal}, 0.32]]
walls:
  - [[-0.5, 0.32], [3.0, 0.32]]
  - [[-0.5, -0.32], [3.0, -0.32]]
  - [[-0.5, -0.32], [-0.5, 0.32]]
centreline: [[0.0, 0.0], [3.0, 0.0]]
"""


def test_exit_when_done_ends_run_once_every_trial_has_ended(tmp_path: Path) -> None:
    """r1 is driven across a goal line 5 mm ahead; r2 stands still until the time limit."""
    limit, goal = 0.1, 0.005
    text = SHORT_GOAL.format(limit=limit, goal=goal)
    course = tmp_path / "tiny.yaml"
    course.write_text(text, encoding="utf-8")
    bus = MemoryBus()
    robots = ("r1", "r2")
    runs = {r: Inbox(bus, "run", RunEvent, r) for r in robots}
    enc = {r: Inbox(bus, "encoders", EncoderReading, r) for r in robots}
    svc = SimulatorService(
        SimulatorSettings(
            robots=robots,
            group="g",
            lockstep=True,
            course=str(course),
            await_runs=True,
            participants={},
            exit_when_done=True,
            tick_timeout=60.0,
        ),
        CFG,
    )
    bus.token(alive_key("controller", "g"))
    clock = Inbox(bus, "clock", ClockTick, "g")
    with serving(svc, NodeSettings(name="simulator", robot="g", serves=robots), bus) as served:
        for r in robots:
            spec = TrialSpec(f"run-{r}", r, "1", "a3", "tiny", text, seed=1)
            bus.put(key("run", r), encode(spec.start_event(0, 0.0, CFG, "test")))
        wait_until(lambda: len(enc["r1"]) >= 1, 30.0, "the readings of tick 0")
        k = 0
        while True:
            at_k = [r for r in robots if enc[r].msgs and enc[r].msgs[-1].t == k * DT]
            if not at_k:
                break  # no robot is active at tick k: the master finished
            for r in at_k:
                put_motor(bus, r, k, k * DT, 0.4 if r == "r1" else 0.0)
            k += 1
            assert k < 10 * round(limit / DT), "the trials did not end"
        # run() returns by itself (exit_when_done), not by the stop flag.
        served.thread.join(30.0)
        assert not served.thread.is_alive(), "run() did not end when every trial had ended"
        assert not served.stop
    assert len(clock) == 0  # no clock participant: no clock
    (g1,) = [e for e in runs["r1"].msgs if e.kind != "start"]
    (g2,) = [e for e in runs["r2"].msgs if e.kind != "start"]
    assert (g1.kind, g1.run_id) == ("goal", "run-r1")
    assert g1.t < limit
    assert (g2.kind, g2.run_id) == ("timeout", "run-r2")
    # The time limit is checked on truth ticks: the first at or after it.
    assert g2.t == pytest.approx(limit)
    assert round(g2.t / DT) == k  # the tick at which the last robot ended was the last
    assert enc["r2"].msgs[-1].t == pytest.approx((k - 1) * DT)
