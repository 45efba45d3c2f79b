"""Where the eight IR sensors sit and look: one layout shared by the controller and simulator.

Robot frame: angle 0 is straight ahead, counter-clockwise positive (left is +90°). The paper's
ψ_i is measured from the wheel axis, so a front-left sensor at ψ looks 90° − ψ left of ahead.
Readings are ordered [front-left ψ_1..ψ_m, front-right, rear-left, rear-right]; each sensor
sits on the body circle and looks radially outwards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from schemas.config import Config

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SensorLayout:
    """Angles (rad, robot frame) of the 4·m sensors and the index of each quarter."""

    angles: FloatArray  # (4m,)
    m: int

    @property
    def front_left(self) -> slice:
        return slice(0, self.m)

    @property
    def front_right(self) -> slice:
        return slice(self.m, 2 * self.m)

    @property
    def rear_left(self) -> slice:
        return slice(2 * self.m, 3 * self.m)

    @property
    def rear_right(self) -> slice:
        return slice(3 * self.m, 4 * self.m)

    @property
    def count(self) -> int:
        return 4 * self.m


def sensor_layout(cfg: Config) -> SensorLayout:
    """The layout of `cfg.reference.sensor_angles_deg` (ψ_i, deg from the wheel axis)."""
    off = np.array([math.radians(90.0 - psi) for psi in cfg.reference.sensor_angles_deg])
    # Rear-left is the front-left sensor mirrored through the wheel axis: 180° − offset.
    angles = np.concatenate([off, -off, math.pi - off, -(math.pi - off)])
    return SensorLayout(angles=angles.astype(np.float64), m=cfg.reference.m)
