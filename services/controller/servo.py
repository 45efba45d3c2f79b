"""Wheel servo: PI on wheel speed from encoder counts, feed-forward of the reference accelerations.

Pure numpy over a batch axis; column 0 is the left wheel, 1 the right. Anti-windup by
conditional integration (the integral holds while the output is saturated in the direction
of the error) and a clamp of the integral to what the torque limit can use.

Wheel speed comes from an observer, not from count differences. A 500 PPR encoder read every
1 ms quantises a count difference to 0.165 rad/s of wheel speed, and through kp that is a
torque jitter worth ±0.5 m/s² on the 5.4 kg robot (20 % of g cot δ). A count difference is
also the mean speed over the last period, 1.5 periods behind the reference speed (for the end
of the coming period) it was compared with, so every step of the reference acceleration became
a torque kick on top of the feed-forward's. The observer runs the nominal robot (Eq. 1-2 with
M0, I) on the torque it applied, plus a constant-acceleration disturbance (friction, load, a
wall), and corrects it with the counts. The error is the reference speed for the end of the
coming period less the speed the observer expects then under the feed-forward alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
import numpy.typing as npt

from schemas.config import Config
from services import fastnp as _umath
from services.controller.reference import RefOutput
from services.fastnp import count_nonzero as _count

FloatArray = npt.NDArray[np.float64]
# np.clip's ufunc and np.count_nonzero's C function, without their Python wrappers (the
# same numbers; a wrapper costs more than the work on a few dozen robots).
_clip: np.ufunc = _umath.clip
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

# Counts are floor(angle · counts_per_rad): the wheel sits somewhere in [count, count + 1).
_MID_COUNT = 0.5


@dataclass(frozen=True)
class ServoParams:
    kp: float  # N m per rad/s of wheel speed error
    ki: float  # N m per rad of integrated error
    feedforward: bool
    torque_limit: float  # N m at the wheel
    observer_bandwidth: float  # rad/s: the speed observer's triple pole
    counts_per_rad: float  # encoder counts per wheel radian
    mass0: float  # M0, kg: nominal robot for the feed-forward and the observer
    inertia: float  # I, kg m²
    half_track: float  # L, m
    wheel_radius: float  # R_w, m
    # s, the control period: the horizon the reference is given for (the end of the coming
    # period), whatever time the last step covered
    period: float

    @classmethod
    def from_config(cls, cfg: Config) -> ServoParams:
        return cls(
            kp=cfg.servo.kp,
            ki=cfg.servo.ki,
            feedforward=cfg.servo.feedforward,
            torque_limit=cfg.servo.torque_limit,
            observer_bandwidth=cfg.servo.observer_bandwidth,
            counts_per_rad=cfg.plant.counts_per_rad,
            mass0=cfg.robot.mass0,
            inertia=cfg.robot.inertia,
            half_track=cfg.robot.half_track,
            wheel_radius=cfg.robot.wheel_radius,
            period=cfg.timing.control_period,
        )

    @cached_property
    def accel_per_torque(self) -> FloatArray:
        """(2, 2) wheel accelerations per wheel torque on the nominal robot: from Eq. (1)-(2),
        θ̈_l,r = [(τ_l + τ_r)/M0 ∓ L² (τ_r − τ_l)/I] / R_w²; symmetric."""
        common = 1.0 / self.mass0
        turn = self.half_track**2 / self.inertia
        same, other = common + turn, common - turn
        out: FloatArray = np.array([[same, other], [other, same]]) / self.wheel_radius**2
        return out

    @cached_property
    def wheel_accel_gains(self) -> tuple[float, float]:
        """`accel_per_torque` as its two entries: a wheel's acceleration per N m on itself
        and per N m on the other wheel (the matrix is symmetric with an equal diagonal)."""
        m = self.accel_per_torque
        return float(m[0, 0]), float(m[0, 1])


@dataclass(frozen=True)
class ServoState:
    """Per robot and wheel, each (B, 2) unless noted.

    integral: ∫ speed error (rad); speed: observed wheel speed at the last counts (rad/s);
    disturbance: observed wheel acceleration the nominal robot does not explain (rad/s²);
    phase: observed wheel angle less the last count (counts, ~[0, 1) when tracking);
    torque: the last command, which acts until the next counts (N m).
    """

    integral: FloatArray
    speed: FloatArray
    disturbance: FloatArray
    phase: FloatArray
    torque: FloatArray
    last_counts: IntArray  # (B, 2)
    initialised: BoolArray  # (B,): False until the first counts have been recorded

    @classmethod
    def zeros(cls, b: int) -> ServoState:
        z = np.zeros((b, 2))
        return cls(
            integral=z.copy(),
            speed=z.copy(),
            disturbance=z.copy(),
            phase=z + _MID_COUNT,
            torque=z.copy(),
            last_counts=np.zeros((b, 2), dtype=np.int64),
            initialised=np.zeros(b, dtype=np.bool_),
        )


def feedforward_torque(p: ServoParams, v_dot: FloatArray, omega_dot: FloatArray) -> FloatArray:
    """Wheel torques (B, 2) that give v̇, ω̇ on the nominal robot (Eq. 1-2 with M0, I)."""
    total = p.mass0 * v_dot  # F_l + F_r
    diff = p.inertia * omega_dot / p.half_track  # F_r − F_l
    out: FloatArray = np.empty((*np.shape(total), 2))
    np.subtract(total, diff, out=out[:, 0])
    np.add(total, diff, out=out[:, 1])
    out /= 2.0
    out *= p.wheel_radius
    return out


def nominal_wheel_accel(p: ServoParams, torque: FloatArray) -> FloatArray:
    """Wheel accelerations (B, 2), rad/s², that `torque` gives the nominal robot (Eq. 1-2).

    Products and a sum, not `torque @ accel_per_torque`: numpy hands a matmul to BLAS, and
    the routine it picks (gemv for one row, gemm for more) and the kernel BLAS then runs
    (fused multiply-adds or not, blocked by size and CPU) follow the shape of the whole
    batch, so a robot's accelerations changed in the last bit with the number of robots
    beside it. Elementwise ufuncs round each product and each sum on its own, whatever the
    batch size, the row or the SIMD width. Own torque times the diagonal plus the other
    wheel's times the off-diagonal: one row through the matrix, in three ufunc calls.
    """
    own, other = p.wheel_accel_gains
    out: FloatArray = torque * own
    out += torque[..., ::-1] * other
    return out


@lru_cache(maxsize=64)
def observer_gains(bandwidth: float, dt: float) -> tuple[float, float, float]:
    """Gains (angle, speed, disturbance; in counts per period^k) that put the observer's three
    error poles at z = exp(−bandwidth·dt): the predict-correct filter's characteristic
    polynomial is then (z − p)³."""
    p = math.exp(-bandwidth * dt)
    q = 1.0 - p
    return 1.0 - p**3, 1.5 * q * q * (1.0 + p), q**3


def servo_step(
    p: ServoParams, state: ServoState, ref: RefOutput, counts: IntArray, dt: float
) -> tuple[ServoState, FloatArray]:
    """Torques (B, 2) in N m, always finite and within ±torque_limit.

    The first call for a robot only records its counts (torque 0). A non-finite reference
    counts as zero, and a dt that is not positive keeps the observer and the integral.
    """
    counts = np.asarray(counts, dtype=np.int64)
    # Any input is allowed: overflow and NaN are cleaned up below, never raised.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _law(p, state, ref, counts, dt)


def _finite(x: FloatArray, fallback: float | FloatArray = 0.0) -> FloatArray:
    ok = np.isfinite(x)
    if _count(ok) == ok.size:
        return x
    return np.where(ok, x, fallback)


def _observe(
    p: ServoParams, state: ServoState, counts: IntArray, dt: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Observed speed (rad/s), disturbance (rad/s²) and phase (counts) at these counts."""
    scale = p.counts_per_rad * dt  # rad/s -> counts per period
    l_angle, l_speed, l_dist = observer_gains(p.observer_bandwidth, dt)
    speed = state.speed * scale
    dist = state.disturbance * (scale * dt)
    accel = nominal_wheel_accel(p, state.torque) * (scale * dt) + dist
    moved = (counts - state.last_counts).astype(np.float64)
    phase = state.phase + speed + 0.5 * accel - moved
    err = _MID_COUNT - phase
    phase += l_angle * err
    speed = (speed + accel + l_speed * err) / scale
    dist = (dist + l_dist * err) / (scale * dt)
    # A jump no observer can follow (garbage counts) restarts it at rest.
    sane = np.isfinite(speed + dist + phase)
    if _count(sane) != sane.size:
        speed, dist = np.where(sane, speed, 0.0), np.where(sane, dist, 0.0)
        phase = np.where(sane, phase, _MID_COUNT)
    return speed, dist, phase


def _law(
    p: ServoParams, state: ServoState, ref: RefOutput, counts: IntArray, dt: float
) -> tuple[ServoState, FloatArray]:
    ok_dt = bool(np.isfinite(dt) and dt > 0.0)
    fresh = ~state.initialised
    if ok_dt:
        speed, dist, phase = _observe(p, state, counts, dt)
    else:
        speed, dist, phase = state.speed, state.disturbance, state.phase

    target = np.empty(speed.shape)
    target[:, 0] = ref.wheel_l
    target[:, 1] = ref.wheel_r
    target = _finite(target)
    ff = feedforward_torque(p, ref.v_dot, ref.omega_dot) if p.feedforward else np.zeros_like(speed)
    ff = _finite(ff)
    # Reference and expected speed for the same instant, the end of this period. Not with the
    # disturbance: against a wall it is the reaction to the last torque, not to this one.
    # The observer above covered the whole `dt` since the last counts; this torque acts for
    # the coming period only, so a late reading (real time: dt of several periods) must not
    # predict dt ahead: a long late brake taken as still to come turns a stop into a kick.
    step_dt = min(dt, p.period) if ok_dt else 0.0
    error = target - (speed + nominal_wheel_accel(p, ff) * step_dt)

    lim = p.torque_limit
    base = ff + p.kp * error
    candidate = state.integral + error * step_dt
    if p.ki > 0.0:
        # The integral never needs to hold more than twice the limit's worth of torque.
        bound = 2.0 * lim / p.ki
        candidate = _clip(candidate, -bound, bound)
    trial = base + p.ki * candidate
    # Conditional integration: freeze while saturated and the error pushes further out.
    winding = (np.abs(trial) > lim) & (np.sign(error) == np.sign(trial))
    integral = _finite(np.where(winding, state.integral, candidate))
    torque = _finite(_clip(base + p.ki * integral, -lim, lim))

    if _count(fresh):
        # A robot's first counts: nothing to compare them with yet.
        f = fresh[:, None]
        torque, integral = np.where(f, 0.0, torque), np.where(f, 0.0, integral)
        speed, dist = np.where(f, 0.0, speed), np.where(f, 0.0, dist)
        phase = np.where(f, _MID_COUNT, phase)
    new = ServoState(
        integral=integral,
        speed=speed,
        disturbance=dist,
        phase=phase,
        torque=torque,
        last_counts=counts.copy(),
        initialised=np.ones(state.initialised.shape, dtype=np.bool_),
    )
    return new, torque
