"""Synthetic operators: centreline geometry, profiles, determinism, batch independence,
reaction delay, neuromuscular lag, bounded sticks, mistakes, and a careful driver on `corridor`."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas.config import Config
from schemas.course import Course, load_course
from services.operator import OperatorBatch, OperatorError, OperatorProfile, Track, profile
from services.operator.track import clearance, ray_distance

CFG = Config()
CORRIDOR = load_course("corridor")
DT = CFG.timing.stick_period
QUIET = {"remnant": 0.0, "jab_rate": 0.0, "late_turn_prob": 0.0, "hard_stop_prob": 0.0,
         "overcorrect_prob": 0.0}  # fmt: skip
# Keeping the walls and the cup itself costs it no speed (reliance.py), so a test of another
# part of the driver sees that part alone.
UNBURDENED = {"wall_time": 1e-9, "care_accel": 1e9}


# --- centreline geometry ----------------------------------------------------------------


def test_track_arc_length_points_and_headings() -> None:
    tr = Track.from_points(CORRIDOR.centreline)  # (0,0) (3,0) (3,2) (6.5,2)
    np.testing.assert_allclose(tr.s, [0.0, 3.0, 5.0, 8.5])
    pts = tr.point_at(np.array([-1.0, 1.5, 4.0, 10.0]))
    np.testing.assert_allclose(pts, [[-1.0, 0.0], [1.5, 0.0], [3.0, 1.0], [8.0, 2.0]])
    s_b, turn = tr.bends(math.radians(15))
    np.testing.assert_allclose(s_b, [3.0, 5.0])
    np.testing.assert_allclose(turn, [math.pi / 2, -math.pi / 2])


def test_track_projection_respects_the_window_and_signs_the_offset() -> None:
    tr = Track.from_points(CORRIDOR.centreline)
    xy = np.array([[1.0, 0.1], [2.9, 0.5], [3.0, 0.05]])
    wide = np.full(3, np.inf)
    s, lat = tr.project(xy, -wide, wide)
    np.testing.assert_allclose(s, [1.0, 3.5, 3.05])
    np.testing.assert_allclose(lat, [0.1, 0.1, 0.0], atol=1e-12)  # + is left of the path
    # Limited to s <= 2.95, the corner point projects onto the first segment.
    s2, lat2 = tr.project(xy[2:], np.array([0.0]), np.array([2.95]))
    np.testing.assert_allclose(s2, [2.95])
    np.testing.assert_allclose(lat2, [0.05])


def test_track_curvature_of_a_corner_is_turn_over_window() -> None:
    tr = Track.from_points([[0, 0], [3, 0], [3, 2]])
    k = tr.curvature(np.array([2.0, 2.8, 3.0, 3.2, 4.0]), 0.6)
    np.testing.assert_allclose(k, [0.0, math.pi / 2 / 0.6, math.pi / 2 / 0.6, math.pi / 2 / 0.6, 0])


def test_ray_distance_and_clearance_closed_forms() -> None:
    segs = CORRIDOR.segments
    d = ray_distance(np.array([[0.0, 0.0], [3.0, 1.0], [0.0, 0.0]]),
                     np.array([0.0, math.pi / 2, math.pi]), segs)  # fmt: skip
    np.testing.assert_allclose(d, [3.35, 1.35, 0.5])
    c = clearance(np.array([[1.0, 0.0], [1.0, 0.2]]), segs, 0.11)
    np.testing.assert_allclose(c, [0.24, 0.04])


# --- profiles -----------------------------------------------------------------------------


def test_ten_profiles_vary_and_describe_themselves() -> None:
    ps = [profile(n) for n in range(1, 11)]
    assert [p.number for p in ps] == list(range(1, 11))
    for p in ps:
        line = p.describe()
        assert "\n" not in line
        assert line.startswith(f"operator {p.number} ")
        assert 0.15 <= p.delay <= 0.4
        assert 0.1 <= p.lag <= 0.3
    careful, reckless = ps[0], ps[-1]
    assert careful.jab_rate == careful.hard_stop_prob == careful.late_turn_prob == 0.0
    assert reckless.preferred_speed > careful.preferred_speed
    assert reckless.max_deflection > careful.max_deflection
    delays = [p.delay for p in ps]
    assert delays != sorted(delays)
    assert delays != sorted(delays, reverse=True)  # skill is not monotone in every column


@pytest.mark.parametrize("n", [0, 11, -1, True, 2.0])
def test_unknown_profile_is_a_clear_error(n: object) -> None:
    with pytest.raises(OperatorError, match=r"no profile .*1\.\.10"):
        profile(n)  # type: ignore[arg-type]


def test_profile_refuses_bad_parameters() -> None:
    with pytest.raises(OperatorError, match="max_deflection"):
        profile(1).with_(max_deflection=1.5)
    with pytest.raises(OperatorError, match="lag"):
        profile(1).with_(lag=0.0)
    with pytest.raises(OperatorError, match="delay is not finite"):
        profile(1).with_(delay=math.nan)


def test_batch_refuses_mismatched_seeds() -> None:
    with pytest.raises(OperatorError, match="2 profiles but 1 seeds"):
        OperatorBatch([profile(1), profile(2)], CORRIDOR, CFG, [1])


# --- closed and open loops ---------------------------------------------------------------


@dataclass
class Run:
    left: np.ndarray
    right: np.ndarray
    x: np.ndarray
    y: np.ndarray
    clearance: np.ndarray
    finish: np.ndarray  # s, nan when not across the goal


def drive(
    profiles: list[OperatorProfile], seeds: list[int], course: Course = CORRIDOR,
    duration: float | None = None,
) -> Run:  # fmt: skip
    """Unicycle with the first-order v/ω responses of Eq. (3)-(4) (a1, M0, C_v, I, C_φ),
    exact over each stick period, driven by the operators."""
    B = len(profiles)
    op = OperatorBatch(profiles, course, CFG, seeds)
    M0, I_, Cv, Cp = CFG.robot.mass0, CFG.robot.inertia, CFG.reference.c_v, CFG.reference.c_phi
    L, F = CFG.robot.half_track, CFG.reference.stick_force
    ev, ew = math.exp(-DT * Cv / M0), math.exp(-DT * Cp / I_)
    x = np.full(B, course.start.x)
    y = np.full(B, course.start.y)
    phi = np.full(B, course.start.phi)
    v, w = np.zeros(B), np.zeros(B)
    (gx, gy0), (_, gy1) = course.goal
    finish = np.full(B, np.nan)
    n = round((duration or course.time_limit) / DT)
    out = {k: np.zeros((n, B)) for k in ("left", "right", "x", "y", "clearance")}
    for k in range(n):
        t = k * DT
        left, right = op.step(t, x, y, phi, v, w)
        v_ss = (left + right) * F / Cv
        w_ss = (right - left) * F * L / Cp
        v_new = v_ss + (v - v_ss) * ev
        w_new = w_ss + (w - w_ss) * ew
        phi_mid = phi + 0.5 * DT * (w + w_new) / 2
        x = x + DT * 0.5 * (v + v_new) * np.cos(phi_mid)
        y = y + DT * 0.5 * (v + v_new) * np.sin(phi_mid)
        phi = phi + DT * 0.5 * (w + w_new)
        v, w = v_new, w_new
        for key, val in (("left", left), ("right", right), ("x", x), ("y", y)):
            out[key][k] = val
        out["clearance"][k] = clearance(np.stack([x, y], axis=1), course.segments, 0.11)
        crossed = np.isnan(finish) & (x >= gx) & (y >= gy0) & (y <= gy1)
        finish[crossed] = t + DT
        if duration is None and not np.isnan(finish).any():
            out = {key: a[: k + 1] for key, a in out.items()}
            break
    return Run(finish=finish, **out)


def test_careful_operator_drives_the_corridor_to_the_goal() -> None:
    run = drive([profile(1)], [1])
    assert run.finish[0] < CORRIDOR.time_limit
    assert run.clearance.min() > 0.05  # never near a wall
    assert run.x[-1, 0] >= 6.0


def test_same_seed_same_sticks_other_seed_other_sticks() -> None:
    a = drive([profile(5)], [11], duration=2.0)
    b = drive([profile(5)], [11], duration=2.0)
    c = drive([profile(5)], [12], duration=2.0)
    assert np.array_equal(a.left, b.left)
    assert np.array_equal(a.right, b.right)
    assert not np.array_equal(a.left, c.left)


def test_a_robots_sticks_do_not_depend_on_the_rest_of_the_batch() -> None:
    alone = drive([profile(7)], [3], duration=4.0)
    shared = drive([profile(2), profile(7), profile(10)], [9, 3, 3], duration=4.0)
    assert np.array_equal(alone.left[:, 0], shared.left[:, 1])
    assert np.array_equal(alone.right[:, 0], shared.right[:, 1])
    # ... and a different profile with the same seed is a different driver.
    assert not np.array_equal(shared.left[:, 1], shared.left[:, 2])


def open_loop(op: OperatorBatch, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Feed a truth sequence (K, 5, B) at the stick period; sticks (K, B) each."""
    ls, rs = [], []
    for k, (x, y, phi, v, w) in enumerate(truth):
        left, right = op.step(k * DT, x, y, phi, v, w)
        ls.append(left)
        rs.append(right)
    return np.array(ls), np.array(rs)


def cruise(k_steps: int, v: float = 0.3) -> np.ndarray:
    """Truth of a robot cruising along the corridor's first straight at `v`."""
    t = np.arange(k_steps) * DT
    z = np.zeros(k_steps)
    return np.stack([v * t, z, z, z + v, z], axis=1)[:, :, None]


def test_a_step_in_what_it_sees_shows_in_the_sticks_only_after_the_delay() -> None:
    prof = profile(3)  # with remnant and mistakes: those are the same for the same seed
    t_step, K = 1.0, 200
    base = cruise(K)
    stepped = base.copy()
    stepped[round(t_step / DT) :, 1, 0] += 0.1  # the robot appears 10 cm to the left
    l0, r0 = open_loop(OperatorBatch([prof], CORRIDOR, CFG, [4]), base)
    l1, r1 = open_loop(OperatorBatch([prof], CORRIDOR, CFG, [4]), stepped)
    first = round((t_step + prof.delay) / DT)
    assert np.array_equal(l0[:first], l1[:first])
    assert np.array_equal(r0[:first], r1[:first])
    # It steers right, back to the centreline (nearer the wall it also slows: both sticks
    # drop, so the turn is in their difference).
    assert l1[first, 0] - r1[first, 0] > l0[first, 0] - r0[first, 0]


@pytest.mark.parametrize("lag", [0.1, 0.25])
def test_hands_follow_a_constant_wish_with_the_first_order_lag(lag: float) -> None:
    # A robot that never moves would make it push ahead after stall_time: not in this test.
    prof = profile(1).with_(lag=lag, stall_time=10.0, **QUIET, **UNBURDENED)
    K = 300
    still = np.zeros((K, 5, 1))  # at the start, at rest, looking down the corridor
    left, right = open_loop(OperatorBatch([prof], CORRIDOR, CFG, [0]), still)
    # Its wish at rest: v = preferred speed through its internal model plus its speed
    # feedback, (C_v + k_v) v / F on the sum of both sticks; straight ahead, so no difference.
    wish = (
        (CFG.reference.c_v + prof.speed_gain)
        * prof.preferred_speed
        / (2 * CFG.reference.stick_force)
    )
    t = (np.arange(K) + 1) * DT
    np.testing.assert_allclose(left[:, 0], wish * (1 - np.exp(-t / lag)), rtol=1e-9)
    np.testing.assert_allclose(right[:, 0], left[:, 0], rtol=1e-12)


finite = st.floats(-1e6, 1e6, allow_nan=False)
anything = st.one_of(finite, st.just(math.nan), st.just(math.inf), st.just(-math.inf))


@settings(max_examples=25, deadline=None)
@given(
    truth=st.lists(st.tuples(anything, anything, anything, anything, anything),
                   min_size=1, max_size=40),
    n=st.integers(1, 10),
)  # fmt: skip
def test_sticks_are_always_finite_and_within_one(truth: list[tuple[float, ...]], n: int) -> None:
    prof = profile(n).with_(remnant=0.8, jab_rate=2.0)
    op = OperatorBatch([prof], CORRIDOR, CFG, [n])
    for k, row in enumerate(truth):
        left, right = op.step(k * DT, *(np.array([v]) for v in row))
        for s in (left, right):
            assert s.shape == (1,)
            assert np.isfinite(s).all()
            assert (np.abs(s) <= 1.0).all()


def test_a_hard_stop_pulls_full_reverse_when_too_fast_for_the_bend() -> None:
    prof = profile(8).with_(**{**QUIET, "hard_stop_prob": 1.0})
    K, t_fast = 150, 0.3
    # 1.8 m in, 1.2 m before the first bend; at t_fast it sees the robot at 1.5 m/s, far
    # too fast to slow for the bend at its planned deceleration.
    truth = cruise(K, v=0.3)
    truth[:, 0, 0] += 1.8
    truth[round(t_fast / DT) :, 3, 0] = 1.5
    left, right = open_loop(OperatorBatch([prof], CORRIDOR, CFG, [1]), truth)
    slam = np.nonzero(left[:, 0] == -prof.hard_stop_level)[0]
    assert slam.size > 0
    assert slam[0] == round((t_fast + prof.delay) / DT)  # as soon as it has seen it
    assert np.array_equal(left[slam], right[slam])
    n_slam = round(prof.hard_stop_duration / DT)
    assert slam.tolist() == list(range(slam[0], slam[0] + n_slam))  # once, for its duration


def test_jabs_are_brief_full_deflections_from_the_seeded_schedule() -> None:
    prof = profile(1).with_(jab_rate=2.0, jab_size=1.0, remnant=0.0)
    run = drive([prof], [5], duration=5.0)
    full = np.abs(run.left[:, 0]) == 1.0
    assert full.any()
    # Each jab is short: no run of full deflection lasts more than 1.5x the mean length.
    edges = np.diff(np.concatenate([[0], full.astype(int), [0]]))
    lengths = np.nonzero(edges == -1)[0] - np.nonzero(edges == 1)[0]
    assert lengths.max() * DT <= 1.5 * prof.jab_duration + 1e-9


ELBOW = Course(
    name="elbow",
    walls=[[(-0.5, 0.35), (0.65, 0.35), (0.65, 2.5)], [(-0.5, -0.35), (1.35, -0.35), (1.35, 2.5)]],
    start={"x": 0.0, "y": 0.0, "phi": 0.0},
    goal=((0.65, 2.0), (1.35, 2.0)),
    centreline=[(0.0, 0.0), (1.0, 0.0), (1.0, 2.5)],
    time_limit=10.0,
)


def test_a_late_turn_starts_the_turn_late() -> None:
    def onset(p: OperatorProfile) -> float:
        run = drive([p], [2], course=ELBOW, duration=4.0)
        turning = np.abs(run.right[:, 0] - run.left[:, 0]) > 0.02  # exactly 0 on the straight
        assert turning.any()
        return float(np.argmax(turning) * DT)

    base = profile(1).with_(**QUIET, **UNBURDENED)
    late = base.with_(late_turn_prob=1.0, late_turn_delay=1.0)
    drawn = float(OperatorBatch([late], ELBOW, CFG, [2]).late[0, 0])  # s, from its schedule
    assert 0.5 <= drawn <= 1.0
    assert onset(late) - onset(base) == pytest.approx(drawn, abs=0.05)


def test_a_robot_that_does_not_move_is_pushed_straight_ahead_after_the_stall_time() -> None:
    prof = profile(1).with_(**QUIET, **UNBURDENED)
    K = round((prof.stall_time + 1.0) / DT)
    still = np.zeros((K, 5, 1))  # it wants to go, the robot stays put
    left, right = open_loop(OperatorBatch([prof], CORRIDOR, CFG, [0]), still)
    patient = prof.with_(stall_time=10.0)
    left0, _ = open_loop(OperatorBatch([patient], CORRIDOR, CFG, [0]), still)
    k0 = int(np.argmax(left[:, 0] != left0[:, 0]))  # the first push step
    assert k0 * DT == pytest.approx(prof.stall_time, abs=1.5 * DT)
    assert np.array_equal(left[:k0], left0[:k0])  # the same driver until then
    # Then both sticks go to push_level through the hands' first-order lag, straight.
    n = np.arange(1, K - k0 + 1)
    x0 = left[k0 - 1, 0]
    decay = np.exp(-DT / prof.lag) ** n
    np.testing.assert_allclose(left[k0:, 0], prof.push_level + (x0 - prof.push_level) * decay)
    np.testing.assert_allclose(left[k0:, 0], right[k0:, 0], rtol=1e-12)


def test_after_touching_a_wall_it_backs_off_then_drives_on_slower() -> None:
    prof = profile(1).with_(**QUIET, **UNBURDENED)
    t_touch = 0.5
    K = round((t_touch + prof.delay + prof.backup_time + 0.5) / DT)  # within its refractory
    # Cruising at 0.3 m/s on the centreline; from t_touch the body is 1 cm from the left wall.
    truth = cruise(K)
    truth[round(t_touch / DT) :, 1, 0] = 0.35 - CFG.robot.body_radius - 0.01
    op = OperatorBatch([prof], CORRIDOR, CFG, [0])
    left, right = open_loop(op, truth)
    k_seen = round((t_touch + prof.delay) / DT)  # the first step that sees the touch
    k_mid = k_seen + round(0.5 * prof.backup_time / DT)
    assert left[k_seen - 1, 0] + right[k_seen - 1, 0] > 0.0  # driving on until it sees it
    assert left[k_mid, 0] + right[k_mid, 0] < 0.0  # reversing
    assert 0.0 < op.v_des[0] <= prof.shaken_speed * prof.preferred_speed + 1e-9  # shaken
    calm = OperatorBatch([prof], CORRIDOR, CFG, [0])
    open_loop(calm, cruise(K))  # the same drive without the touch
    assert calm.v_des[0] > prof.shaken_speed * prof.preferred_speed + 0.05


# --- remnant ------------------------------------------------------------------------------


def test_remnant_filter_is_lfilters_first_order_low_pass_bit_for_bit() -> None:
    """`ar1` replaces scipy.signal.lfilter (a second of a stick reader's start-up): the same
    numbers exactly, for every row, from a given initial state."""
    from scipy.signal import lfilter

    from services.operator.model import ar1

    rng = np.random.default_rng(7)
    w = rng.standard_normal((2, 5, 700))
    pole = rng.uniform(0.3, 0.999, (2, 5))
    gain = rng.uniform(0.01, 0.5, (2, 5))
    state = rng.normal(size=(2, 5))
    y = ar1(w, pole, gain, state)
    for s, b in np.ndindex(2, 5):
        ref = lfilter([gain[s, b]], [1.0, -pole[s, b]], w[s, b], zi=[state[s, b]])[0]
        assert np.array_equal(y[s, b], ref), (s, b)


def test_remnant_is_stationary_with_the_profiles_size_and_time_constant() -> None:
    """The remnant has sd `remnant` and lag-1 correlation exp(-dt/tau) (the closed form of
    the first-order low-pass of white noise)."""
    prof = profile(2).with_(remnant=0.3, remnant_tau=0.2)
    ops = OperatorBatch([prof] * 40, CORRIDOR, CFG, list(range(40)))
    x = ops.noise[0]  # (40, N)
    a = math.exp(-DT / 0.2)
    assert abs(float(x.std()) - 0.3) < 0.03
    lag1 = float(np.mean(x[:, 1:] * x[:, :-1]) / np.mean(x * x))
    assert abs(lag1 - a) < 0.01
