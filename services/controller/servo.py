"""Wheel servo: PI on wheel speed from encoder counts, feed-forward of the reference accelerations.

Pure numpy over a batch axis; column 0 is the left wheel, 1 the right. Anti-windup by
conditional integration (the integral holds while the output is saturated in the direction
of the error) and a clamp of the integral to what the torque limit can use.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from schemas.config import Config
from services.controller.reference import RefOutput

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class ServoParams:
    kp: float  # N m per rad/s of wheel speed error
    ki: float  # N m per rad of integrated error
    feedforward: bool
    torque_limit: float  # N m at the wheel
    counts_per_rad: float  # encoder counts per wheel radian
    mass0: float  # M0, kg: nominal robot for the feed-forward
    inertia: float  # I, kg m²
    half_track: float  # L, m
    wheel_radius: float  # R_w, m

    @classmethod
    def from_config(cls, cfg: Config) -> ServoParams:
        return cls(
            kp=cfg.servo.kp,
            ki=cfg.servo.ki,
            feedforward=cfg.servo.feedforward,
            torque_limit=cfg.servo.torque_limit,
            counts_per_rad=cfg.plant.counts_per_rad,
            mass0=cfg.robot.mass0,
            inertia=cfg.robot.inertia,
            half_track=cfg.robot.half_track,
            wheel_radius=cfg.robot.wheel_radius,
        )


@dataclass(frozen=True)
class ServoState:
    """integral: ∫ speed error (rad), speed: last measured wheel speeds (rad/s), each (B, 2)."""

    integral: FloatArray
    speed: FloatArray
    last_counts: IntArray  # (B, 2)
    initialised: BoolArray  # (B,): False until the first counts have been recorded

    @classmethod
    def zeros(cls, b: int) -> ServoState:
        return cls(
            integral=np.zeros((b, 2)),
            speed=np.zeros((b, 2)),
            last_counts=np.zeros((b, 2), dtype=np.int64),
            initialised=np.zeros(b, dtype=np.bool_),
        )


def feedforward_torque(p: ServoParams, v_dot: FloatArray, omega_dot: FloatArray) -> FloatArray:
    """Wheel torques (B, 2) that give v̇, ω̇ on the nominal robot (Eq. 1-2 with M0, I)."""
    total = p.mass0 * v_dot  # F_l + F_r
    diff = p.inertia * omega_dot / p.half_track  # F_r − F_l
    out: FloatArray = np.stack([(total - diff) / 2.0, (total + diff) / 2.0], axis=1)
    return out * p.wheel_radius


def servo_step(
    p: ServoParams, state: ServoState, ref: RefOutput, counts: IntArray, dt: float
) -> tuple[ServoState, FloatArray]:
    """Torques (B, 2) in N m, always finite and within ±torque_limit.

    The first call for a robot only records its counts (torque 0). A non-finite reference
    counts as zero, and a dt that is not positive keeps the last speed and integral.
    """
    counts = np.asarray(counts, dtype=np.int64)
    # Any input is allowed: overflow and NaN are cleaned up below, never raised.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        torque, integral, measured = _law(p, state, ref, counts, dt)

    new = ServoState(
        integral=integral,
        speed=np.where(np.isfinite(measured), measured, 0.0),
        last_counts=counts.copy(),
        initialised=np.ones_like(state.initialised),
    )
    return new, torque


def _law(
    p: ServoParams, state: ServoState, ref: RefOutput, counts: IntArray, dt: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Torque, new integral and measured wheel speed (B, 2)."""
    ok_dt = bool(np.isfinite(dt) and dt > 0.0)
    if ok_dt:
        delta = (counts - state.last_counts).astype(np.float64)
        measured = delta / (p.counts_per_rad * dt)
    else:
        measured = state.speed
    measured = np.where(state.initialised[:, None], measured, 0.0)

    target = np.stack([ref.wheel_l, ref.wheel_r], axis=1)
    target = np.where(np.isfinite(target), target, 0.0)
    error = target - measured
    ff = feedforward_torque(p, ref.v_dot, ref.omega_dot) if p.feedforward else np.zeros_like(error)
    ff = np.where(np.isfinite(ff), ff, 0.0)

    lim = p.torque_limit
    base = ff + p.kp * error
    step_dt = dt if ok_dt else 0.0
    candidate = state.integral + error * step_dt
    if p.ki > 0.0:
        # The integral never needs to hold more than twice the limit's worth of torque.
        bound = 2.0 * lim / p.ki
        candidate = np.clip(candidate, -bound, bound)
    trial = base + p.ki * candidate
    # Conditional integration: freeze while saturated and the error pushes further out.
    winding = (np.abs(trial) > lim) & (np.sign(error) == np.sign(trial))
    integral = np.where(winding, state.integral, candidate)
    integral = np.where(np.isfinite(integral), integral, 0.0)

    torque = np.clip(base + p.ki * integral, -lim, lim)
    torque = np.where(np.isfinite(torque), torque, 0.0)
    fresh = ~state.initialised
    torque = np.where(fresh[:, None], 0.0, torque)
    integral = np.where(fresh[:, None], 0.0, integral)

    return torque, integral, measured
