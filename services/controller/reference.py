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
# m: a4 asks for the room to turn on the spot in front of what it closes on (the tyres sweep
# a circle of the outline's half width, 9 cm beyond the nose), phased in over this much of
# the approach from the sensing edge, so that a point first seen there changes nothing.
PIVOT_RAMP = 0.12
# a4's limit speed moves by at most this times v̇max per second: a reading that comes a scan
# closer than the last (16 ms of travel) would otherwise step the governor's force by
# ~14 N; the robot cannot slow faster than v̇max anyway, and at 2.5 v̇max a 3.5 cm/s step is
# taken in 5 ms (5 mm of travel).
LIMIT_RATE = 2.5
# rad/s²: a4 plans to stop turning at this angular deceleration before a tyre would sweep
# into a point it sees (the reference's own free decay, C_φ/I = 54 /s, is far quicker).
SWEEP_DECEL = 10.0
# rad/s²: the turning guard's bound brings ω down no faster than this. From full stick turn
# (0.91 rad/s) that is 23 ms and 10 mrad more of turn than an instant stop: 2 mm at a tyre,
# within SWEEP_MARGIN.
BOUND_FALL = 4.0 * SWEEP_DECEL
# m: a4 keeps its outline (body and tyres' circles) this far from what it would sweep into
# or drive onto. The memory samples a wall every 2 cm of motion, and a convex corner only
# where a ray happened to fall (1.5 cm from the corner, in a tyre's collision at 0.5 cm).
SWEEP_MARGIN = 0.015
# m: a4 stops before what it closes on with the room to turn on the spot and this much to
# spare. It must exceed SWEEP_MARGIN: a robot held by this room (a stop overshot by a few
# cm at speed, in a bend) must still be free to turn, or it is held both ways for good.
PIVOT_MARGIN = 0.025


# a4 held at rest both ways (its room ahead gone, the turn it is asked for blocked, the
# sticks pushing forward) for HOLD_TIME backs off BACKOFF m at BACKOFF_FORCE N on its own,
# then gives the sticks back: at speed it cannot always stop with the room to turn on the
# spot (the sensors reach 28 cm ahead), and a robot held both ways stays held for good.
HOLD_TIME = 0.3
BACKOFF = 0.04
BACKOFF_FORCE = 2.0
# A robot that comes to rest inside the room to turn on the spot of what it closes on head-on
# (from top speed the sensors see too late for all of it) backs off the shortfall and RESTORE
# more at once, sticks still forward, if the shortfall exceeds RESTORE: in a bend it
# overshot, the turn the corridor asks for is otherwise blocked by the wall it turns toward.
RESTORE = 0.005
# a4: a stick difference above this share of full stick is a turn the operator asks for.
TURN_ASKED = 0.25
# a4 held at rest for LOOK_AFTER by what lies across its path (a point within the nose's
# width of the line, no nearer point beside it by more than LOOK_SKEW), the sticks pushing
# straight ahead, looks for the way on: it turns on the spot up to LOOK_ANGLE one way, then
# as far the other, until the sensors see (almost) nothing ahead (LOOK_OPEN of their reach).
# Where the walls beside it are beyond the sensors, a dead end ahead looks the same whichever
# way the passage goes on, and Eq. (3) turns the robot whichever way the noise starts it.
LOOK_AFTER = 1.0
LOOK_SKEW = 0.02
LOOK_ANGLE = 2.0 * math.pi / 3.0
LOOK_OPEN = 0.9
LOOK_MOVED = 0.05  # m/s: a robot that gave up looks again once it has driven off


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
    half_width: float = 0.11  # m: how far the outline reaches sideways (tyres' circles)
    band: float = 0.21  # m: a4 counts what lies ahead within this of its line of travel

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
            half_width=cfg.robot.half_width,
            band=cfg.robot.side_reach + r.governor_side_margin,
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
    def sensor_xy(self) -> tuple[FloatArray, FloatArray]:
        """Unit ray direction (cos θ_i, sin θ_i) of each sensor in the robot frame, (4m,) each;
        a reading d sits at (R + d) times it (the rays start on the body, radially)."""
        return np.cos(self.layout.angles), np.sin(self.layout.angles)

    @property
    def wheel_circle_reach(self) -> tuple[float, float]:
        """(L, tyre circle radius + SWEEP_MARGIN) for a4's turning guard, m."""
        wc = max(self.half_width - self.half_track, 0.0)
        return self.half_track, wc + SWEEP_MARGIN

    @cached_property
    def range_memo(self) -> _RangeMemo:
        """The last IR scan's derived terms (see `_ranges`)."""
        return _RangeMemo()

    @property
    def top_speed(self) -> float:
        """Steady speed at full sticks, m/s: 2·stick_force/C_v."""
        return 2.0 * self.stick_force / self.c_v

    @property
    def stick_turn(self) -> float:
        """Steady turn rate at full opposite sticks, rad/s: 2·stick_force·L/C_φ."""
        return 2.0 * self.stick_force * self.half_track / self.c_phi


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
    # a4: the readings of each robot's last scan (B, 4m) and how far it has moved along
    # its axis since (B,) m, so that its room shrinks with the motion between scans.
    scan: FloatArray | None = None
    travelled: FloatArray | None = None
    v_limit: FloatArray | None = None  # a4: the governor's limit speed at the last step, m/s
    # (negative: for travel in reverse)
    held: FloatArray | None = None  # a4: how long it has been held both ways, s
    backoff: FloatArray | None = None  # a4: how far it is still to back off, m
    # a4's look round (LOOK_AFTER): 0 none, ±1 the first way (+ ccw), ±2 back the other
    # way, 3 gave up; the angle turned since it began (rad); how long it has waited to
    # look, or on a leg how long its turn has been blocked (s).
    look_way: FloatArray | None = None
    look_turned: FloatArray | None = None
    look_wait: FloatArray | None = None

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
    room_front: FloatArray | None  # (B,) for the governor, computed when first needed
    room_rear: FloatArray | None
    room_across: FloatArray | None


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
        room_front=None,
        room_rear=None,
        room_across=None,
    )
    memo.key, memo.value = key, out
    return out


def path_gaps(
    p: RefParams, x: FloatArray, y: FloatArray, known: BoolArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """a4's room ahead and behind (m, (B,) each; inf where nothing) from points (B, K) at
    (x, y) in the robot frame: how far the robot can travel straight before its outline
    comes within SWEEP_MARGIN of the nearest point it would meet, and before what it closes
    on head-on with the room to turn on the spot. Third, the room ahead that the points dead
    ahead alone leave (what lies across the path: the look round, LOOK_AFTER).

    The outline is the body's circle (R) and the tyres' circles (L to each side): a point
    beside the robot stops it where that circle would reach it, not where a flat nose at R
    would (that held it beside an inner corner it was only passing, both ways). A point
    ahead of the nose within `p.band` of the line of travel (the outline's half width and a
    margin, for steering errors) is one it closes on: there it keeps the room to turn on
    the spot, the point outside the circle the tyres sweep (half_width from the centre, 9 cm
    beyond the nose) and PIVOT_MARGIN, asked for gradually over PIVOT_RAMP from the sensing
    edge, so that a point first seen at range_max gives no less room than nothing did. A
    point within the nose's width (R) of the line counts as dead ahead (a wall across the
    path lies nearer between the rays that see it); one further off needs the circle's
    room for a point R nearer the line, less than all of it (a bend's end wall seen at an
    angle, asked for all of it, held a robot short of where it could turn). A wall beside
    the path, as in a passage the robot fits through, does not count.
    """
    side = np.abs(y)
    spin = p.half_width + PIVOT_MARGIN
    off = np.maximum(side - p.body_radius, 0.0)
    pivot = np.maximum(np.sqrt(np.maximum(spin * spin - off * off, 0.0)) - p.body_radius, 0.0)
    big_l, tyre = p.wheel_circle_reach
    body = p.body_radius + SWEEP_MARGIN
    # Where along travel (from the axle) the outline first meets each point, either way:
    # the farther-reaching of the tyre's and the body's circle at that side offset.
    off = np.maximum(tyre * tyre - (side - big_l) ** 2, body * body - side * side)
    meets = off > 0.0
    reach = np.sqrt(np.maximum(off, 0.0))
    out = []
    across = np.full(len(x), np.inf)
    for sign, edge in ((1.0, p.sensing_edge[0]), (-1.0, p.sensing_edge[1])):
        along = sign * x
        valid = known & (along >= 0.0)
        ahead = along - p.body_radius  # beyond the nose along travel
        closing = valid & (side <= p.band) & (ahead > 0.0)
        extra = pivot * _clip((edge - ahead) / PIVOT_RAMP, 0.0, 1.0)
        gap = np.where(closing, ahead - extra, np.inf)
        if sign > 0.0:
            across = np.where(side <= p.body_radius, gap, np.inf).min(axis=1, initial=np.inf)
        gap = np.minimum(gap, np.where(valid & meets, along - reach, np.inf))
        out.append(gap.min(axis=1, initial=np.inf))
    return out[0], out[1], across


def _band_room(p: RefParams, rg: _Ranges) -> tuple[FloatArray, FloatArray, FloatArray]:
    """`path_gaps` of this scan's readings, once per scan."""
    if rg.room_front is None or rg.room_rear is None or rg.room_across is None:
        cx, cy = p.sensor_xy
        reach = p.body_radius + np.where(rg.seen, rg.r, 0.0)  # (B, 4m), from the centre
        front, rear, across = path_gaps(p, reach * cx, reach * cy, rg.seen)
        # Filled in once per scan (the memo keeps this object while the scan lasts).
        object.__setattr__(rg, "room_front", front)
        object.__setattr__(rg, "room_rear", rear)
        object.__setattr__(rg, "room_across", across)
    assert rg.room_front is not None
    assert rg.room_rear is not None
    assert rg.room_across is not None
    return rg.room_front, rg.room_rear, rg.room_across


def reference_step(  # noqa: PLR0915 (one step of the model, in the paper's order)
    p: RefParams,
    modes: Modes,
    state: RefState,
    stick_l: FloatArray,
    stick_r: FloatArray,
    ranges: FloatArray,
    dt: float,
    turn_bounds: tuple[FloatArray, FloatArray] | None = None,
    remembered: tuple[FloatArray, FloatArray, FloatArray] | None = None,
) -> tuple[RefState, RefOutput]:
    """Advance the reference model by dt (s).

    stick_l, stick_r: (B,) deflections in [-1, 1]; ranges: (B, 4m) in the layout's order,
    NaN = nothing in range; turn_bounds: a4's (low, high) bounds on ω, rad/s (B,) each;
    remembered: a4's room ahead, behind and ahead of what lies across its path (m, (B,)
    each) from the points it remembers, as of the last scan (memory.py).
    """
    v = state.v
    if _count(modes.governor):
        # a4's hold leaves v a few 1e-21 m/s: that is at rest (its drive capped, its
        # direction the sticks'), not travel forward against a reverse the backing asks for.
        v = np.where(modes.governor & (np.abs(v) < 1e-9), 0.0, v)
    w = state.omega
    u_l = _clip(_finite_or_zero(np.asarray(stick_l, dtype=np.float64)), -1.0, 1.0)
    u_r = _clip(_finite_or_zero(np.asarray(stick_r, dtype=np.float64)), -1.0, 1.0)
    u_l *= p.stick_force
    u_r *= p.stick_force
    sticks = (u_l, u_r)  # as the operator holds them
    u_l, u_r, looking = _looking(p, modes, state.look_way, u_l, u_r)
    u_l, u_r, backing = _backing(modes, state.backoff, u_l, u_r)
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
    if backing is not None:  # straight back: Eq. (3) in reverse would undo the turn it made
        steer = np.where(backing, 0.0, steer)
    eq3 = steer
    if looking is not None:  # the look round turns one way, then the other, on its own
        steer = np.where(looking, 0.0, steer)
    # Eq. (4) brake, a magnitude opposing travel; a4 has its governor in its place.
    brake = np.where(avoid & ~modes.governor, p.beta * (inv_l + inv_r), 0.0)
    scan, moved, v_limit = state.scan, state.travelled, state.v_limit
    if _count(modes.governor):
        force_gov, scan, moved, v_limit, rooms = _a4_governor(
            p, state, rg, ranges, remembered, v, fwd, dt
        )
        gov = np.where(modes.governor & (s != 0.0), force_gov, 0.0)
    else:
        gov = np.zeros_like(v)
        rooms = None

    brake, gov = _at_rest(v, u, brake, gov)
    forcing = u - s * (brake + gov)  # held over the step

    force = forcing - p.c_v * v  # F of Eq. (4), incl. −C_v v
    limit = _accel_limit(p, modes, v, w)  # Eq. (19)'s v̇max; a4: what the turn leaves
    mass = np.where(modes.tumble, np.maximum(p.mass0, np.abs(force) / limit), p.mass0)

    v_new = _integrate_v(p, v, s, u, forcing, mass, dt)

    w_inf = ((u_r - u_l) * p.half_track + steer) / p.c_phi
    if _count(modes.governor):
        w_inf = np.where(modes.governor, _a4_turn(p, u_l, u_r, steer), w_inf)
    w_new = w_inf + (w - w_inf) * math.exp(-p.c_phi * dt / p.inertia)
    w_new = _turn_cap(p, modes, v_new, w_new)
    if turn_bounds is not None:  # a4's turning guard (memory.py)
        # Tightened no faster than BOUND_FALL: a point new in the ring dropped the bound by
        # 0.27 rad/s in a step, and the wheel servos' transient took the object to 1.08-1.11
        # g cot δ with v̇ already at its limit.
        fall = BOUND_FALL * dt
        lo = np.minimum(turn_bounds[0], w + fall)
        hi = np.maximum(turn_bounds[1], w - fall)
        w_new = np.where(modes.governor, _clip(w_new, lo, hi), w_new)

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
    if moved is not None:
        moved = moved + 0.5 * (v + v_new) * dt
    held: FloatArray | None = state.held
    backoff: FloatArray | None = state.backoff
    look = (state.look_way, state.look_turned, state.look_wait)
    if _count(modes.governor) and rooms is not None:
        # At rest to within a µm/s: the governor's hold leaves v a few 1e-21 m/s, not 0.
        rest = (np.abs(v) < 1e-6) & (np.abs(v_new) < 1e-6)
        room = rooms[0]
        held, backoff = _held(
            modes, rest, v, v_new, w_inf, w_new, (u_l, u_r), state, backing, room, dt
        )
        motion = (rest, v_new, w_new, eq3)
        look = _look(p, modes, state, motion, sticks, looking, backing, rooms, dt)
    return (
        RefState(
            v=v_new,
            omega=w_new,
            scan=scan,
            travelled=moved,
            v_limit=v_limit,
            held=held,
            backoff=backoff,
            look_way=look[0],
            look_turned=look[1],
            look_wait=look[2],
        ),
        out,
    )


def _a4_turn(p: RefParams, u_l: FloatArray, u_r: FloatArray, steer: FloatArray) -> FloatArray:
    """a4's steady turn rate ω∞ (rad/s) from the sticks (N) and Eq. (3)'s steering (N m).

    Eq. (3) may slow a turn the sticks clearly ask for (TURN_ASKED), not reverse it: at a
    wall it outweighs full opposite sticks and spun the robot round the wrong way. And it
    turns the robot no faster than full opposite sticks could (0.91 rad/s): unbounded, it
    spun the robot at 3-5 rad/s beside the wall it had come close to, and a tyre into an
    inner corner of a 0.5 m corridor.
    """
    asked = (u_r - u_l) * p.half_track
    torque = asked + steer
    way = np.sign(asked)
    torque = np.where(_turn_asked(p, u_l, u_r), way * np.maximum(way * torque, 0.0), torque)
    out: FloatArray = _clip(torque / p.c_phi, -p.stick_turn, p.stick_turn)
    return out


def _turn_asked(p: RefParams, u_l: FloatArray, u_r: FloatArray) -> BoolArray:
    """Sticks (N) that clearly ask for a turn: apart by more than TURN_ASKED of full stick."""
    out: BoolArray = np.abs(u_r - u_l) > TURN_ASKED * p.stick_force
    return out


def _straight(p: RefParams, u_l: FloatArray, u_r: FloatArray) -> BoolArray:
    """Sticks (N) pushing ahead with no turn asked."""
    out: BoolArray = (u_l + u_r > 0.0) & ~_turn_asked(p, u_l, u_r)
    return out


def _looking(
    p: RefParams, modes: Modes, way: FloatArray | None, u_l: FloatArray, u_r: FloatArray
) -> tuple[FloatArray, FloatArray, BoolArray | None]:
    """The drive (N each side) of robots on a4's look round: full opposite sticks the way it
    turns, while the sticks still push straight ahead; and which robots those are."""
    if way is None:
        return u_l, u_r, None
    leg = (way != 0.0) & (np.abs(way) < 3.0)
    if not _count(leg):
        return u_l, u_r, None
    looking = modes.governor & leg & _straight(p, u_l, u_r)
    turn = np.sign(way) * p.stick_force
    return np.where(looking, -turn, u_l), np.where(looking, turn, u_r), looking


def _look(
    p: RefParams,
    modes: Modes,
    state: RefState,
    motion: tuple[BoolArray, FloatArray, FloatArray, FloatArray],
    sticks: tuple[FloatArray, FloatArray],
    looking: BoolArray | None,
    backing: BoolArray | None,
    rooms: tuple[FloatArray, FloatArray],
    dt: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """a4's look round (LOOK_AFTER) after this step: its way, angle turned and wait.

    motion: at rest over the step, v and ω after it, Eq. (3)'s steering (the way it turns
    first); sticks: as the operator holds them (N); rooms: the room ahead, all of it and
    what lies across the path alone (m). The wait starts when the robot is held at rest by
    what lies across its path and goes on while it stays at rest with the sticks straight
    (Eq. (3) may turn it meanwhile, so that the wall is no longer square)."""
    rest, v_new, w_new, steer = motion
    room, across = rooms
    zero = np.zeros_like(v_new)
    way = zero if state.look_way is None else state.look_way
    turned = zero if state.look_turned is None else state.look_turned
    wait = zero if state.look_wait is None else state.look_wait
    straight = modes.governor & _straight(p, *sticks)
    free = straight & rest
    if backing is not None:
        free &= ~backing
    if state.backoff is not None:
        free &= state.backoff <= 0.0
    # Waiting: from a hold by what lies across the path, for as long as it stays so.
    idle = way == 0.0
    square = across <= room + LOOK_SKEW
    if not _count(free & square) and not _count(wait) and not _count(~idle):
        return way, turned, wait  # (nearly always) nobody waits, looks or begins to
    wait = np.where(idle, np.where(free & ((wait > 0.0) | square), wait + dt, 0.0), wait)
    begin = idle & (wait >= LOOK_AFTER)
    first = np.sign(np.where(w_new != 0.0, w_new, steer))
    way = np.where(begin, np.where(first != 0.0, first, 1.0), way)
    turned = np.where(begin, 0.0, turned)
    wait = np.where(begin, 0.0, wait)
    # On a leg: count the turn; done where it sees the way open; the next leg (or give up)
    # at LOOK_ANGLE, or when the turning guard has blocked the turn for HOLD_TIME.
    on = np.zeros_like(idle) if looking is None else looking
    turned = np.where(on, turned + w_new * dt, turned)
    stuck = on & (np.abs(w_new) < 0.05 * p.stick_turn)
    wait = np.where(on, np.where(stuck, wait + dt, 0.0), wait)
    found = on & (room >= LOOK_OPEN * p.sensing_edge[0])
    sign = np.sign(way)
    end = on & ~found & ((sign * turned >= LOOK_ANGLE) | (wait >= HOLD_TIME))
    way = np.where(end, np.where(np.abs(way) == 1.0, -2.0 * sign, 3.0), way)
    # Released: the sticks no longer straight ahead, or found; one that gave up looks again
    # once it has driven off.
    gone = ~straight | found | ((way == 3.0) & (np.abs(v_new) > LOOK_MOVED))
    way = np.where(gone, 0.0, way)
    turned = np.where(gone, 0.0, turned)
    wait = np.where(gone | end, 0.0, wait)
    return way, turned, wait


def _backing(
    modes: Modes, backoff: FloatArray | None, u_l: FloatArray, u_r: FloatArray
) -> tuple[FloatArray, FloatArray, BoolArray | None]:
    """The drive (N each side) of robots that a4 backs off (HOLD_TIME): while the sticks
    still push forward, BACKOFF_FORCE back instead; and which robots those are."""
    if backoff is None or not _count(backoff):
        return u_l, u_r, None
    backing = modes.governor & (backoff > 0.0) & (u_l + u_r > 0.0)
    u_l = np.where(backing, -0.5 * BACKOFF_FORCE, u_l)
    u_r = np.where(backing, -0.5 * BACKOFF_FORCE, u_r)
    return u_l, u_r, backing


def _held(
    modes: Modes,
    rest: BoolArray,
    v: FloatArray,
    v_new: FloatArray,
    w_inf: FloatArray,
    w_new: FloatArray,
    sticks: tuple[FloatArray, FloatArray],
    state: RefState,
    backing: BoolArray | None,
    room: FloatArray | None,
    dt: float,
) -> tuple[FloatArray, FloatArray]:
    """a4's time held both ways (s) and distance still to back off (m) after this step.

    Held both ways: at rest with the sticks pushing forward, and the turn it is asked for
    (w_inf: sticks and steering) blocked by the turning guard. A robot at a wall that is
    not asked to turn is only held, and stays so."""
    u_l, u_r = sticks
    u = u_l + u_r
    back = np.zeros_like(rest) if backing is None else backing
    blocked = (np.abs(w_new) < 1e-3) & (np.abs(w_inf) > 0.05)
    forward = modes.governor & rest & blocked & (u > 0.0)
    held = np.where(forward | (back & rest), (0.0 if state.held is None else state.held) + dt, 0.0)
    backoff = np.zeros_like(v) if state.backoff is None else state.backoff
    backoff = np.where(back, np.maximum(backoff - np.abs(v_new) * dt, 0.0), backoff)
    # Held that long: back off; held backing off as well (something behind): give the
    # sticks back.
    due = held >= HOLD_TIME
    backoff = np.where(due, np.where(back, 0.0, BACKOFF), backoff)
    held = np.where(due, 0.0, held)
    if room is not None:
        # Come to rest from travel forward short of the room to turn on the spot (RESTORE):
        # back off what it lacks. Only then: turning on the spot, the room it keeps for
        # turning shrinks and grows as the wall's bearing does.
        stopped = (v > 0.0) & (np.abs(v_new) < 1e-6)
        straight = u > 0.5 * (np.abs(u_l) + np.abs(u_r))  # pushed ahead, not turned round
        short = modes.governor & stopped & straight & ~back & (room < -RESTORE)
        short &= backoff <= 0.0
        backoff = np.where(short, RESTORE - room, backoff)
    return held, backoff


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


def _at_rest(
    v: FloatArray, u: FloatArray, brake: FloatArray, gov: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """At rest the brake and governor can at most cancel the drive toward the obstacle."""
    at_rest = v == 0.0
    if not _count(at_rest):  # moving robots have cap = inf: scale 1
        return brake, gov
    dis = brake + gov
    cap = np.where(at_rest, np.abs(u), np.inf)
    scale = np.where(dis > cap, cap / np.where(dis > 0.0, dis, 1.0), 1.0)
    return brake * scale, gov * scale


def scan_changed(before: FloatArray, now: FloatArray) -> BoolArray:
    """Rows (B,) of two scans (B, 4m) that differ (NaN, nothing seen, equals NaN)."""
    same = (before == now) | (np.isnan(before) & np.isnan(now))
    changed: BoolArray = ~same.all(axis=1)
    return changed


def _a4_governor(
    p: RefParams,
    state: RefState,
    rg: _Ranges,
    ranges: FloatArray,
    remembered: tuple[FloatArray, FloatArray, FloatArray] | None,
    v: FloatArray,
    fwd: BoolArray,
    dt: float,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, tuple[FloatArray, FloatArray]]:
    """a4's governor force (N) and the state it carries: this scan, the distance moved
    since it (m) and the limit speed (m/s); and the room ahead (m, `path_gaps`), all and
    what lies across the path alone."""
    front, rear, across = _band_room(p, rg)
    # Dead reckoning between scans: the room shrinks by what the robot has moved (what it
    # remembers is looked at again every few mm of motion: memory.py).
    r = np.asarray(ranges, dtype=np.float64)
    scan, moved = state.scan, state.travelled
    fresh = (
        np.ones(len(v), dtype=np.bool_)
        if scan is None or moved is None or scan.shape != r.shape
        else scan_changed(scan, r)
    )
    moved = np.where(fresh, 0.0, moved if moved is not None else 0.0)
    edge_front, edge_rear = p.sensing_edge
    front = np.minimum(front - moved, edge_front)
    rear = np.minimum(rear + moved, edge_rear)
    across = across - moved
    if remembered is not None:
        front, rear = np.minimum(front, remembered[0]), np.minimum(rear, remembered[1])
        across = np.minimum(across, remembered[2])
    force, v_limit = _governor(p, v, front, rear, fwd, state.v_limit, dt)
    return force, r, moved, v_limit, (front, across)


def _governor(
    p: RefParams,
    v: FloatArray,
    room_front: FloatArray,
    room_rear: FloatArray,
    fwd: BoolArray,
    last: FloatArray | None,
    dt: float,
) -> tuple[FloatArray, FloatArray]:
    """a4's force (N, >= 0) and limit speed (m/s): softplus of the speed above what can still
    stop, at the planned deceleration, within the room along travel less the margin
    (`_band_room`); the limit moves at most LIMIT_RATE v̇max per second."""
    room = np.where(fwd, room_front, room_rear)
    v_lim = governor_limit(p, room - p.governor_margin)
    if last is not None:
        # The limit carries its direction in its sign: it moves gradually while the robot
        # goes one way, and is the new way's own when it turns back (a robot backing off
        # must not drive forward again on the room it had behind it).
        step = LIMIT_RATE * p.accel_limit * dt
        same = np.signbit(last) != fwd
        before = np.abs(last)
        v_lim = np.where(same, _clip(v_lim, before - step, before + step), v_lim)
    width = p.governor_width
    # At the limit speed the force already matches full sticks, so that no drive creeps
    # on where the limit is 0 (a softplus alone would leave a few cm/s).
    hold = math.log(math.expm1(2.0 * p.stick_force / (p.governor_gain * width)))
    over = (np.abs(v) - v_lim) / width + hold
    out: FloatArray = p.governor_gain * width * np.logaddexp(0.0, over)
    return out, np.copysign(v_lim, np.where(fwd, 1.0, -1.0))


def sweep_bounds(
    p: RefParams, rho: FloatArray, theta: FloatArray, known: BoolArray
) -> tuple[FloatArray, FloatArray]:
    """a4's bounds on ω (rad/s, (B,) each) from points at range `rho` (m) and bearing
    `theta` (rad, robot frame), (B, K) each, where `known`.

    Turning, each tyre's circle (centre L from the centre, radius wc + SWEEP_MARGIN) sweeps
    a ring; a point in that ring leaves an angle each way before a tyre reaches it, and ω is
    held to what can still stop within that angle at SWEEP_DECEL after the IR period's
    delay. A point a tyre already covers leaves no room for the turn that carries the tyre
    onto it, and the other turn's room as usual. Nothing in the ring: no bound (±inf).
    """
    big_l, r = p.wheel_circle_reach
    with np.errstate(divide="ignore", invalid="ignore"):
        c = (big_l * big_l + rho * rho - r * r) / (2.0 * big_l * rho)
    close = known & (c < 1.0)
    delta = np.arccos(np.clip(np.where(close, c, 1.0), -1.0, 1.0))
    two_pi, half = 2.0 * math.pi, 0.5 * math.pi
    # Angle to turn before the left (+90°) or right (−90°) tyre comes within delta of θ.
    ccw = np.minimum(np.mod(theta - delta - half, two_pi), np.mod(theta - delta + half, two_pi))
    cw = np.minimum(np.mod(half - theta - delta, two_pi), np.mod(-half - theta - delta, two_pi))
    # A point a tyre already covers stops the turn that would carry the tyre further onto
    # it, not the one that carries it away: turning ccw lowers a point's bearing, so a
    # point behind the left tyre (bearing past +90°) blocks ccw, one ahead of it cw.
    d_l = np.mod(theta - half + math.pi, two_pi) - math.pi
    d_r = np.mod(theta + half + math.pi, two_pi) - math.pi
    on_l, on_r = np.abs(d_l) <= delta, np.abs(d_r) <= delta
    stop_ccw = (on_l & (d_l >= 0.0)) | (on_r & (d_r >= 0.0))
    stop_cw = (on_l & (d_l <= 0.0)) | (on_r & (d_r <= 0.0))
    ccw = np.where(close, np.where(stop_ccw, 0.0, ccw), np.inf).min(axis=1, initial=np.inf)
    cw = np.where(close, np.where(stop_cw, 0.0, cw), np.inf).min(axis=1, initial=np.inf)
    a = SWEEP_DECEL
    at = a * p.governor_lag

    def cap(room: FloatArray) -> FloatArray:
        finite = np.isfinite(room)
        out = np.sqrt(at * at + 2.0 * a * np.where(finite, room, 0.0)) - at
        res: FloatArray = np.where(finite, out, np.inf)
        return res

    return -cap(cw), cap(ccw)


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
