"""The object on the top plate: tipping about the plate's rear or front edge, Coulomb sliding.

Tipping (sign convention: tilt θ > 0 = tipping backwards, about the rear edge, as a forward
acceleration does). In the plate's frame the block of mass m feels gravity −m g ẑ and the
inertial force −m a x̂. About the rear edge its centre of mass sits at r (cos(δ+θ), sin(δ+θ))
(δ at rest, measured from the plate, θ turning it backwards), so the moment that increases θ is
m r (a sin(δ+θ) − g cos(δ+θ)); a uniform block's inertia about an edge is (4/3) m r². Hence
θ̈ = 3/(4r) (a sin(δ+θ) − g cos(δ+θ)): it starts to tip when a > g cot δ (Eq. 18) and gravity
restores it. Tipping forwards about the front edge (a < −g cot δ) is the mirror image. In
general, with side s = sign(θ), θ̈ = s · 3/(4r) (s·a sin(δ+|θ|) − g cos(δ+|θ|)): an
acceleration towards the tilt side (|a| in the plain formula) tips it further, the opposite
one helps gravity bring it back. It lands flat (θ = θ̇ = 0, no bounce) when θ returns to 0
and has toppled (absorbing, θ held at ±(90° − δ)) once |θ| >= 90° − δ, where its centre of
mass passes over the edge.

Sliding: the object sticks while |a| <= μs g; beyond, it slides relative to the plate with
s̈ = −a − μk g·sign(ṡ) (at onset sign(ṡ) = −sign(a): s̈ = −(a − sign(a) μk g)) until ṡ returns
to 0 with |a| <= μs g. Tipping and sliding are treated independently (the paper's Eq. 16-18);
with the defaults (μs g = 5.9 > g cot δ = 2.63 m/s²) tipping binds first.

In the plane: the object stands at the plate's centre, above the axle's midpoint, so the
plate's horizontal acceleration there is a_h = (v̇, v ω) in the robot frame (forward, left;
v ω is the centripetal part, and a turn adds no tangential term at the centre). A base that
tips the same in every direction starts to tip when |a_h| > g cot δ, about the edge point
opposite a_h: the tilt axis e is fixed at onset (e = ±a_h/|a_h|, signed so that e points
forwards, or left when a_h is purely sideways), and while it tips the 1-D equation above
holds with a = a_h·e, the component along e (the component across e would roll the base on
its rim, which is left out). It lands flat, and e is free again, when θ returns to 0. `tilt`
keeps its sign along e. Sliding is the same vector equation: s̈ = −a_h − μk g ṡ/|ṡ| while
sliding, starting when |a_h| > μs g along −a_h. Without a sideways acceleration all of this
is the 1-D model, number for number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from schemas.config import Config, G
from services.fastnp import count_nonzero as _count

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class ObjectParams:
    """δ (rad), r = edge to centre of mass (m), friction coefficients, g (m/s²)."""

    delta: float
    r: float
    mu_static: float
    mu_kinetic: float
    g: float = G

    @classmethod
    def from_config(cls, cfg: Config) -> ObjectParams:
        o = cfg.object
        return cls(
            delta=o.delta, r=o.edge_to_com, mu_static=o.mu_static, mu_kinetic=o.mu_kinetic, g=G
        )

    @property
    def tip_accel(self) -> float:
        """g cot δ (m/s²): beyond this |a| the object starts to tip."""
        return self.g / math.tan(self.delta)

    @property
    def slip_accel(self) -> float:
        """μs g (m/s²): beyond this |a| the object starts to slide."""
        return self.mu_static * self.g

    @property
    def topple_tilt(self) -> float:
        """90° − δ (rad): the tilt at which the centre of mass is over the edge."""
        return math.pi / 2.0 - self.delta


@dataclass(frozen=True)
class ObjectState:
    """Per robot: tilt θ (rad, + = backwards) and rate (rad/s), slide (m, relative to the
    plate, + = forwards) and rate (m/s); toppled (absorbing), sliding now, slipped (ever)."""

    tilt: FloatArray
    tilt_rate: FloatArray
    slide: FloatArray
    slide_rate: FloatArray
    toppled: BoolArray
    sliding: BoolArray
    slipped: BoolArray
    # The tilt axis e (unit, robot frame; (1, 0) until a sideways acceleration tips it) and
    # the sideways slide (m, + = left) and its rate (m/s).
    axis_x: FloatArray | None = None
    axis_y: FloatArray | None = None
    slide_y: FloatArray | None = None
    slide_rate_y: FloatArray | None = None

    @classmethod
    def rest(cls, batch: int) -> ObjectState:
        """B objects standing flat and still."""
        z = np.zeros(batch)
        f = np.zeros(batch, dtype=np.bool_)
        return cls(z, z.copy(), z.copy(), z.copy(), f, f.copy(), f.copy())

    def planar(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """axis_x, axis_y, slide_y, slide_rate_y, their defaults filled in."""
        z = np.zeros(self.tilt.shape)
        return (
            np.ones(self.tilt.shape) if self.axis_x is None else self.axis_x,
            z if self.axis_y is None else self.axis_y,
            z if self.slide_y is None else self.slide_y,
            z if self.slide_rate_y is None else self.slide_rate_y,
        )


def tilt_accel(
    p: ObjectParams, tilt: FloatArray, accel: FloatArray, side: FloatArray
) -> FloatArray:
    """θ̈ (rad/s²) of an object tipping on `side` (+1 rear edge, −1 front edge)."""
    ang = p.delta + np.abs(tilt)
    out: FloatArray = side * (3.0 / (4.0 * p.r)) * (side * accel * np.sin(ang) - p.g * np.cos(ang))
    return out


def object_step(
    p: ObjectParams,
    state: ObjectState,
    accel: npt.ArrayLike,
    dt: float,
    lat_accel: npt.ArrayLike | None = None,
) -> ObjectState:
    """Advance B objects by dt (s) under the plate's forward acceleration `accel` (B,) and
    sideways acceleration `lat_accel` (B,, + = left; None = none) m/s².

    Semi-implicit Euler. A non-finite acceleration is taken as zero.
    """
    a = np.asarray(accel, dtype=np.float64).reshape(state.tilt.shape)
    if lat_accel is None:
        lat = None
    else:
        lat = np.asarray(lat_accel, dtype=np.float64).reshape(state.tilt.shape)
        if not _count(lat) and state.axis_y is None and state.slide_rate_y is None:
            lat = None  # nothing sideways, now or before: the 1-D model exactly
    if lat is None:
        if _quiet(p, state, a):
            return state
        return _step_1d(p, state, np.where(np.isfinite(a), a, 0.0), dt)
    a = np.where(np.isfinite(a), a, 0.0)
    lat = np.where(np.isfinite(lat), lat, 0.0)
    if _quiet(p, state, np.hypot(a, lat)) and not _count(state.planar()[3]):
        return state
    return _step_2d(p, state, a, lat, dt)


def _tip(
    p: ObjectParams, state: ObjectState, along: FloatArray, starts: BoolArray, dt: float
) -> tuple[FloatArray, FloatArray, BoolArray]:
    """One step of the tipping equation under the acceleration `along` the tilt axis, for
    objects tipping or starting to (`starts`): tilt, its rate, and which fell this step."""
    th, om = state.tilt, state.tilt_rate
    flat = (th == 0.0) & (om == 0.0)
    tipping = ~state.toppled & (~flat | starts)
    side = np.where(th != 0.0, np.sign(th), np.where(om != 0.0, np.sign(om), np.sign(along)))
    om1 = om + dt * tilt_accel(p, th, along, side)
    th1 = th + dt * om1
    landed = tipping & (side * th1 <= 0.0)
    falls = tipping & ~landed & (np.abs(th1) >= p.topple_tilt)
    th1 = np.where(landed, 0.0, np.where(falls, side * p.topple_tilt, th1))
    om1 = np.where(landed | falls, 0.0, om1)
    return np.where(tipping, th1, th), np.where(tipping, om1, om), falls


def _step_1d(p: ObjectParams, state: ObjectState, a: FloatArray, dt: float) -> ObjectState:
    toppled = state.toppled
    flat = (state.tilt == 0.0) & (state.tilt_rate == 0.0)
    tilt, tilt_rate, falls = _tip(p, state, a, flat & (np.abs(a) > p.tip_accel), dt)

    # Sliding.
    over = np.abs(a) > p.slip_accel
    sliding = state.sliding | over
    sd = state.slide_rate
    direction = np.where(sd != 0.0, np.sign(sd), -np.sign(a))
    sd1 = sd + dt * (-a - p.mu_kinetic * p.g * direction)
    sticks = sliding & ~over & (sd1 * direction <= 0.0)
    sd1 = np.where(sliding & ~sticks, sd1, 0.0)
    sliding = sliding & ~sticks
    return ObjectState(
        tilt=tilt,
        tilt_rate=tilt_rate,
        slide=state.slide + dt * sd1,
        slide_rate=sd1,
        toppled=toppled | falls,
        sliding=sliding,
        slipped=state.slipped | sliding | over,
    )


def _step_2d(
    p: ObjectParams, state: ObjectState, a: FloatArray, lat: FloatArray, dt: float
) -> ObjectState:
    """The planar model (see the module's doc)."""
    ex, ey, sy, sdy = state.planar()
    toppled = state.toppled
    mag = np.hypot(a, lat)

    # Tipping along the axis e, chosen at onset.
    flat = (state.tilt == 0.0) & (state.tilt_rate == 0.0)
    starts = flat & ~toppled & (mag > p.tip_accel)
    safe = np.where(mag > 0.0, mag, 1.0)
    ux, uy = a / safe, lat / safe
    flip = (ux < 0.0) | ((ux == 0.0) & (uy < 0.0))  # e points forwards (or left)
    ex = np.where(starts, np.where(flip, -ux, ux), ex)
    ey = np.where(starts, np.where(flip, -uy, uy), ey)
    tilt, tilt_rate, falls = _tip(p, state, a * ex + lat * ey, starts, dt)

    # Sliding, in the plane.
    over = mag > p.slip_accel
    sliding = state.sliding | over
    sx, sdx = state.slide, state.slide_rate
    speed = np.hypot(sdx, sdy)
    moving = speed > 0.0
    dx = np.where(moving, sdx / np.where(moving, speed, 1.0), -ux)
    dy = np.where(moving, sdy / np.where(moving, speed, 1.0), -uy)
    sdx1 = sdx + dt * (-a - p.mu_kinetic * p.g * dx)
    sdy1 = sdy + dt * (-lat - p.mu_kinetic * p.g * dy)
    sticks = sliding & ~over & (sdx1 * dx + sdy1 * dy <= 0.0)
    keep = sliding & ~sticks
    sdx1, sdy1 = np.where(keep, sdx1, 0.0), np.where(keep, sdy1, 0.0)
    return ObjectState(
        tilt=tilt,
        tilt_rate=tilt_rate,
        slide=sx + dt * sdx1,
        slide_rate=sdx1,
        toppled=toppled | falls,
        sliding=keep,
        slipped=state.slipped | keep | over,
        axis_x=ex,
        axis_y=ey,
        slide_y=sy + dt * sdy1,
        slide_rate_y=sdy1,
    )


def _quiet(p: ObjectParams, state: ObjectState, a: FloatArray) -> bool:
    """Whether a step would leave every object exactly as it is: none sliding, none tipping
    (each flat or toppled) and |a| (finite) below both the tip and the slip threshold.

    Then `object_step`'s formulas give back the same numbers: the tilt is kept where not
    tipping, the slide rate is already +0 where not sliding and slide + dt·0 is the slide.
    """
    if _count(state.sliding) or _count(state.slide_rate):
        return False
    if np.signbit(state.slide_rate).any():  # −0.0: the full step writes +0.0
        return False
    peak = float(np.abs(a).max()) if a.size else 0.0
    if not peak <= min(p.tip_accel, p.slip_accel):  # also False for NaN / inf: full step
        return False
    tipping = (state.tilt != 0.0) | (state.tilt_rate != 0.0)
    return bool(_count(tipping & ~state.toppled) == 0)
