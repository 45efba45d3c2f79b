"""Real time on a busy machine, in process: readings the controller misses, stalls of tens of
ms, commands that reach the driver a period or two late. The controller steps on what it
gets (services.controller.core.elapsed, as the real-time node does): the carried object
must neither slide nor topple, as it does not when every reading comes on time."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from schemas.config import Config
from schemas.course import course_path, load_course_text
from services.controller.core import ControllerBatch, elapsed
from services.simulator.core import SimulatorBatch


@dataclass(frozen=True)
class Outcome:
    peak_accel: float  # m/s², max |dv/dt| of the plant after the first 10 ms
    slid: bool
    toppled: bool
    resyncs: int
    final_speed: float  # m/s


def drive(
    cfg: Config,
    delay: int,
    miss: float,
    stall_p: float,
    stall: int,
    seed: int,
    estop: range = range(0),
) -> Outcome:
    """Full sticks for 2 s down the corridor, then released, for 6 s at 1 kHz. Each period a
    reading is missed with probability `miss`, a stall of `stall` periods starts with
    probability `stall_p`; a command acts `delay` periods after its reading; the driver
    brakes when its newest command is older than its watchdog, or while the command carries
    an e-stop (the periods in `estop`, sticks still held), and reports what it applied."""
    course = load_course_text(course_path("corridor").read_text(), "corridor", 0.16)
    rng = np.random.default_rng(seed)
    sim = SimulatorBatch(cfg, course, [(seed, 1)])
    start = (course.start.x, course.start.y, course.start.phi)
    ctl = ControllerBatch(cfg, ["a3"], [start])
    dt, watchdog = cfg.timing.control_period, cfg.plant.watchdog
    ranges = np.full((1, 4 * cfg.reference.m), np.nan)
    pending: list[tuple[int, np.ndarray, bool]] = []
    command, command_at, stopped = np.zeros((1, 2)), 0, False
    last: int | None = None
    stalled_until, resyncs, peak, slid = -1, 0, 0.0, False
    for k in range(6000):
        while pending and pending[0][0] <= k:
            _, command, stopped = pending.pop(0)
            command_at = k
        brake = np.array([(k - command_at) * dt > watchdog or stopped])
        if k > 0:
            sim.physics(command, brake, dt)
        counts = sim.encoders()
        if sim.ir_due():
            ranges = sim.ir()
        if k > stalled_until and rng.random() < stall_p:
            stalled_until = k + stall
        if k > stalled_until and rng.random() >= miss:
            step_dt, resync = elapsed(1 if last is None else k - last, dt, watchdog)
            last = k
            if resync:
                ctl.resync()
                resyncs += 1
            applied = np.where(brake[:, None], -cfg.plant.brake_torque * np.sign(command), command)
            sticks = np.array([[1.0, 1.0]]) if k * dt < 2.0 else np.zeros((1, 2))
            e_stop = np.array([k in estop])
            step = ctl.step(sticks, ranges, counts, step_dt, e_stop, applied=applied)
            pending.append((k + delay, step.torque.copy(), bool(e_stop[0])))
        if k >= 10:
            peak = max(peak, abs(float(sim.state.accel[0])))
        slid |= bool(sim.obj.sliding[0])
    return Outcome(peak, slid, bool(sim.obj.toppled[0]), resyncs, float(sim.state.v[0]))


def test_on_time_readings_stay_within_the_tumble_limit(cfg: Config) -> None:
    o = drive(cfg, delay=1, miss=0.0, stall_p=0.0, stall=0, seed=1)
    assert not o.slid
    assert not o.toppled
    assert o.resyncs == 0
    # The reference holds g cot δ; the servo tracks it to a few percent.
    assert o.peak_accel < 1.1 * cfg.object.tip_accel


@pytest.mark.parametrize(
    ("delay", "miss", "stall_p", "stall", "seed"),
    [
        (1, 0.3, 0.0, 0, 1),  # a third of the readings missed: steps of 2-5 periods
        (1, 0.1, 0.002, 30, 1),  # stalls of 30 ms (were +12 m/s² kicks, the object slid)
        (2, 0.2, 0.002, 45, 2),  # 45 ms stalls and late commands (the object toppled)
        (1, 0.1, 0.001, 80, 3),  # 80 ms: the driver's watchdog brakes, tracking restarts
    ],
)
def test_late_and_missed_readings_neither_slide_nor_topple_the_object(
    cfg: Config, delay: int, miss: float, stall_p: float, stall: int, seed: int
) -> None:
    o = drive(cfg, delay, miss, stall_p, stall, seed)
    assert not o.toppled, o
    assert not o.slid, o
    # Short kicks above g cot δ are left after a watchdog brake, never the torque limit's
    # 15 m/s² that the old handling gave.
    assert o.peak_accel < 2.0 * cfg.object.tip_accel, o
    assert abs(o.final_speed) < 0.005, o  # at rest after the sticks are released
    if stall * cfg.timing.control_period > 0.5 * cfg.plant.watchdog:
        assert o.resyncs > 0, o


@pytest.mark.parametrize("stop", [range(1000, 1300), range(500, 520), range(1500, 3000)])
def test_the_end_of_an_estop_does_not_lurch(cfg: Config, stop: range) -> None:
    """The driver brakes while the command says e-stop, whatever torque comes with it; the
    sticks stay forward. At the release the robot must start again within g cot δ, not at
    the torque limit (15 m/s²: a servo that went on chasing a reference the brake held back
    toppled the cup in `mrc up` on a loaded machine)."""
    o = drive(cfg, delay=1, miss=0.0, stall_p=0.0, stall=0, seed=1, estop=stop)
    assert not o.toppled, o
    assert not o.slid, o
    assert o.peak_accel < 1.1 * cfg.object.tip_accel, o


def test_elapsed_covers_the_whole_gap_and_breaks_off_past_half_the_watchdog() -> None:
    assert elapsed(1, 0.001, 0.05) == (0.001, False)
    dt, resync = elapsed(7, 0.001, 0.05)
    assert dt == pytest.approx(0.007)
    assert not resync
    dt, resync = elapsed(25, 0.001, 0.05)
    assert dt == pytest.approx(0.025)
    assert not resync
    assert elapsed(26, 0.001, 0.05) == (0.001, True)
