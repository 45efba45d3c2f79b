"""The robot's body: Eq. (1)-(2) with friction, motor limits, brake, encoders, wall contact."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from schemas.config import Config
from schemas.course import Pose
from services import fastnp as _umath
from services.fastnp import count_nonzero as _count
from services.simulator.walls import Walls

FloatArray = npt.NDArray[np.float64]
# np.clip's ufunc and np.count_nonzero's C function, without their Python wrappers (the
# same numbers; a wrapper costs more than the work on a few dozen robots).
_clip: np.ufunc = _umath.clip
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

CONTACT_ITERATIONS = 4  # push-outs per step: enough for a corner of two walls and a neighbour
CONTACT_TOL = 1e-9  # m: a circle this close to a wall touches it
_PUSHED = 1e-12  # m: overlap below this is rounding after a push-out, not a new contact


@dataclass(frozen=True)
class PlantParams:
    """Real dynamics of the robot with its object (SI units)."""

    mass: float  # kg, robot + object
    inertia: float  # kg m²
    friction_v: float  # N s/m
    friction_phi: float  # N m s/rad
    half_track: float  # L, m
    wheel_radius: float  # R_w, m
    body_radius: float  # R, m
    # m: radius of the circle round each wheel's tyre (centre at ±L), 0 = the body alone
    wheel_circle: float
    torque_limit: float  # N m per wheel, at the wheel
    brake_torque: float  # N m per wheel, the driver's watchdog brake
    counts_per_rad: float  # encoder counts per rad of wheel rotation

    @classmethod
    def from_config(cls, cfg: Config) -> PlantParams:
        return cls(
            mass=cfg.plant_mass,
            inertia=cfg.plant.inertia,
            friction_v=cfg.plant.friction_v,
            friction_phi=cfg.plant.friction_phi,
            half_track=cfg.robot.half_track,
            wheel_radius=cfg.robot.wheel_radius,
            body_radius=cfg.robot.body_radius,
            wheel_circle=cfg.robot.wheel_circle if cfg.robot.footprint == "body+wheels" else 0.0,
            torque_limit=cfg.plant.motor_torque_limit,
            brake_torque=cfg.plant.brake_torque,
            counts_per_rad=cfg.plant.counts_per_rad,
        )


@dataclass(frozen=True)
class PlantState:
    """State of B robots. Wheel angles in rad ([left, right]); accel = dv/dt over the last step
    including impacts, lat_accel = v·ω (m/s²); clearance in m (<= 0 exactly when in contact)."""

    x: FloatArray  # (B,) m
    y: FloatArray  # (B,) m
    phi: FloatArray  # (B,) rad
    v: FloatArray  # (B,) m/s
    omega: FloatArray  # (B,) rad/s
    wheel: FloatArray  # (B, 2) rad
    accel: FloatArray  # (B,) m/s²
    lat_accel: FloatArray  # (B,) m/s²
    contact: BoolArray  # (B,)
    clearance: FloatArray  # (B,) m

    @property
    def batch(self) -> int:
        return int(self.x.shape[0])

    @classmethod
    def at(
        cls,
        poses: npt.ArrayLike | Sequence[Pose],
        walls: Walls | None = None,
        radius: float = 0.0,
        params: PlantParams | None = None,
    ) -> PlantState:
        """Robots at rest at `poses` ((B, 3) x, y, phi or a list of Pose). Clearance is
        computed when `walls` are given, of the footprint of `params` (else of a circle of
        `radius`), or +inf until the first step.
        """
        if isinstance(poses, Sequence) and poses and isinstance(poses[0], Pose):
            arr = np.array([[p.x, p.y, p.phi] for p in poses if isinstance(p, Pose)])
        else:
            arr = np.asarray(poses, dtype=np.float64)
        arr = arr.astype(np.float64).reshape(-1, 3)
        b = arr.shape[0]
        zeros = np.zeros(b)
        if walls is None:
            clearance = np.full(b, np.inf)
        elif params is not None:
            clearance = footprint_clearance(params, walls, arr[:, 0], arr[:, 1], arr[:, 2])
        else:
            clearance = walls.clearance(arr[:, 0], arr[:, 1], radius)
        return cls(
            x=arr[:, 0].copy(),
            y=arr[:, 1].copy(),
            phi=arr[:, 2].copy(),
            v=zeros.copy(),
            omega=zeros.copy(),
            wheel=np.zeros((b, 2)),
            accel=zeros.copy(),
            lat_accel=zeros.copy(),
            contact=clearance <= CONTACT_TOL,
            clearance=clearance,
        )


def wheel_speeds(p: PlantParams, v: FloatArray, omega: FloatArray) -> FloatArray:
    """(B, 2) wheel speeds θ̇_l, θ̇_r (rad/s) of rolling without slip: R_w θ̇ = v ∓ L ω."""
    turn = p.half_track * omega
    out = np.empty((*np.shape(v), 2))
    np.subtract(v, turn, out=out[..., 0])
    np.add(v, turn, out=out[..., 1])
    out /= p.wheel_radius
    return out


def _first_order(x0: FloatArray, force: FloatArray, m: float, f: float, dt: float) -> FloatArray:
    """Exact step of m ẋ = force − f x with `force` held over dt."""
    if f > 0.0:
        x_ss = force / f
        out: FloatArray = x_ss + (x0 - x_ss) * math.exp(-f * dt / m)
        return out
    return x0 + force * (dt / m)


def plant_step(
    p: PlantParams,
    state: PlantState,
    torque: npt.ArrayLike,
    brake: npt.ArrayLike,
    walls: Walls,
    dt: float,
) -> PlantState:
    """One physics step of dt (s) for B robots.

    torque (B, 2): [left, right] N m at the wheel. A NaN or infinite torque is taken as zero
    (a driver that receives garbage does not drive); torques saturate at ±torque_limit.
    brake (B,): the motor driver's watchdog; it replaces the command by brake_torque against
    each wheel's rotation, and a braked wheel that stops (or would reverse) is held at rest.

    Eq. (1)-(2) with physical friction: M v̇ = (τ_l + τ_r)/R_w − f_v v, I ω̇ = L(τ_r − τ_l)/R_w
    − f_φ ω, solved exactly for torques held over the step; the pose integrates the step's
    mean speeds at the mid-step heading and the wheels roll without slip.

    Contact: a body circle that overlaps a wall after the move is pushed back to the surface
    along the outward normal n, and if it was moving into the wall its forward speed becomes
    v·(1 − (h·n)²) (h the heading): the tangential part of the motion survives, projected on
    the heading since the wheels cannot move sideways. ω is left unchanged: a circle turning
    about its centre never enters the wall, and wall friction is neglected. `accel` is
    (v_new − v_old)/dt, so an impact shows as a spike.
    """
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f"plant_step: dt must be positive and finite, got {dt}")
    b = state.batch
    tau = np.asarray(torque, dtype=np.float64).reshape(b, 2)
    if not np.isfinite(tau).all():
        tau = np.where(np.isfinite(tau), tau, 0.0)
    tau = _clip(tau, -p.torque_limit, p.torque_limit)
    braking = np.asarray(brake, dtype=np.bool_)
    if braking.shape != (b,):
        braking = np.broadcast_to(braking, (b,))
    any_brake = _count(braking) > 0
    if any_brake:
        w0 = wheel_speeds(p, state.v, state.omega)
        tau = np.where(braking[:, None], -p.brake_torque * np.sign(w0), tau)

    force = (tau[:, 0] + tau[:, 1]) / p.wheel_radius
    moment = p.half_track * (tau[:, 1] - tau[:, 0]) / p.wheel_radius
    v1 = _first_order(state.v, force, p.mass, p.friction_v, dt)
    om1 = _first_order(state.omega, moment, p.inertia, p.friction_phi, dt)

    if any_brake:
        w1 = wheel_speeds(p, v1, om1)
        held = braking[:, None] & (np.sign(w1) != np.sign(w0))
        w1 = np.where(held, 0.0, w1)
        v1 = np.where(braking, p.wheel_radius * (w1[:, 0] + w1[:, 1]) / 2.0, v1)
        om1 = np.where(braking, p.wheel_radius * (w1[:, 1] - w1[:, 0]) / (2.0 * p.half_track), om1)

    om_mean = 0.5 * (state.omega + om1)
    heading = state.phi + 0.5 * dt * om_mean
    step = 0.5 * (state.v + v1) * dt
    x = state.x + step * np.cos(heading)
    y = state.y + step * np.sin(heading)
    phi = state.phi + dt * om_mean

    x, y, v_c, touched, clearance = _resolve_contact(p, walls, x, y, phi, v1)

    wheel = state.wheel + dt * wheel_speeds(p, 0.5 * (state.v + v_c), om_mean)
    contact = touched | (clearance <= CONTACT_TOL)
    return PlantState(
        x=x,
        y=y,
        phi=phi,
        v=v_c,
        omega=om1,
        wheel=wheel,
        accel=(v_c - state.v) / dt,
        lat_accel=v_c * om1,
        contact=contact,
        clearance=np.where(contact, np.minimum(clearance, 0.0), clearance),
    )


def _wheel_centres(
    p: PlantParams, x: FloatArray, y: FloatArray, phi: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(x, y) of the left and the right wheel's centre, at ±L along the axle."""
    ox, oy = -p.half_track * np.sin(phi), p.half_track * np.cos(phi)
    return x + ox, y + oy, x - ox, y - oy


def footprint_clearance(
    p: PlantParams, walls: Walls, x: FloatArray, y: FloatArray, phi: FloatArray
) -> FloatArray:
    """(B,) distance from the robot's outline to the nearest wall: the body circle and, with
    the wheels in the footprint, the circle round each tyre (m, < 0 overlapping)."""
    if p.wheel_circle <= 0.0:
        return walls.clearance(x, y, p.body_radius)
    # One query for the three centres (distances from points, then each part's radius).
    b = x.shape[0]
    ox, oy = -p.half_track * np.sin(phi), p.half_track * np.cos(phi)
    px = np.concatenate([x, x + ox, x - ox])
    py = np.concatenate([y, y + oy, y - oy])
    d = walls.clearance(px, py, 0.0)
    out: FloatArray = np.minimum(
        d[:b] - p.body_radius, np.minimum(d[b : 2 * b], d[2 * b :]) - p.wheel_circle
    )
    return out


def _footprint_contact(
    p: PlantParams, walls: Walls, x: FloatArray, y: FloatArray, phi: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Per robot, the clearance of its deepest part (body or a wheel) and that part's
    outward normal (B, 2)."""
    c = walls.contact(x, y, p.body_radius)
    if p.wheel_circle <= 0.0:
        return c.clearance, c.normal
    lx, ly, rx, ry = _wheel_centres(p, x, y, phi)
    b = x.shape[0]
    w = walls.contact(np.concatenate([lx, rx]), np.concatenate([ly, ry]), p.wheel_circle)
    parts = np.stack([c.clearance, w.clearance[:b], w.clearance[b:]])  # (3, B)
    normals = np.stack([c.normal, w.normal[:b], w.normal[b:]])  # (3, B, 2)
    k = np.argmin(parts, axis=0)
    rows = np.arange(b)
    return parts[k, rows], normals[k, rows]


def _resolve_contact(
    p: PlantParams, walls: Walls, x: FloatArray, y: FloatArray, phi: FloatArray, v: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray, FloatArray]:
    """Push an overlapping outline out along the normal of its deepest part (the body or a
    wheel); remove the speed into the wall."""
    touched = np.zeros(x.shape[0], dtype=np.bool_)
    clear = footprint_clearance(p, walls, x, y, phi)
    # Common case, nothing overlapping: the clearance alone (same numbers as `contact`).
    if _count(clear < -_PUSHED) == 0:
        return x, y, v, touched, clear
    hx, hy = np.cos(phi), np.sin(phi)
    depth_c, normal = _footprint_contact(p, walls, x, y, phi)
    for _ in range(CONTACT_ITERATIONS):
        # Not < 0: a circle just pushed out reads ±1e-17, and must not lose speed again.
        hit = depth_c < -_PUSHED
        if not hit.any():
            break
        touched |= hit
        depth = np.where(hit, -depth_c, 0.0)
        x = x + depth * normal[:, 0]
        y = y + depth * normal[:, 1]
        hn = hx * normal[:, 0] + hy * normal[:, 1]
        v = np.where(hit & (v * hn < 0.0), v * (1.0 - hn * hn), v)
        depth_c, normal = _footprint_contact(p, walls, x, y, phi)
    return x, y, v, touched, depth_c


def encoder_counts(p: PlantParams, state: PlantState) -> IntArray:
    """(B, 2) encoder counts [left, right]: floor(wheel angle · counts_per_rad)."""
    return np.floor(state.wheel * p.counts_per_rad).astype(np.int64)
