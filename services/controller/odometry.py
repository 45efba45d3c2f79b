"""Pose from encoder counts: differential-drive dead reckoning, batched.

Each step moves along the chord of a constant-curvature arc at the midpoint heading
(midpoint integration with the chord factor sinc(Δφ/2)), which is exact for arcs and lines.
phi is continuous (not wrapped), so turns are counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from schemas.config import Config

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
_EPS = float(np.finfo(np.float64).eps)


@dataclass(frozen=True)
class OdomParams:
    counts_per_rad: float  # encoder counts per wheel radian
    wheel_radius: float  # R_w, m
    half_track: float  # L, m

    @classmethod
    def from_config(cls, cfg: Config) -> OdomParams:
        return cls(
            counts_per_rad=cfg.plant.counts_per_rad,
            wheel_radius=cfg.robot.wheel_radius,
            half_track=cfg.robot.half_track,
        )


@dataclass(frozen=True)
class OdomState:
    """x, y (m), phi (rad), v (m/s), omega (rad/s), each (B,); counts (B, 2) left, right."""

    x: FloatArray
    y: FloatArray
    phi: FloatArray
    v: FloatArray
    omega: FloatArray
    last_counts: IntArray
    initialised: BoolArray  # (B,): False until the first counts have been recorded

    @classmethod
    def start(
        cls,
        b: int,
        x: float | FloatArray = 0.0,
        y: float | FloatArray = 0.0,
        phi: float | FloatArray = 0.0,
    ) -> OdomState:
        """B robots at rest at the starting pose (scalars or (B,) arrays), counts not yet seen."""
        return cls(
            x=np.full(b, x, dtype=np.float64),
            y=np.full(b, y, dtype=np.float64),
            phi=np.full(b, phi, dtype=np.float64),
            v=np.zeros(b),
            omega=np.zeros(b),
            last_counts=np.zeros((b, 2), dtype=np.int64),
            initialised=np.zeros(b, dtype=np.bool_),
        )


def odom_step(p: OdomParams, state: OdomState, counts: IntArray, dt: float) -> OdomState:
    """Advance the pose by the wheel rotation since the last counts (B, 2); dt (s) > 0.

    The first call for a robot only records its counts.
    """
    counts = np.asarray(counts, dtype=np.int64)
    ready = state.initialised
    delta = np.where(ready[:, None], counts - state.last_counts, 0).astype(np.float64)
    travel = delta * (p.wheel_radius / p.counts_per_rad)  # (B, 2) wheel arc lengths, m
    ds = 0.5 * (travel[:, 0] + travel[:, 1])
    dphi = (travel[:, 1] - travel[:, 0]) / (2.0 * p.half_track)
    chord = ds * _sinc(dphi / (2.0 * np.pi))  # sinc(x) = sin(πx)/(πx)
    mid = state.phi + 0.5 * dphi
    rate = 1.0 / dt if dt > 0.0 else 0.0
    return OdomState(
        x=state.x + chord * np.cos(mid),
        y=state.y + chord * np.sin(mid),
        phi=state.phi + dphi,
        v=np.where(ready, ds * rate, state.v),
        omega=np.where(ready, dphi * rate, state.omega),
        last_counts=counts.copy(),
        initialised=np.ones(ready.shape, dtype=np.bool_),
    )


def _sinc(x: FloatArray) -> FloatArray:
    """np.sinc's own formula (numpy 2: sin(y)/y, y = πx or eps at 0) without its wrapper."""
    y = np.pi * x
    y = np.where(y != 0.0, y, _EPS)
    out: FloatArray = np.sin(y)
    out /= y
    return out
