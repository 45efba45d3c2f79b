"""Reference model: Eq. (3)-(5) avoidance, Eq. (16)-(20) tumble limit and a4's speed governor.

Pure numpy over a leading batch axis (B robots), no I/O, no clock. Integration is exact for
the linear friction: over one step the forcing (sticks, steering, brake, governor) is held
and v, ω follow the closed-form first-order response, so constant sticks give exactly
(u_r+u_l)/C_v·(1−exp(−C_v t/M)) and (u_r−u_l)L/C_φ·(1−exp(−C_φ t/I)) at every step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from schemas.config import Config
from schemas.errors import ConfigError
from services import fastnp as _umath
from services.fastnp import count_nonzero as _count
from services.layout import SensorLayout, sensor_layout

FloatArray = npt.NDArray[np.float64]
# np.clip's ufunc and np.count_nonzero's C function, without their Python wrappers (the
# same numbers; a wrapper costs more than the work on a few dozen robots).
_clip: np.ufunc = _umath.clip
BoolArray = npt.NDArray[np.bool_]

# a4 plans its stops at this fraction of v̇max so that the governor has the rest of the
# tumble limit in hand to catch up when the limit speed falls (it falls at ~v̇max itself).
GOVERNOR_DECEL_FRACTION = 0.8
# m/s: width of the softplus that turns overspeed into governor force (smooth, no switch).
GOVERNOR_WIDTH = 0.02


@dataclass(frozen=True)
class RefParams:
    """Everything `reference_step` needs, SI units."""

    inertia: float  # I, kg m²
    mass0: float  # M0, kg
    half_track: float  # L, m
    wheel_radius: float  # R_w, m
    body_radius: float  # R, m
    c_phi: float  # C_φ, N m s/rad
    c_v: float  # C_v, N s/m
    alpha: float  # α_i, N m^(1+1/n)
    beta: float  # β_i, N m^(1/n)
    n: int
    accel_limit: float  # v̇max, m/s² (Eq. 19)
    range_min: float  # m, readings below are clamped here
    range_max: float  # m, edge of the sensing range
    stick_force: float  # N at full stick
    governor_margin: float  # m, a4 stops at least this short
    governor_gain: float  # N per m/s of overspeed
    governor_lag: float  # s, IR update period + one control period
    governor_decel: float  # m/s², the deceleration a4 plans its stops with
    governor_width: float  # m/s, softplus width
    layout: SensorLayout

    @classmethod
    def from_config(cls, cfg: Config) -> RefParams:
        r = cfg.reference
        return cls(
            inertia=cfg.robot.inertia,
            mass0=cfg.robot.mass0,
            half_track=cfg.robot.half_track,
            wheel_radius=cfg.robot.wheel_radius,
            body_radius=cfg.robot.body_radius,
            c_phi=r.c_phi,
            c_v=r.c_v,
            alpha=r.alpha,
            beta=r.beta,
            n=r.n,
            accel_limit=cfg.accel_limit,
            range_min=cfg.sensors.range_min,
            range_max=cfg.sensors.range_max,
            stick_force=r.stick_force,
            governor_margin=r.governor_margin,
            governor_gain=r.governor_gain,
            governor_lag=cfg.sensors.period + cfg.timing.control_period,
            governor_decel=GOVERNOR_DECEL_FRACTION * cfg.accel_limit,
            governor_width=GOVERNOR_WIDTH,
            layout=sensor_layout(cfg),
        )

    @cached_property
    def sensor_cos(self) -> FloatArray:
        """|cos θ_i| of each sensor's ray against the line of travel, (4m,)."""
        out: FloatArray = np.abs(np.cos(self.layout.angles))
        return out

    @cached_property
    def sensing_edge(self) -> tuple[float, float]:
        """How far ahead (front half) and behind (rear half) the body the sensors reach, m.

        The farthest-reaching ray of each half: (R + range_max)|cos θ| − R.
        """
        reach = (self.body_radius + self.range_max) * self.sensor_cos - self.body_radius
        half = 2 * self.layout.m
        return float(reach[:half].max()), float(reach[half:].max())

    @cached_property
    def range_memo(self) -> _RangeMemo:
        """The last IR scan's derived terms (see `_ranges`)."""
        return _RangeMemo()

    @property
    def top_speed(self) -> float:
        """Steady speed at full sticks, m/s: 2·stick_force/C_v."""
        return 2.0 * self.stick_force / self.c_v


@dataclass(frozen=True)
class Modes:
    """Which parts of the model act, per robot, so one batch may mix conditions."""

    avoidance: BoolArray  # (B,) a2, a3, a4: steering and brake of Eq. (3)-(4)
    tumble: BoolArray  # (B,) a3, a4: M(t) raised so |v̇| <= v̇max (Eq. 20)
    governor: BoolArray  # (B,) a4: speed limited so the robot can always stop in time


_CONDITION_MODES = {
    "a1": (False, False, False),
    "a2": (True, False, False),
    "a3": (True, True, False),
    "a4": (True, True, True),
}


def condition_modes(conditions: Sequence[str]) -> Modes:
    """Modes of conditions 'a1'..'a4', one per robot."""
    rows = []
    for i, c in enumerate(conditions):
        if c not in _CONDITION_MODES:
            raise ConfigError("conditions", f"[{i}]", f"unknown condition {c!r} (use a1..a4)")
        rows.append(_CONDITION_MODES[c])
    a = np.array(rows, dtype=np.bool_).reshape(len(rows), 3)
    return Modes(avoidance=a[:, 0].copy(), tumble=a[:, 1].copy(), governor=a[:, 2].copy())


@dataclass(frozen=True)
class RefState:
    """Reference speeds: v (m/s), omega (rad/s), each (B,)."""

    v: FloatArray
    omega: FloatArray

    @classmethod
    def zeros(cls, b: int) -> RefState:
        return cls(v=np.zeros(b), omega=np.zeros(b))

    @classmethod
    def from_measured(cls, v: FloatArray, omega: FloatArray) -> RefState:
        """Start from measured speeds (odometry), so a restarted controller does not jolt."""
        return cls(
            v=np.nan_to_num(np.asarray(v, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0),
            omega=np.nan_to_num(
                np.asarray(omega, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0
            ),
        )


@dataclass(frozen=True)
class RefOutput:
    """Every term of the `reference` message, arrays (B,).

    u_l, u_r (N); v, omega: speeds after the step; v_dot, omega_dot: mean accelerations over
    the step (so v = v_prev + v_dot·dt exactly); mass: M(t) (kg); steer (N m); brake and
    governor (N, >= 0, opposing travel, as applied); d_l, d_r: nearest active left/right
    reading (m, NaN = none); wheel_l, wheel_r: θ̇_ld, θ̇_rd (rad/s, Eq. 5).
    """

    u_l: FloatArray
    u_r: FloatArray
    v: FloatArray
    omega: FloatArray
    v_dot: FloatArray
    omega_dot: FloatArray
    mass: FloatArray
    steer: FloatArray
    brake: FloatArray
    governor: FloatArray
    d_l: FloatArray
    d_r: FloatArray
    wheel_l: FloatArray
    wheel_r: FloatArray


def _finite_or_zero(x: FloatArray) -> FloatArray:
    return np.where(np.isfinite(x), x, 0.0)


def _side(
    fwd: BoolArray, rev: BoolArray, front: FloatArray, rear: FloatArray, empty: float
) -> FloatArray:
    """Per robot, the front value when travelling forward, rear when reversing, else empty."""
    return np.where(fwd, front, np.where(rev, rear, empty))


def governor_limit(p: RefParams, room: FloatArray) -> FloatArray:
    """The speed (m/s) from which the robot stops within `room` (m) at p.governor_decel.

    Stopping distance counted: v·lag (IR update period and a control period pass before a
    new reading acts) plus v²/(2a). Continuous in `room`, 0 when there is no room left.
    """
    a = p.governor_decel
    at = a * p.governor_lag
    out: FloatArray = np.sqrt(at * at + 2.0 * a * np.maximum(room, 0.0)) - at
    return out


@dataclass(frozen=True)
class _Ranges:
    """What one IR scan gives the model whatever the motion: the clamped readings, their
    n-th root sums per quarter, nearest per quarter and a4's shortfall per half."""

    r: FloatArray  # (B, 4m) clamped, NaN = nothing
    seen: BoolArray  # (B, 4m)
    quarter_inv: FloatArray  # (B, 4)
    quarter_min: FloatArray  # (B, 4)
    short_front: FloatArray | None  # (B,) for the governor, computed when first needed
    short_rear: FloatArray | None


class _RangeMemo:
    """The last scan's _Ranges: the IR holds a reading for many control periods, and the
    derived terms are a pure function of it (keyed by its bytes, so equal scans only)."""

    def __init__(self) -> None:
        self.key: bytes | None = None
        self.value: _Ranges | None = None


def _ranges(p: RefParams, ranges: FloatArray) -> _Ranges:
    r = np.asarray(ranges, dtype=np.float64)
    key = r.tobytes() + repr(r.shape).encode()
    memo = p.range_memo
    if memo.key == key and memo.value is not None:
        return memo.value
    seen = np.isfinite(r)
    r = np.where(seen, np.maximum(r, p.range_min), np.nan)
    inv = np.where(seen, np.power(np.where(seen, r, 1.0), -1.0 / p.n), 0.0)
    # Quarters [front-left, front-right, rear-left, rear-right] (the layout's order, m each).
    b, m = r.shape[0], p.layout.m
    out = _Ranges(
        r=r,
        seen=seen,
        quarter_inv=inv.reshape(b, 4, m).sum(axis=2),
        quarter_min=np.fmin.reduce(r.reshape(b, 4, m), axis=2),
        short_front=None,
        short_rear=None,
    )
    memo.key, memo.value = key, out
    return out


def _shortfall(p: RefParams, rg: _Ranges) -> tuple[FloatArray, FloatArray]:
    """Per robot, the largest amount by which an active reading of the front (rear) half
    falls short of range_max, projected on the travel direction (see `_governor`)."""
    if rg.short_front is None or rg.short_rear is None:
        r, seen = rg.r, rg.seen
        half = 2 * p.layout.m
        short = np.where(seen, p.range_max - np.minimum(np.where(seen, r, 0.0), p.range_max), 0.0)
        short = short * p.sensor_cos
        # Filled in once per scan (the memo keeps this object while the scan lasts).
        object.__setattr__(rg, "short_front", short[:, :half].max(axis=1))
        object.__setattr__(rg, "short_rear", short[:, half:].max(axis=1))
    assert rg.short_front is not None
    assert rg.short_rear is not None
    return rg.short_front, rg.short_rear


def reference_step(
    p: RefParams,
    modes: Modes,
    state: RefState,
    stick_l: FloatArray,
    stick_r: FloatArray,
    ranges: FloatArray,
    dt: float,
) -> tuple[RefState, RefOutput]:
    """Advance the reference model by dt (s).

    stick_l, stick_r: (B,) deflections in [-1, 1]; ranges: (B, 4m) in the layout's order,
    NaN = nothing in range.
    """
    v = state.v
    w = state.omega
    u_l = _clip(_finite_or_zero(np.asarray(stick_l, dtype=np.float64)), -1.0, 1.0)
    u_r = _clip(_finite_or_zero(np.asarray(stick_r, dtype=np.float64)), -1.0, 1.0)
    u_l *= p.stick_force
    u_r *= p.stick_force
    u = u_l + u_r

    # Travel direction: sign of v; at rest the side the sticks push toward; no drive: none.
    s = np.where(v != 0.0, np.sign(v), np.sign(u))
    fwd = s > 0.0
    rev = s < 0.0

    # The active half of the quarters.
    rg = _ranges(p, ranges)
    fwd2, rev2 = fwd[:, None], rev[:, None]
    qi, qm = rg.quarter_inv, rg.quarter_min
    inv_lr = _side(fwd2, rev2, qi[:, :2], qi[:, 2:], 0.0)
    d_lr = _side(fwd2, rev2, qm[:, :2], qm[:, 2:], math.nan)
    inv_l, inv_r = inv_lr[:, 0], inv_lr[:, 1]

    avoid = modes.avoidance
    # Eq. (3) steering, times the sign of travel so that it turns away in reverse too.
    steer = np.where(avoid, s * p.alpha * (inv_r - inv_l), 0.0)
    # Eq. (4) brake, a magnitude opposing travel.
    brake = np.where(avoid, p.beta * (inv_l + inv_r), 0.0)
    if _count(modes.governor):
        front, rear = _shortfall(p, rg)
        force_gov = _governor(p, v, front, rear, fwd)
        gov = np.where(modes.governor & (s != 0.0), force_gov, 0.0)
    else:
        gov = np.zeros_like(v)

    # At rest the brake and governor can at most cancel the drive toward the obstacle.
    at_rest = v == 0.0
    if _count(at_rest):  # moving robots have cap = inf: scale 1
        dis = brake + gov
        cap = np.where(at_rest, np.abs(u), np.inf)
        scale = np.where(dis > cap, cap / np.where(dis > 0.0, dis, 1.0), 1.0)
        brake = brake * scale
        gov = gov * scale
    forcing = u - s * (brake + gov)  # held over the step

    force = forcing - p.c_v * v  # F of Eq. (4), incl. −C_v v
    limit = _accel_limit(p, modes, v, w)  # Eq. (19)'s v̇max; a4: what the turn leaves
    mass = np.where(modes.tumble, np.maximum(p.mass0, np.abs(force) / limit), p.mass0)

    v_new = _integrate_v(p, v, s, u, forcing, mass, dt)

    torque = (u_r - u_l) * p.half_track + steer
    w_inf = torque / p.c_phi
    w_new = w_inf + (w - w_inf) * math.exp(-p.c_phi * dt / p.inertia)
    w_new = _turn_cap(p, modes, v_new, w_new)

    turn = p.half_track * w_new
    wheel_l = (v_new - turn) / p.wheel_radius
    wheel_r = (v_new + turn) / p.wheel_radius
    v_dot = v_new - v
    v_dot /= dt
    omega_dot = w_new - w
    omega_dot /= dt
    out = RefOutput(
        u_l=u_l,
        u_r=u_r,
        v=v_new,
        omega=w_new,
        v_dot=v_dot,
        omega_dot=omega_dot,
        mass=mass,
        steer=steer,
        brake=brake,
        governor=gov,
        d_l=d_lr[:, 0].copy(),
        d_r=d_lr[:, 1].copy(),
        wheel_l=wheel_l,
        wheel_r=wheel_r,
    )
    return RefState(v=v_new, omega=w_new), out


# a4: the share of v̇max a turn's centripetal acceleration may take; v̇ keeps the rest,
# sqrt(1 − 0.6²) = 0.8 of it at most, so that |(v̇, v ω)| <= v̇max.
LATERAL_SHARE = 0.6


def _accel_limit(p: RefParams, modes: Modes, v: FloatArray, w: FloatArray) -> FloatArray | float:
    """The |v̇| limit of the tumble avoidance: v̇max (Eq. 19); in a4 (beyond the paper) what
    the turn leaves of it, since the object feels (v̇, v ω), not v̇ alone."""
    if not _count(modes.governor):
        return p.accel_limit
    lat = np.minimum(np.abs(v * w), LATERAL_SHARE * p.accel_limit)
    turning = lat > 0.0
    long = np.sqrt(p.accel_limit**2 - lat * lat)
    out: FloatArray = np.where(modes.governor & turning, long, p.accel_limit)
    return out


def _turn_cap(p: RefParams, modes: Modes, v: FloatArray, w: FloatArray) -> FloatArray:
    """a4: ω limited so that the centripetal v ω is at most LATERAL_SHARE of v̇max."""
    if not _count(modes.governor):
        return w
    cap = LATERAL_SHARE * p.accel_limit / np.maximum(np.abs(v), 1e-9)
    out: FloatArray = np.where(modes.governor, np.clip(w, -cap, cap), w)
    return out


def _governor(
    p: RefParams, v: FloatArray, short_front: FloatArray, short_rear: FloatArray, fwd: BoolArray
) -> FloatArray:
    """a4's force (N, >= 0): softplus of the speed above what can still stop in time.

    Room ahead = the sensing edge along travel (farthest-reaching active sensor,
    (R + range_max)|cos θ| − R) less the largest amount by which an active reading falls
    short of range_max, projected on the travel direction (`_shortfall`). A reading
    appearing at range_max therefore changes nothing (no jump), and a wall straight across
    is measured exactly by the sensor nearest the travel direction.
    """
    edge_front, edge_rear = p.sensing_edge
    room = np.where(fwd, edge_front - short_front, edge_rear - short_rear)
    v_lim = governor_limit(p, room - p.governor_margin)
    width = p.governor_width
    over = (np.abs(v) - v_lim) / width
    out: FloatArray = p.governor_gain * width * np.logaddexp(0.0, over)
    return out


def _integrate_v(
    p: RefParams,
    v: FloatArray,
    s: FloatArray,
    u: FloatArray,
    forcing: FloatArray,
    mass: FloatArray,
    dt: float,
) -> FloatArray:
    """Exact response of M v̇ + C_v v = forcing over dt; the brake never reverses travel.

    If v would cross zero within the step, it stops at zero unless the sticks themselves
    push the other way; then it restarts from zero under the sticks alone for the rest of
    the step (the other side's sensors take over at the next step).
    """
    tau = mass / p.c_v
    v_inf = forcing / p.c_v
    v_new = v_inf + (v - v_inf) * np.exp(-dt / tau)
    crossed = (s * v > 0.0) & (s * v_new < 0.0)
    if not _count(crossed):
        return v_new
    # Time to zero: exp(-t0/tau) = v_inf / (v_inf - v), in (exp(-dt/tau), 1) when crossed.
    ratio = np.where(crossed, v_inf / np.where(crossed, v_inf - v, 1.0), 1.0)
    t0 = -tau * np.log(np.clip(ratio, 1e-300, 1.0))
    rest = np.maximum(dt - t0, 0.0)
    restart = (u / p.c_v) * -np.expm1(-rest / tau)
    reverses = s * u < 0.0
    return np.where(crossed, np.where(reverses, restart, 0.0), v_new)
