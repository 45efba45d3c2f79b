"""a4's look round (LOOK_AFTER): held at rest by a wall across its path with the sticks
straight ahead, it turns on the spot one way, then the other, until the way is open.

Reference-only kinematics: the pose follows the reference's v and ω exactly, the IR rays
are cast against real walls every sensors.period (no noise) and a4's memory is the
controller's own."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import pytest

from schemas.config import Config
from services.controller.memory import PointMemory
from services.controller.reference import (
    HOLD_TIME,
    LOOK_AFTER,
    LOOK_ANGLE,
    RefOutput,
    RefParams,
    RefState,
    condition_modes,
    reference_step,
)
from services.simulator.ir import IrParams, cast
from services.simulator.plant import PlantParams, footprint_clearance
from services.simulator.walls import Walls
from tests.unit.test_reference import wall_ahead_ranges

FloatArray = npt.NDArray[np.float64]
CFG = Config()
P = RefParams.from_config(CFG)
IR = IrParams.from_config(CFG)
PLANT = PlantParams.from_config(CFG)
DT = CFG.timing.control_period
A4 = condition_modes(["a4"])
HALF = 0.325  # a 0.65 m corridor: from its centreline the side walls are beyond the sensors
END = 1.5  # x of the wall across the corridor's end


def bend(side: int) -> Walls:
    """A corridor along +x from x = -0.5 to a wall across it at END. side +1: it goes on to
    the left (+y) in a branch as wide, -1: to the right, 0: closed (a dead end)."""
    if side == 0:
        segs = [
            [(-0.5, HALF), (END, HALF)],
            [(-0.5, -HALF), (END, -HALF)],
            [(END, -HALF), (END, HALF)],
        ]
    else:
        inner, outer = side * HALF, -side * HALF
        far = side * (HALF + 2.0)
        segs = [
            [(-0.5, inner), (END - 2 * HALF, inner)],
            [(END - 2 * HALF, inner), (END - 2 * HALF, far)],
            [(-0.5, outer), (END, outer)],
            [(END, outer), (END, far)],
        ]
    segs.append([(-0.5, -HALF), (-0.5, HALF)])
    return Walls.from_segments(np.array(segs, dtype=np.float64))


def drive(
    walls: Walls, seconds: float, phi0: float, done: Callable[[RefState, float], bool]
) -> dict[str, FloatArray]:
    """Full sticks straight ahead from rest at the origin, heading phi0; the trace, to the
    end or until done(state, y)."""
    x, y, phi = np.zeros(1), np.zeros(1), np.array([phi0])
    s = RefState.zeros(1)
    mem = PointMemory(P, np.array([0]), 1)
    motion, travel = np.zeros(1), np.zeros(1)
    full = np.ones(1)
    ranges = np.full((1, P.layout.count), np.nan)
    next_ir = 0.0
    rows: dict[str, list[float]] = {k: [] for k in ("x", "y", "phi", "way", "clear", "vdot")}
    for k in range(round(seconds / DT)):
        if k * DT >= next_ir - 1e-12:
            ranges = cast(IR, walls, x, y, phi)
            next_ir += IR.period
        mem.update(motion, travel, ranges, x, y, phi)
        v0, w0 = s.v, s.omega
        s, out = reference_step(P, A4, s, full, full, ranges, DT, mem.bounds, mem.gaps)
        vm, wm = 0.5 * (v0 + s.v), 0.5 * (w0 + s.omega)
        x = x + vm * np.cos(phi + 0.5 * wm * DT) * DT
        y = y + vm * np.sin(phi + 0.5 * wm * DT) * DT
        phi = phi + wm * DT
        motion = motion + (np.abs(vm) + P.half_track * np.abs(wm)) * DT
        travel = travel + np.abs(vm) * DT
        assert s.look_way is not None
        for key, val in (
            ("x", x),
            ("y", y),
            ("phi", phi),
            ("way", s.look_way),
            ("clear", footprint_clearance(PLANT, walls, x, y, phi)),
            ("vdot", np.abs(out.v_dot)),
        ):
            rows[key].append(float(val[0]))
        if done(s, float(y[0])):
            break
    return {k: np.array(v) for k, v in rows.items()}


@pytest.mark.parametrize("side", [1, -1])
def test_a4_looks_round_a_dead_end_for_the_way_on(side: int) -> None:
    """At the end wall of a corridor whose side walls the sensors cannot see, full sticks
    straight ahead: a4 turns on the spot until it sees the way open, and goes on that way.

    Slightly turned to the left, it looks to the left first: where the corridor goes on to
    the right it turns LOOK_ANGLE left, finds nothing open, and turns back past the start
    to the right. Never touching a wall, |v̇| within v̇max."""
    tr = drive(bend(side), 14.0, 0.02, lambda s, y: abs(y) > 1.0)
    ways = tr["way"][tr["way"] != 0.0]
    assert ways.size
    assert ways[0] == 1.0  # looked left first
    turned = tr["phi"] - 0.02
    if side == 1:
        assert turned.min() > -0.05  # found the way on the first side
        assert not (ways == -2.0).any()
    else:
        assert turned.max() >= LOOK_ANGLE - 0.02  # the whole first leg, then back
        assert (ways == -2.0).any()
    assert not (tr["way"] == 3.0).any()  # never gave up
    # On into the branch, heading along it, and well up it.
    assert side * tr["y"][-1] > 1.0  # within the time
    assert abs(tr["x"][-1] - (END - HALF)) < 0.1
    assert tr["clear"].min() > 0.01
    assert tr["vdot"].max() <= P.accel_limit * (1 + 1e-6)


def test_a4_gives_up_looking_in_a_dead_end_and_touches_nothing() -> None:
    """Closed on every side but the way it came: a4 turns LOOK_ANGLE each way, gives up
    (and Eq. (3) has the robot again), and never touches a wall."""
    tr = drive(bend(0), 13.0, 0.02, lambda s, y: s.look_way is not None and s.look_way[0] == 3)
    ways = tr["way"]
    first_leg = np.flatnonzero(ways == 1.0)
    back = np.flatnonzero(ways == -2.0)
    gave_up = np.flatnonzero(ways == 3.0)
    assert first_leg.size
    assert back.size
    assert gave_up.size
    assert first_leg[-1] < back[0] < back[-1] < gave_up[0]
    turned = tr["phi"] - tr["phi"][first_leg[0]]  # from where it began to look
    assert turned[back[0]] == pytest.approx(LOOK_ANGLE, abs=0.02)
    assert turned[gave_up[0]] == pytest.approx(-LOOK_ANGLE, abs=0.02)
    assert tr["clear"].min() > 0.01


def hold(
    ranges: FloatArray, sticks: tuple[float, float], seconds: float, s: RefState
) -> tuple[FloatArray, RefState, RefOutput]:
    """Step with fixed readings and sticks; the look's way at each step and the last state
    and output."""
    ways = []
    out = None
    for _ in range(round(seconds / DT)):
        s, out = reference_step(P, A4, s, np.array([sticks[0]]), np.array([sticks[1]]), ranges, DT)
        assert s.look_way is not None
        ways.append(float(s.look_way[0]))
    assert out is not None
    return np.array(ways), s, out


def test_a4_looks_round_only_for_a_wall_across_its_path_and_the_sticks_end_it() -> None:
    """The wait is LOOK_AFTER at rest; a turn the sticks ask for ends the look at once and
    has the robot; a robot held by a point beside its path (a corner by a tyre) does not
    look round: turning there would carry the tyre onto it."""
    # A wall across the path: the rays at ±20° see it within the nose's width.
    across = wall_ahead_ranges(np.array([0.23]))
    ways, s, out = hold(across, (1.0, 1.0), LOOK_AFTER + 0.2, RefState.zeros(1))
    assert abs(s.v[0]) < 1e-9  # held at rest all along
    start = int(np.flatnonzero(ways != 0.0)[0])
    assert (start + 1) * DT == pytest.approx(LOOK_AFTER, abs=2 * DT)
    assert out.u_r[0] == -out.u_l[0] == pytest.approx(np.sign(ways[-1]) * P.stick_force)
    assert out.steer[0] == 0.0
    # Both legs, then given up (the readings never change here), as the sticks stay.
    ways2, _, _ = hold(across, (1.0, 1.0), 2 * (2 * LOOK_ANGLE / P.stick_turn) + 1.0, s)
    assert ways2[-1] == 3.0
    assert (ways2 == -2.0 * ways[-1]).any()
    # A turn asked for ends it: the sticks drive again at the next step.
    ways3, _, out3 = hold(across, (1.0, 0.5), 4 * DT, s)
    assert (ways3 == 0.0).all()
    assert (out3.u_l[0], out3.u_r[0]) == pytest.approx((P.stick_force, 0.5 * P.stick_force))
    # A point 15 cm beside the line, seen by the front-left 50° ray just ahead of the nose:
    # it holds the robot (what the tyre's turn needs), but lies beside the path.
    beside = np.full((1, P.layout.count), np.nan)
    i = int(np.argmin(np.abs(P.layout.angles - math.radians(50.0))))
    beside[0, i] = 0.15 / math.sin(P.layout.angles[i]) - P.body_radius
    ways4, s4, _ = hold(beside, (1.0, 1.0), LOOK_AFTER + 2 * HOLD_TIME, RefState.zeros(1))
    assert abs(s4.v[0]) < 1e-9  # held
    assert (ways4 == 0.0).all()
