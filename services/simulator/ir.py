"""The eight IR distance sensors: ray casting against the walls, noise, range, sample-and-hold."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
import numpy.typing as npt

from schemas.config import Config
from services.layout import sensor_layout
from services.simulator.walls import Walls

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
T = TypeVar("T")

_PARALLEL = 1e-12  # |u × e| below this: a ray along a segment does not see it
_ON_WALL = 1e-9  # m: a sensor this far past a wall it touches (rounding) still reads 0


@dataclass(frozen=True)
class IrParams:
    """Sensor angles (rad, robot frame, services.layout order), body radius and the
    Sharp GP2Y0A41SK0F-like range, noise and update period."""

    angles: FloatArray  # (4m,)
    body_radius: float  # m: sensors sit on the body circle
    range_min: float  # m: closer readings clamp here
    range_max: float  # m: nothing reads beyond
    noise_sd: float  # m
    period: float  # s between new values

    @classmethod
    def from_config(cls, cfg: Config) -> IrParams:
        return cls(
            angles=sensor_layout(cfg).angles,
            body_radius=cfg.robot.body_radius,
            range_min=cfg.sensors.range_min,
            range_max=cfg.sensors.range_max,
            noise_sd=cfg.sensors.noise_sd,
            period=cfg.sensors.period,
        )

    @property
    def reach(self) -> float:
        """m from the robot's centre within which a ray can hit anything."""
        return self.body_radius + self.range_max


def cast(
    p: IrParams,
    walls: Walls,
    x: npt.ArrayLike,
    y: npt.ArrayLike,
    phi: npt.ArrayLike,
    *,
    cull: bool = True,
) -> FloatArray:
    """(B, 4m) true range (m) of each sensor to the first wall or obstacle edge along its ray,
    NaN when nothing lies within range_max.

    Ray of sensor a: origin centre + R (cos(φ+a), sin(φ+a)), same direction. Vectorised over
    (robot, candidate segment) pairs × rays, so the work follows the segments actually near
    each robot; `cull=False` pairs every robot with every segment (for checks).
    """
    px = np.atleast_1d(np.asarray(x, dtype=np.float64))
    py = np.atleast_1d(np.asarray(y, dtype=np.float64))
    heading = np.atleast_1d(np.asarray(phi, dtype=np.float64))
    theta = heading[:, None] + p.angles[None, :]  # (B, S)
    ux, uy = np.cos(theta), np.sin(theta)
    ox = px[:, None] + p.body_radius * ux
    oy = py[:, None] + p.body_radius * uy
    if cull:
        idx, valid = walls.near(px, py, p.reach)
    else:
        idx = np.broadcast_to(np.arange(walls.count), (px.shape[0], walls.count))
        valid = np.ones(idx.shape, dtype=np.bool_)
    robot, k = np.nonzero(valid)  # pairs, sorted by robot
    nearest = np.full(theta.shape, np.inf)
    if robot.size:
        seg = idx[robot, k]
        ax = walls.start[seg, 0][:, None]  # (P, 1)
        ay = walls.start[seg, 1][:, None]
        ex = walls.end[seg, 0][:, None] - ax
        ey = walls.end[seg, 1][:, None] - ay
        u_x, u_y = ux[robot], uy[robot]  # (P, S)
        dx = ax - ox[robot]
        dy = ay - oy[robot]
        # o + t u = a + s e by Cramer's rule, with the sign of the determinant folded into the
        # numerators so that the tests need no division.
        den = u_x * ey - u_y * ex
        sign = np.sign(den)
        aden = np.abs(den)
        nt = (dx * ey - dy * ex) * sign  # t · |den|
        ns = (dx * u_y - dy * u_x) * sign  # s · |den|
        hit = (aden > _PARALLEL) & (nt >= -_ON_WALL * aden) & (nt <= p.range_max * aden)
        hit &= (ns >= 0.0) & (ns <= aden)
        t = np.full(nt.shape, np.inf)
        np.divide(nt, aden, out=t, where=hit)
        first = np.flatnonzero(np.r_[True, robot[1:] != robot[:-1]])
        nearest[robot[first]] = np.minimum.reduceat(t, first, axis=0)
    nearest = np.maximum(nearest, 0.0)
    out: FloatArray = np.where(nearest <= p.range_max, nearest, np.nan)
    return out


def measure(p: IrParams, true_ranges: npt.ArrayLike, rng: np.random.Generator) -> FloatArray:
    """Readings from true ranges: + N(0, noise_sd), below range_min clamps to range_min,
    beyond range_max (or nothing seen) is NaN.

    One draw per entry, seen or not, so the random stream does not depend on the geometry.
    """
    r = np.asarray(true_ranges, dtype=np.float64)
    noisy = r + rng.normal(0.0, p.noise_sd, size=r.shape) if p.noise_sd > 0.0 else r
    out: FloatArray = np.where(noisy > p.range_max, np.nan, np.maximum(noisy, p.range_min))
    return out


class SampleHold(Generic[T]):
    """When a sensor of a given period has a new value, and the value it holds meanwhile.

    Sample k is due at simulated time k·period (k = 0, 1, ...); a late caller gets one sample,
    never a burst. Deterministic: it depends only on the times it is given.
    """

    def __init__(self, period: float, start: float = 0.0) -> None:
        if not (period > 0.0 and math.isfinite(period)):
            raise ValueError(f"SampleHold: period must be positive and finite, got {period}")
        self.period = period
        self.start = start
        self._next = 0  # index of the next due sample
        self._value: T | None = None

    @property
    def next_time(self) -> float:
        """s: when the next sample is due."""
        return self.start + self._next * self.period

    @property
    def value(self) -> T | None:
        """The held value (None before the first sample)."""
        return self._value

    def due(self, t: float) -> bool:
        """Whether a new sample is due at simulated time `t` (s)."""
        # Tolerance so that t = k·dt landing on a sample time by float rounding still counts.
        return t >= self.next_time - 1e-9 * self.period

    def hold(self, t: float, value: T) -> T:
        """Take `value` as the sample at `t` and schedule the next one after `t`."""
        self._value = value
        k = math.floor((t - self.start) / self.period + 1e-9)
        self._next = max(self._next, k) + 1
        return value
