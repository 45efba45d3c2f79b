"""The controller's whole per-period work for B robots: reference model, servo, odometry.

The controller node and the in-process runner both call `ControllerBatch.step`, so the two
compute the same torques from the same inputs.

A fresh batch may take over robots that are already moving (a restarted controller). The
servo and odometry only record a robot's counts on its first step; on its second, if the
wheels turned in between, the reference model starts from the speeds those two readings
measure (RefState.from_measured) and the servo's speed estimate from the same wheel speeds,
so the first torques continue the motion instead of braking it toward a reference at rest.
A robot at rest is left alone: its trial is the same as with a reference started at zero.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from schemas.config import Config
from services.controller.memory import PointMemory
from services.controller.odometry import OdomParams, OdomState, odom_step
from services.controller.reference import (
    Modes,
    RefOutput,
    RefParams,
    RefState,
    condition_modes,
    reference_step,
)
from services.controller.servo import ServoParams, ServoState, servo_step

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
S = TypeVar("S", RefState, ServoState, OdomState)


@dataclass(frozen=True)
class ControlStep:
    torque: FloatArray  # (B, 2) N m
    ref: RefOutput
    odom: OdomState


def _rows(mask: BoolArray, new: S, old: S) -> S:
    """`new` for the robots in `mask`, `old` for the rest (every field has the batch axis)."""
    out = {}
    for f in dataclasses.fields(new):
        a, b = getattr(new, f.name), getattr(old, f.name)
        if a is None or b is None:  # an optional part one of them has not got yet
            out[f.name] = a if b is None else b
            continue
        m = mask.reshape((-1,) + (1,) * (np.ndim(a) - 1))
        out[f.name] = np.where(m, a, b)
    return dataclasses.replace(new, **out)


def elapsed(periods: int, period: float, watchdog: float) -> tuple[float, bool]:
    """The dt of a control step whose readings come `periods` control periods after the
    previous ones (real time, where a busy machine skips some), and whether to resync.

    dt is the true elapsed time: the counts moved over all of it, and an observer told less
    reads the distance as speed (7 periods taken for 5 read 25% fast and drove the wheels
    at the torque limit). A gap of more than half the motor driver's `watchdog` is a break,
    not a late reading: with the command's own delay the driver may have braked meanwhile,
    and a reference that went on without the robot would be chased at the torque limit; so
    tracking starts again as at start-up, from the measured speeds.
    """
    if periods * period > 0.5 * watchdog:
        return period, True
    return periods * period, False


class ControllerBatch:
    """Reference model + wheel servo + odometry of B robots, each in its own condition."""

    def __init__(
        self,
        cfg: Config,
        conditions: Sequence[str],
        poses: npt.ArrayLike | None = None,
    ) -> None:
        self.b = len(conditions)
        self.ref_params = RefParams.from_config(cfg)
        self.servo_params = ServoParams.from_config(cfg)
        self.odom_params = OdomParams.from_config(cfg)
        self.modes = condition_modes(conditions)
        self.ref = RefState.zeros(self.b)
        self.servo = ServoState.zeros(self.b)
        start = np.zeros((self.b, 3)) if poses is None else np.asarray(poses, dtype=np.float64)
        start = start.reshape(self.b, 3)
        self.odom = OdomState.start(self.b, start[:, 0], start[:, 1], start[:, 2])
        # Steps each robot has had with real counts (capped at 2: only the first two matter).
        self.readings = np.zeros(self.b, dtype=np.int64)
        # a4's memory of what it saw, for its turning guard; only when a robot runs a4.
        self.memory = (
            PointMemory(self.ref_params, np.flatnonzero(self.modes.governor), self.b)
            if self.modes.governor.any()
            else None
        )
        # m: how far each robot's outline has moved (|v| + L|ω|, odometry): a4's memory
        # forgets by motion.
        self.motion = np.zeros(self.b)
        # How far each robot's centre has travelled (|v|, odometry): what it remembers is
        # forgotten by this, so that turning to and fro in a bend forgets nothing it passed.
        self.travel = np.zeros(self.b)

    def step(
        self,
        sticks: FloatArray,
        ranges: FloatArray,
        counts: IntArray,
        dt: float,
        estop: BoolArray | None = None,
        valid: BoolArray | None = None,
        applied: FloatArray | None = None,
    ) -> ControlStep:
        """sticks (B, 2) in [-1, 1]; ranges (B, 4m) m, NaN = nothing; counts (B, 2).

        valid (B,): robots whose counts are a real reading (default all). The others are not
        stepped at all: their state is kept and their torque is 0, so placeholder counts of a
        robot whose encoders have not come yet are never taken for its wheels' position.
        """
        sticks = np.asarray(sticks, dtype=np.float64)
        counts = np.asarray(counts, dtype=np.int64)
        ok = None if valid is None else np.asarray(valid, dtype=np.bool_).reshape(self.b)
        modes = self.modes
        if estop is not None and estop.any():
            # An e-stop lets go of the sticks and brakes within v̇max whatever the condition.
            sticks = np.where(estop[:, None], 0.0, sticks)
            modes = Modes(modes.avoidance, modes.tumble | estop, modes.governor)
        odom = odom_step(self.odom_params, self.odom, counts, dt)
        ref, servo = self.ref, self.servo
        if applied is not None:
            # The driver's report of the torque it really applied over the last period (NaN:
            # no report) replaces the servo's own last command in its observer: a command that
            # came late or was overridden by a brake must not be taken as having acted.
            a = np.asarray(applied, dtype=np.float64).reshape(self.b, 2)
            servo = dataclasses.replace(servo, torque=np.where(np.isfinite(a), a, servo.torque))
        second = self.readings == 1
        if ok is not None:
            second &= ok
        if second.any():
            ref, servo = self._take_over(second, counts, odom, dt)
        bounds = gaps = None
        if self.memory is not None:
            # Not np.nan_to_num: its wrapper cost a tenth of a robot's whole step.
            along = np.abs(odom.v) * dt
            along = np.where(np.isfinite(along), along, 0.0)
            turn = self.ref_params.half_track * np.abs(odom.omega) * dt
            turn = np.where(np.isfinite(turn), turn, 0.0)
            if ok is not None:
                # A robot not stepped (no real counts yet) has not moved either.
                along, turn = np.where(ok, along, 0.0), np.where(ok, turn, 0.0)
            self.motion = self.motion + along + turn
            self.travel = self.travel + along
            self.memory.update(self.motion, self.travel, ranges, odom.x, odom.y, odom.phi, ok)
            bounds, gaps = self.memory.bounds, self.memory.gaps
        ref, out = reference_step(
            self.ref_params, modes, ref, sticks[:, 0], sticks[:, 1], ranges, dt, bounds, gaps
        )
        servo, torque = servo_step(self.servo_params, servo, out, counts, dt)
        if ok is None or ok.all():
            self.ref, self.servo, self.odom = ref, servo, odom
            self.readings = np.minimum(self.readings + 1, 2)
        else:
            self.ref = _rows(ok, ref, self.ref)
            self.servo = _rows(ok, servo, self.servo)
            self.odom = _rows(ok, odom, self.odom)
            self.readings = np.where(ok, np.minimum(self.readings + 1, 2), self.readings)
            torque = np.where(ok[:, None], torque, 0.0)
        if estop is not None and estop.any():
            # The driver brakes while the command says e-stop, whatever torque it carries: a
            # servo that went on tracking would wind up against the brake and lurch at the
            # torque limit on release. Tracking starts again, as after a break.
            torque = np.where(estop[:, None], 0.0, torque)
            self._resync_rows(estop)
        return ControlStep(torque=torque, ref=out, odom=self.odom)

    def resync(self) -> None:
        """Track every robot again as at start-up: the next counts are only recorded (torque
        0) and the ones after take over from the measured speeds."""
        self._resync_rows(np.ones(self.b, dtype=np.bool_))

    def _resync_rows(self, rows: BoolArray) -> None:
        self.readings = np.where(rows, 0, self.readings)
        initialised = self.servo.initialised & ~rows
        self.servo = dataclasses.replace(self.servo, initialised=initialised)

    def _take_over(
        self, second: BoolArray, counts: IntArray, odom: OdomState, dt: float
    ) -> tuple[RefState, ServoState]:
        """Reference and servo states for robots at their second reading: robots whose wheels
        turned since the first start from the measured speeds (the odometry's v, ω and the
        servo's wheel speeds, from the same two readings)."""
        moved = counts - self.servo.last_counts
        # Wheels that did not turn are at rest: after a break or an e-stop the reference
        # must start from that too, not from the speed it had when it was cut off.
        take = second
        if not take.any() or not dt > 0.0:
            return self.ref, self.servo
        measured = RefState.from_measured(odom.v, odom.omega)
        ref = _rows(take, measured, self.ref)
        wheel = moved.astype(np.float64) / (self.servo_params.counts_per_rad * dt)
        speed = np.where(take[:, None], wheel, self.servo.speed)
        return ref, dataclasses.replace(self.servo, speed=speed)
