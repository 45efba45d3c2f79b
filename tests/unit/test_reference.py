"""Reference model against Eq. (3)-(5), (20), DESIGN §4's interpretations and a4's governor."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from schemas.config import Config
from schemas.errors import ConfigError
from services.controller.reference import (
    PIVOT_MARGIN,
    RESTORE,
    SWEEP_MARGIN,
    FloatArray,
    Modes,
    RefOutput,
    RefParams,
    RefState,
    condition_modes,
    governor_limit,
    path_gaps,
    reference_step,
    sweep_bounds,
)

CFG = Config()
P = RefParams.from_config(CFG)
DT = CFG.timing.control_period
NS = P.layout.count  # 8 sensors
A2 = condition_modes(["a2"])


def nothing(b: int = 1) -> FloatArray:
    return np.full((b, NS), np.nan)


def one(x: float) -> FloatArray:
    return np.array([x])


def step(
    modes: Modes, v: float, sl: float, sr: float, ranges: FloatArray, omega: float = 0.0
) -> tuple[RefState, RefOutput]:
    return reference_step(P, modes, RefState(one(v), one(omega)), one(sl), one(sr), ranges, DT)


# --- Eq. (3)-(5) without avoidance ------------------------------------------------------------


def test_a1_constant_sticks_match_closed_form() -> None:
    sl, sr = 0.3, 0.9
    u_l, u_r = sl * P.stick_force, sr * P.stick_force
    modes = condition_modes(["a1"])
    s = RefState.zeros(1)
    ranges = np.full((1, NS), 0.05)  # a1 ignores the sensors
    for k in range(1, 2001):
        s, out = reference_step(P, modes, s, one(sl), one(sr), ranges, DT)
        t = k * DT
        if k % 250 == 0:
            v = (u_r + u_l) / P.c_v * (1 - math.exp(-P.c_v * t / P.mass0))
            w = (u_r - u_l) * P.half_track / P.c_phi * (1 - math.exp(-P.c_phi * t / P.inertia))
            np.testing.assert_allclose(s.v, v, rtol=1e-9)
            np.testing.assert_allclose(s.omega, w, rtol=1e-9)
    assert out.mass[0] == P.mass0
    assert out.brake[0] == 0.0
    assert out.steer[0] == 0.0


def test_eq5_wheel_references() -> None:
    s, out = step(A2, 0.4, 0.2, 0.7, nothing(), omega=0.3)
    np.testing.assert_allclose(out.wheel_l, (s.v - P.half_track * s.omega) / P.wheel_radius)
    np.testing.assert_allclose(out.wheel_r, (s.v + P.half_track * s.omega) / P.wheel_radius)


def test_mean_accelerations_are_consistent_with_the_state() -> None:
    s, out = step(A2, 0.4, 0.2, 0.7, nothing(), omega=0.3)
    np.testing.assert_allclose(s.v, 0.4 + out.v_dot * DT, rtol=1e-12)
    np.testing.assert_allclose(s.omega, 0.3 + out.omega_dot * DT, rtol=1e-12)


# --- Eq. (3)-(4) single sensors ---------------------------------------------------------------


@pytest.mark.parametrize("index", range(4))  # the four front sensors
@pytest.mark.parametrize("d", [0.05, 0.12, 0.29])
def test_single_front_sensor_magnitudes(index: int, d: float) -> None:
    ranges = nothing()
    ranges[0, index] = d
    _, out = step(A2, 0.5, 0.5, 0.5, ranges)
    mag = d ** (-1.0 / P.n)
    left = index < P.layout.m
    assert out.brake[0] == pytest.approx(P.beta * mag, rel=1e-12)
    # Eq. (3): +α/d_r − α/d_l, so an obstacle on the left turns the robot right (CW).
    assert out.steer[0] == pytest.approx((-1.0 if left else 1.0) * P.alpha * mag, rel=1e-12)
    assert (out.d_l[0] if left else out.d_r[0]) == d
    assert math.isnan(out.d_r[0] if left else out.d_l[0])


def test_nan_contributes_nothing() -> None:
    _, none = step(A2, 0.5, 0.5, 0.5, nothing())
    assert none.brake[0] == 0.0
    assert none.steer[0] == 0.0
    ranges = nothing()
    ranges[0, 1] = 0.1
    _, single = step(A2, 0.5, 0.5, 0.5, ranges)
    assert single.brake[0] == pytest.approx(P.beta * 0.1 ** (-1 / P.n))


@pytest.mark.parametrize("raw", [0.0, 0.01, -1.0])
def test_clamp_at_range_min(raw: float) -> None:
    ranges = nothing()
    ranges[0, 0] = raw
    _, out = step(A2, 0.5, 0.5, 0.5, ranges)
    assert np.isfinite(out.brake[0])
    assert out.brake[0] == pytest.approx(P.beta * P.range_min ** (-1 / P.n))
    assert out.d_l[0] == P.range_min


def test_reverse_uses_rear_sensors_and_turns_away() -> None:
    lay = P.layout
    front = nothing()
    front[0, : 2 * lay.m] = 0.1
    _, out = step(A2, -0.5, -0.5, -0.5, front)
    assert out.brake[0] == 0.0
    assert out.steer[0] == 0.0
    rear_left = nothing()
    rear_left[0, lay.rear_left.start] = 0.1
    _, out = step(A2, -0.5, -0.5, -0.5, rear_left)
    mag = 0.1 ** (-1 / P.n)
    assert out.brake[0] == pytest.approx(P.beta * mag)
    # Reversing with an obstacle behind on the left: CCW swings the rear to the right.
    assert out.steer[0] == pytest.approx(P.alpha * mag)
    assert out.d_l[0] == 0.1
    # The brake opposes travel: it slows the reversing robot (v_dot > 0 beyond the drive).
    _, free = step(A2, -0.5, -0.5, -0.5, nothing())
    assert out.v_dot[0] > free.v_dot[0]


def test_at_rest_side_follows_sticks_and_no_drive_means_nothing() -> None:
    lay = P.layout
    ranges = nothing()
    ranges[0, lay.rear_right.start] = 0.1
    _, fwd = step(A2, 0.0, 0.5, 0.5, ranges)
    assert fwd.brake[0] == 0.0  # driving forward: rear sensors inactive
    _, rev = step(A2, 0.0, -0.5, -0.5, ranges)
    assert rev.brake[0] > 0.0
    ranges[0, :] = 0.05
    _, still = step(A2, 0.0, 0.5, -0.5, ranges)  # turning on the spot: u_r + u_l = 0
    assert (still.brake[0], still.steer[0]) == (0.0, 0.0)


# --- the brake brakes -------------------------------------------------------------------------


def test_brake_at_rest_only_cancels_the_drive() -> None:
    walls = np.full((1, NS), 0.05)
    s, out = step(A2, 0.0, 1.0, 1.0, walls)
    assert s.v[0] == 0.0
    assert out.brake[0] == pytest.approx(2 * P.stick_force)


def test_brake_does_not_reverse_within_a_step() -> None:
    walls = np.full((1, NS), 0.04)
    for dt in (DT, 0.05):
        s, _ = reference_step(P, A2, RefState(one(0.01), one(0.0)), one(0.0), one(0.0), walls, dt)
        assert s.v[0] == 0.0
        s, _ = reference_step(P, A2, RefState(one(-0.01), one(0.0)), one(0.0), one(0.0), walls, dt)
        assert s.v[0] == 0.0


def test_operator_may_reverse_through_zero() -> None:
    walls = np.full((1, NS), 0.04)
    s, _ = reference_step(P, A2, RefState(one(0.001), one(0.0)), one(-1.0), one(-1.0), walls, 0.01)
    assert s.v[0] < 0.0
    # After zero only the sticks act for the rest of the step: |v| below u/C_v·(1−e^(−dt/τ)).
    assert -s.v[0] < 2 * P.stick_force / P.c_v * -math.expm1(-0.01 * P.c_v / P.mass0)


# --- Eq. (20) tumble limit --------------------------------------------------------------------


def test_tumble_mass_is_eq20_with_magnitude() -> None:
    a3 = condition_modes(["a3"])
    _, out = step(a3, 0.0, 1.0, 1.0, nothing())
    assert out.mass[0] == pytest.approx(2 * P.stick_force / P.accel_limit)
    assert abs(out.v_dot[0]) <= P.accel_limit
    _, slow = step(a3, 0.0, 0.2, 0.2, nothing())
    assert slow.mass[0] == P.mass0


ranges_st = hnp.arrays(
    np.float64,
    (NS,),
    elements=st.one_of(st.just(math.nan), st.floats(-0.1, 0.5, allow_nan=False)),
)


@settings(max_examples=300, deadline=None)
@given(
    sl=st.floats(-1, 1),
    sr=st.floats(-1, 1),
    v=st.floats(-2, 2),
    w=st.floats(-5, 5),
    ranges=ranges_st,
    cond=st.sampled_from(["a3", "a4"]),
    dt=st.sampled_from([DT, 0.005, 0.02]),
)
def test_tumble_limit_holds_for_any_input(
    sl: float, sr: float, v: float, w: float, ranges: FloatArray, cond: str, dt: float
) -> None:
    s, out = reference_step(
        P, condition_modes([cond]), RefState(one(v), one(w)), one(sl), one(sr), ranges[None], dt
    )
    assert abs(out.v_dot[0]) <= P.accel_limit * (1 + 1e-9)
    assert np.isfinite(s.v).all()
    assert np.isfinite(s.omega).all()
    assert out.brake[0] >= 0.0
    assert out.governor[0] >= 0.0


# --- a4 governor ------------------------------------------------------------------------------


def test_governor_limit_stops_within_the_room() -> None:
    room = np.array([0.0, 0.05, 0.2, 1.0])
    v = governor_limit(P, room)
    a, lag = P.governor_decel, P.governor_lag
    np.testing.assert_allclose(v * lag + v**2 / (2 * a), room, atol=1e-12)
    assert governor_limit(P, np.array([-0.1]))[0] == 0.0


def test_governor_is_continuous_when_a_reading_appears() -> None:
    a4 = condition_modes(["a4"])
    edge = nothing()
    edge[0, 0] = P.range_max
    _, seen = step(a4, 1.0, 1.0, 1.0, edge)
    _, unseen = step(a4, 1.0, 1.0, 1.0, nothing())
    assert seen.governor[0] == pytest.approx(unseen.governor[0], rel=1e-12)
    assert unseen.governor[0] > 0.0  # 1 m/s is near the limit of what the sensing range stops


def test_governor_is_negligible_well_below_the_limit() -> None:
    _, out = step(condition_modes(["a4"]), 0.3, 0.5, 0.5, nothing())
    assert out.governor[0] < 1e-6


# --- batch -------------------------------------------------------------------------------------


def test_batch_equals_single_calls() -> None:
    rng = np.random.default_rng(7)
    b = 6
    conds = ["a1", "a2", "a3", "a4", "a2", "a4"]
    modes = condition_modes(conds)
    state = RefState(rng.uniform(-1.5, 1.5, b), rng.uniform(-2, 2, b))
    singles = [RefState(state.v[i : i + 1], state.omega[i : i + 1]) for i in range(b)]
    for _ in range(20):
        sl, sr = rng.uniform(-1, 1, b), rng.uniform(-1, 1, b)
        ranges = rng.uniform(0.02, 0.32, (b, NS))
        ranges[rng.random((b, NS)) < 0.4] = np.nan
        state, out = reference_step(P, modes, state, sl, sr, ranges, DT)
        for i in range(b):
            singles[i], o1 = reference_step(
                P,
                condition_modes([conds[i]]),
                singles[i],
                sl[i : i + 1],
                sr[i : i + 1],
                ranges[i : i + 1],
                DT,
            )
            for name in ("v", "omega", "v_dot", "mass", "steer", "brake", "governor", "d_l"):
                np.testing.assert_array_equal(getattr(out, name)[i], getattr(o1, name)[0])


def test_condition_modes() -> None:
    m = condition_modes(["a1", "a2", "a3", "a4"])
    assert m.avoidance.tolist() == [False, True, True, True]
    assert m.tumble.tolist() == [False, False, True, True]
    assert m.governor.tolist() == [False, False, False, True]
    with pytest.raises(ConfigError, match=r"conditions.*\[1\].*'a5'"):
        condition_modes(["a1", "a5"])


def test_restart_from_measured_speeds() -> None:
    s = RefState.from_measured(np.array([0.7, math.nan]), np.array([0.1, 0.2]))
    assert s.v.tolist() == [0.7, 0.0]
    assert s.omega.tolist() == [0.1, 0.2]


# --- scenarios with reference-only kinematics ---------------------------------------------------


def wall_ahead_ranges(gap: FloatArray) -> FloatArray:
    """Ideal readings of a wall across the path `gap` m ahead of each robot's centre."""
    c = np.cos(P.layout.angles)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = gap[:, None] / c[None, :] - P.body_radius
    d = np.where(c[None, :] > 0, d, np.nan)
    return np.where(d <= P.range_max, d, np.nan)


def test_dead_end_full_sticks() -> None:
    conds = ["a1", "a2", "a3", "a4"]
    modes = condition_modes(conds)
    b = len(conds)
    wall = 5.0
    s = RefState.zeros(b)
    x = np.zeros(b)
    full = np.ones(b)
    peak = np.zeros(b)
    hit_speed = np.full(b, np.nan)
    least = np.full(b, np.inf)
    top = np.zeros(b)
    ranges = nothing(b)
    next_ir = 0.0
    gov_prev = np.zeros(b)
    gov_jump = 0.0
    held_at, backed = math.nan, 0.0  # where a4 first stood still, how far it backed off since
    for k in range(8000):
        if k * DT >= next_ir - 1e-12:  # new IR values every sensors.period
            ranges = wall_ahead_ranges(wall - x)
            next_ir += CFG.sensors.period
        v0 = s.v
        s, out = reference_step(P, modes, s, full, full, ranges, DT)
        x = x + 0.5 * (v0 + s.v) * DT
        peak = np.maximum(peak, np.abs(out.v_dot))
        top = np.maximum(top, s.v)
        clear = wall - x - P.body_radius
        hit_speed = np.where(np.isnan(hit_speed) & (clear <= 0), s.v, hit_speed)
        least = np.minimum(least, clear)
        if np.isnan(held_at):  # the approach (backing off, the sticks give way to 2 N)
            gov_jump = max(gov_jump, float(np.abs(out.governor - gov_prev).max()))
        gov_prev = out.governor
        if np.isnan(held_at) and k > 0 and abs(s.v[3]) < 1e-6:
            held_at = float(x[3])
        if not np.isnan(held_at):
            backed = max(backed, held_at - float(x[3]))
    for i, c in enumerate(conds):
        print(
            f"dead end {c}: peak |v_dot| {peak[i]:.2f} m/s², least clearance {least[i]:.3f} m,"
            f" speed at the wall {hit_speed[i]:.2f} m/s"
        )
    print(f"dead end a4: top speed {top[3]:.3f} m/s, largest governor change {gov_jump:.2f} N/step")
    tip = CFG.object.tip_accel
    assert not np.isnan(hit_speed[0])  # a1 drives into the wall
    assert least[1] > 0.0  # a2 stops short ...
    assert peak[1] > 2.5 * tip  # ... braking hard enough to tip the object
    assert peak[2] <= P.accel_limit * (1 + 1e-9)  # a3 keeps the limit ...
    assert hit_speed[2] > 0.8  # ... but reaches the wall at speed
    assert least[3] > 0.02  # a4 never touches the wall
    assert peak[3] <= P.accel_limit * (1 + 1e-6)
    # ... and stands still in front of it, sticks still full. From top speed the sensors
    # see too little ahead to stop with all of the room to turn on the spot: it comes to
    # rest short of it, backs off what it lacks (and RESTORE), and holds there. The rays
    # see the wall within the nose's width of the line, so the wall counts as dead ahead.
    pivot = P.half_width + PIVOT_MARGIN
    assert abs(s.v[3]) < 1e-9
    assert wall - held_at < pivot - RESTORE
    assert backed > 0.0
    assert pivot <= wall - x[3] <= pivot + RESTORE + 0.005
    assert least[3] > 0.05
    assert 0.9 < top[3] < 1.2  # governed well below a3's 1.6 m/s
    # A felt limit, not a jolt: the governor moves by little per step (Eq. 4's brake jumps
    # by 2·13.5 N the moment the wall comes into range).
    assert gov_jump < 3.0


@pytest.mark.parametrize("side", [0.0, 0.06, 0.12, 0.15, 0.18])
def test_a4_room_ahead_keeps_the_turning_circle_clear(side: float) -> None:
    """A point ahead, `side` off the line of travel: a4 may drive on until the point is
    outside the tyres' turning circle and PIVOT_MARGIN, taking a point within the nose's
    width (R) of the line as dead ahead (a wall across the path lies nearer between the
    rays that see it) and one further off as if it were R nearer the line; not into its
    outline either. At that spot the turning guard leaves both turns free."""
    spin = P.half_width + PIVOT_MARGIN
    along = P.body_radius + 0.14  # within the sensing edge less PIVOT_RAMP: all of the room
    front, rear, across = path_gaps(P, np.array([[along]]), np.array([[side]]), np.array([[True]]))
    big_l, tyre = P.wheel_circle_reach
    body = P.body_radius + SWEEP_MARGIN
    outline = max(tyre**2 - (side - big_l) ** 2, body**2 - side**2)
    meets = along - math.sqrt(outline) if outline > 0 else math.inf
    off = max(side - P.body_radius, 0.0)
    pivot = along - max(math.sqrt(spin**2 - off**2), P.body_radius)
    assert front[0] == pytest.approx(min(pivot, meets), abs=1e-12)
    assert rear[0] == math.inf
    # Only a point within the nose's width lies across the path (the look round).
    if side <= P.body_radius:
        assert across[0] == pytest.approx(pivot, abs=1e-12)
    else:
        assert across[0] == math.inf
    if side > P.body_radius:  # less room asked than for a point dead ahead
        assert front[0] > along - spin + 1e-9
    x = along - front[0]  # where it stops: the point outside the circle, none in the ring
    assert math.hypot(x, side) >= spin - 1e-12
    lo, hi = sweep_bounds(
        P, np.array([[math.hypot(x, side)]]), np.array([[math.atan2(side, x)]]), np.array([[True]])
    )
    assert lo[0] == -math.inf
    assert hi[0] == math.inf


@pytest.mark.parametrize("stick", [0.2, 0.35])
def test_a4_stops_where_the_tyres_can_turn_round(stick: float) -> None:
    """Driving at a wall at a moderate speed (0.32, 0.56 m/s), a4 stops with the centre at
    least the tyres' reach (their circles, 0.2007 m) plus its margin from the wall, so it
    can turn on the spot there; its turning guard has nothing in the tyres' ring."""
    modes = condition_modes(["a4"])
    s, x, wall, next_ir = RefState.zeros(1), np.zeros(1), 1.5, 0.0
    ranges = nothing(1)
    for k in range(8000):
        if k * DT >= next_ir - 1e-12:
            ranges = wall_ahead_ranges(wall - x)
            next_ir += CFG.sensors.period
        v0 = s.v
        s, _ = reference_step(P, modes, s, one(stick), one(stick), ranges, DT)
        x = x + 0.5 * (v0 + s.v) * DT
    assert abs(s.v[0]) < 1e-9
    assert wall - x[0] >= P.half_width + P.governor_margin - 1e-3


def corridor_ranges(y: FloatArray, phi: FloatArray, half: float) -> FloatArray:
    """Ideal readings of two walls y = ±half for robots at lateral y heading phi."""
    a = phi[:, None] + P.layout.angles[None, :]
    sn = np.sin(a)
    sy = y[:, None] + P.body_radius * sn
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(sn > 0, (half - sy) / sn, np.where(sn < 0, (-half - sy) / sn, np.inf))
    return np.where(d <= P.range_max, d, np.nan)


def test_corridor_centreline_sees_nothing() -> None:
    r = corridor_ranges(np.zeros(1), np.zeros(1), 0.35)
    assert np.isnan(r).all()


def test_corridor_converges_toward_centreline() -> None:
    # Forward from near the left wall angled toward it; reversing from near the right wall
    # (rear sensors, steering times the sign of travel). One batch, both robots in a2.
    half = 0.35
    stick = np.array([0.5, -0.4])
    y = np.array([0.15, -0.12])
    phi = np.array([0.2, 0.15])
    y0 = y.copy()
    modes = condition_modes(["a2", "a2"])
    s = RefState.zeros(2)
    ranges = nothing(2)
    next_ir = 0.0
    late = np.zeros(2)
    for k in range(8000):
        if k * DT >= next_ir - 1e-12:
            ranges = corridor_ranges(y, phi, half)
            next_ir += CFG.sensors.period
        v0, w0 = s.v, s.omega
        s, _ = reference_step(P, modes, s, stick, stick, ranges, DT)
        vm, wm = 0.5 * (v0 + s.v), 0.5 * (w0 + s.omega)
        y = y + vm * np.sin(phi + 0.5 * wm * DT) * DT
        phi = phi + wm * DT
        assert (half - np.abs(y) - P.body_radius > 0.0).all()  # never touches a wall
        if k >= 4000:
            late = np.maximum(late, np.abs(y))
    assert (late < 0.05).all()
    assert (late < np.abs(y0) / 2).all()
    assert (np.abs(phi) < 0.05).all()
    top = np.abs(stick) * 2 * P.stick_force / P.c_v
    assert (np.abs(s.v) > 0.5 * top).all()  # not braked to a stand


def test_turning_guard_leaves_the_angle_before_a_tyre_reaches_a_point() -> None:
    """A point straight ahead at ρ inside the tyres' ring: turning either way, a tyre (its
    circle at L, radius r) reaches it after 90° − Δ, cos Δ = (L² + ρ² − r²)/(2Lρ); ω is
    held to sqrt((aT)² + 2a·angle) − aT. Outside the ring: no bound."""
    from services.controller.reference import SWEEP_DECEL, sweep_bounds

    big_l, r = P.wheel_circle_reach
    rho = np.array([[0.19], [0.30]])
    lo, hi = sweep_bounds(P, rho, np.zeros((2, 1)), np.ones((2, 1), dtype=bool))
    delta = math.acos((big_l**2 + 0.19**2 - r**2) / (2 * big_l * 0.19))
    room = math.pi / 2 - delta
    at = SWEEP_DECEL * P.governor_lag
    cap = math.sqrt(at * at + 2 * SWEEP_DECEL * room) - at
    assert hi[0] == pytest.approx(cap)
    assert lo[0] == pytest.approx(-cap)
    assert np.isinf(hi[1])
    assert np.isinf(lo[1])
    # A point the right tyre already covers: no turning either way.
    one_point = np.ones((1, 1), dtype=bool)
    lo2, hi2 = sweep_bounds(P, np.array([[big_l]]), np.array([[-math.pi / 2]]), one_point)
    assert hi2[0] == 0.0
    assert lo2[0] == 0.0


def test_a_covered_point_stops_only_the_turn_that_carries_the_tyre_onto_it() -> None:
    """A point inside the left tyre's circle (bearing near +90°): a little ahead of the tyre,
    turning cw (which raises its bearing toward the tyre) is stopped and ccw is not; a
    little behind, the other way round. The right tyre (−90°) mirrors it."""
    from services.controller.reference import sweep_bounds

    big_l, _ = P.wheel_circle_reach
    one_point = np.ones((1, 1), dtype=bool)
    rho = np.array([[big_l + 0.01]])
    for tyre in (math.pi / 2, -math.pi / 2):
        lo, hi = sweep_bounds(P, rho, np.array([[tyre - 0.05]]), one_point)  # ahead (ccw side)
        assert lo[0] == 0.0  # no cw
        assert hi[0] > 1.0  # ccw: the other tyre is half a turn away
        lo, hi = sweep_bounds(P, rho, np.array([[tyre + 0.05]]), one_point)  # behind
        assert hi[0] == 0.0
        assert lo[0] < -1.0


def test_a4_steering_turns_no_faster_than_full_opposite_sticks() -> None:
    """Eq. (3)'s steering beside a wall close on one side: a2 turns away at several rad/s,
    a4 at most at the sticks' own reach, 2·f·L/C_φ (both sticks equal, so the turn is all
    Eq. (3)'s)."""
    ranges = nothing(1)
    ranges[0, 1] = 0.05  # a front sensor close to a wall on its side
    reach = 2 * P.stick_force * P.half_track / P.c_phi
    assert P.stick_turn == pytest.approx(reach)
    top = {}
    for cond in ("a2", "a4"):
        modes = condition_modes([cond])
        s = RefState.zeros(1)
        peak = 0.0
        for _ in range(2000):
            s, out = reference_step(P, modes, s, one(0.3), one(0.3), ranges, DT)
            peak = max(peak, abs(float(out.omega[0])))
        top[cond] = peak
    assert top["a2"] > 2 * reach
    assert top["a4"] <= reach + 1e-9
    assert top["a4"] > 0.9 * reach  # it does turn away, at that rate


def test_a4_steering_slows_but_never_reverses_a_turn_the_sticks_ask_for() -> None:
    """At rest, a wall close on the right front, the sticks asking a hard turn right while
    pushing ahead: Eq. (3)'s turn away (left) outweighs them, so a3 turns left, against the
    operator; a4 does not. With the sticks level, a4 still turns away as Eq. (3) says."""
    ranges = nothing(1)
    right_front = P.layout.front_right.start
    ranges[0, right_front] = 0.05
    hard_right = (1.0, -0.6)  # ahead on the whole (Eq. 3 needs a direction of travel)
    asked = (hard_right[1] - hard_right[0]) * P.stick_force * P.half_track  # N m
    turned = {}
    for cond, sticks in (("a3", hard_right), ("a4", hard_right), ("a4 level", (0.3, 0.3))):
        modes = condition_modes([cond.split()[0]])
        s = RefState.zeros(1)
        hi, steer = 0.0, 0.0  # fastest turn left (rad/s), strongest Eq. (3) steering (N m)
        for _ in range(500):
            s, out = reference_step(P, modes, s, one(sticks[0]), one(sticks[1]), ranges, DT)
            hi = max(hi, float(out.omega[0]))
            steer = max(steer, float(out.steer[0]))
        turned[cond] = (hi, steer)
    hi3, steer3 = turned["a3"]
    assert steer3 > -asked  # Eq. (3) outweighs full opposite sticks ...
    assert hi3 > 0.5  # ... and turns a3 left, the other way
    assert turned["a4"][0] <= 1e-12  # a4 never turns left while the sticks ask right
    assert turned["a4 level"][0] > 0.5  # not asked: Eq. (3) turns it away as before


def test_a4_remembers_a_wall_while_turning_on_the_spot() -> None:
    """What a4 saw stays while its centre does not travel: a robot turning in place for
    several turns' worth of tyre motion keeps the point it saw before, so its turning
    guard still bounds ω toward it."""
    from services.controller.memory import MEMORY_PATH, PointMemory

    mem = PointMemory(P, np.array([0]), 1)
    seen = nothing(1)
    seen[0, 0] = 0.04  # the first sensor sees a wall point close by
    z = np.zeros(1)
    mem.update(z, z, seen, z, z, z)
    before = (mem.bounds[0][0], mem.bounds[1][0])
    assert np.isfinite(before).any()
    motion, blind = 0.0, nothing(1)
    for _ in range(1, 500):  # 5 m of tyre motion turning on the spot, seeing nothing now
        motion += 0.01
        mem.update(np.array([motion]), z, blind, z, z, z)
    assert motion > 1.9 * MEMORY_PATH
    assert (mem.bounds[0][0], mem.bounds[1][0]) == before
    # Travelled MEMORY_PATH while still beside it (backing and filling): kept.
    far = np.array([MEMORY_PATH + 0.01])
    mem.update(np.array([motion + 0.01]), far, blind, z, z, z)
    assert (mem.bounds[0][0], mem.bounds[1][0]) == before
    # Travelled and gone from it: forgotten.
    mem.update(np.array([motion + 0.02]), far, blind, np.array([1.0]), z, z)
    assert np.isinf(mem.bounds[0][0])
    assert np.isinf(mem.bounds[1][0])


def test_a4_memory_of_a_robot_does_not_depend_on_the_others_in_its_batch() -> None:
    """A robot's bounds and room change when its own scan changes or it has moved
    MEMORY_EVAL, never because another robot of the batch moved or saw something: the
    same robot alone and beside a busy neighbour gets the same numbers at every step (a
    distributed controller runs it alone, the in-process runner in a batch)."""
    from services.controller.memory import MEMORY_EVAL, PointMemory

    rng = np.random.default_rng(3)
    alone, batch = PointMemory(P, np.array([0]), 1), PointMemory(P, np.array([0, 1]), 2)
    wall = nothing(1)
    wall[0, 0], wall[0, 1] = 0.05, 0.08  # a wall ahead and to one side, the same all along
    step = MEMORY_EVAL / 4  # it creeps: alone it is looked at again every fourth step
    looked, last = 0, None
    for k in range(40):
        x, phi, motion = np.array([k * step]), np.array([0.01 * k]), np.array([k * step])
        mem = (motion, motion, wall, x, np.zeros(1), phi)
        alone.update(*mem)
        other = nothing(1)
        other[0, :] = rng.uniform(0.03, 0.2, other.shape[1])  # a new scan at every step
        both = [
            np.concatenate([a, b])
            for a, b in zip(
                mem, (motion + k, motion + k, other, x + 1.0, np.ones(1), -phi), strict=True
            )
        ]
        batch.update(*both)
        mine = (alone.bounds[0][0], alone.bounds[1][0], alone.gaps[0][0], alone.gaps[1][0])
        assert mine == (batch.bounds[0][0], batch.bounds[1][0], batch.gaps[0][0], batch.gaps[1][0])
        looked += mine != last
        last = mine
    # The test can tell: the robot's numbers do change as it creeps, at its own steps only.
    assert 5 <= looked <= 40 // 4 + 1
    assert np.isfinite(last[:3]).all()  # bounded both ways, a wall ahead (none behind)


def test_a4_memory_leaves_a_robot_without_a_real_reading_as_it_was() -> None:
    """A robot whose counts are not a real reading yet (`active` False) is not looked at:
    its scan and pose that step are placeholders."""
    from services.controller.memory import PointMemory

    mem = PointMemory(P, np.array([0, 1]), 2)
    seen = nothing(2)
    seen[:, 0] = 0.04
    z = np.zeros(2)
    mem.update(z, z, seen, z, z, z, np.array([True, False]))
    assert np.isfinite(mem.bounds[0][0]) or np.isfinite(mem.bounds[1][0])
    assert np.isinf(mem.bounds[0][1])
    assert np.isinf(mem.bounds[1][1])
    assert np.isinf(mem.gaps[0][1])
    assert np.isinf(mem.gaps[1][1])


def test_a4_memory_leaves_out_only_points_that_change_nothing() -> None:
    """The memory evaluates only points within MEMORY_NEAR of the centre: any point beyond
    bounds no turn and leaves more room ahead and behind (and across the path) than the
    sensors' edge, which caps the room the governor uses, with LOOK_SKEW to spare."""
    from services.controller.memory import MEMORY_NEAR
    from services.controller.reference import LOOK_SKEW

    rng = np.random.default_rng(5)
    n = 20000
    rho = MEMORY_NEAR * (1.0 + 1e-9) + rng.exponential(0.3, n)
    theta = rng.uniform(-math.pi, math.pi, n)
    x, y = (rho * np.cos(theta))[None, :], (rho * np.sin(theta))[None, :]
    known = np.ones((1, n), dtype=bool)
    lo, hi = sweep_bounds(P, rho[None, :], theta[None, :], known)
    assert lo[0] == -math.inf
    assert hi[0] == math.inf
    front, rear, across = path_gaps(P, x, y, known)
    edge_front, edge_rear = P.sensing_edge
    assert front[0] > edge_front + LOOK_SKEW
    assert rear[0] > edge_rear + LOOK_SKEW
    assert across[0] > edge_front + LOOK_SKEW
    # ... and just inside it, a point does count (the bound is not idle).
    inside = path_gaps(P, np.array([[0.3]]), np.array([[0.0]]), np.array([[True]]))
    assert inside[0][0] < edge_front


def test_a4_turning_guard_brings_the_turn_down_at_bound_fall() -> None:
    """A bound that drops at once (a point new in the ring) brings ω down at BOUND_FALL, not
    in one step: the jump went through the wheel servos to the object. The whole stop from
    full stick turn costs 10 mrad more than an instant stop (2.1 mm at a tyre's outer edge)."""
    from services.controller.reference import BOUND_FALL

    a4 = condition_modes(["a4"])
    s = RefState.zeros(1)
    free = (np.full(1, -np.inf), np.full(1, np.inf))
    for _ in range(500):  # spin up on the spot, full opposite sticks
        s, _ = reference_step(P, a4, s, one(-1.0), one(1.0), nothing(), DT, free)
    w0 = float(s.omega[0])
    assert w0 == pytest.approx(P.stick_turn, rel=1e-3)
    stop = (np.full(1, -np.inf), np.zeros(1))  # no more turn ccw
    turned, steps, last = 0.0, 0, w0
    while s.omega[0] > 0.0:
        s, _ = reference_step(P, a4, s, one(-1.0), one(1.0), nothing(), DT, stop)
        assert last - s.omega[0] <= BOUND_FALL * DT * (1 + 1e-9)
        turned += 0.5 * (last + float(s.omega[0])) * DT
        last = float(s.omega[0])
        steps += 1
    assert steps == math.ceil(w0 / (BOUND_FALL * DT) - 1e-9)
    assert turned == pytest.approx(w0 * w0 / (2 * BOUND_FALL), rel=0.05)
    assert turned * P.half_width < 0.0025  # at the outline's edge, 0.2 m out: 2.1 mm
