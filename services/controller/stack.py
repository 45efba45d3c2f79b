"""The controller's whole per-period work for B robots: reference model, servo, odometry.

The controller node and the in-process runner both call `ControllerBatch.step`, so the two
compute the same torques from the same inputs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from schemas.config import Config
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


@dataclass(frozen=True)
class ControlStep:
    torque: FloatArray  # (B, 2) N m
    ref: RefOutput
    odom: OdomState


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
        odom = OdomState.start(self.b)
        self.odom = OdomState(
            x=start[:, 0].copy(),
            y=start[:, 1].copy(),
            phi=start[:, 2].copy(),
            v=odom.v,
            omega=odom.omega,
            last_counts=odom.last_counts,
            initialised=odom.initialised,
        )

    def step(
        self,
        sticks: FloatArray,
        ranges: FloatArray,
        counts: IntArray,
        dt: float,
        estop: BoolArray | None = None,
    ) -> ControlStep:
        """sticks (B, 2) in [-1, 1]; ranges (B, 4m) m, NaN = nothing; counts (B, 2)."""
        sticks = np.asarray(sticks, dtype=np.float64)
        modes = self.modes
        if estop is not None and estop.any():
            # An e-stop lets go of the sticks and brakes within v̇max whatever the condition.
            sticks = np.where(estop[:, None], 0.0, sticks)
            modes = Modes(modes.avoidance, modes.tumble | estop, modes.governor)
        self.ref, out = reference_step(
            self.ref_params, modes, self.ref, sticks[:, 0], sticks[:, 1], ranges, dt
        )
        self.servo, torque = servo_step(self.servo_params, self.servo, out, counts, dt)
        self.odom = odom_step(self.odom_params, self.odom, counts, dt)
        return ControlStep(torque=torque, ref=out, odom=self.odom)
