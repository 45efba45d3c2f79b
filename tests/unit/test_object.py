"""The carried object: tipping against its equation of motion, landing, toppling, sliding."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from schemas.config import Config
from services.simulator.carried_object import ObjectParams, ObjectState, object_step

DT = 0.001
P = ObjectParams.from_config(Config())
K = 3.0 / (4.0 * P.r)


def run(accels: np.ndarray, state: ObjectState | None = None) -> list[ObjectState]:
    """Step with accels (steps, B)."""
    s = state if state is not None else ObjectState.rest(accels.shape[1])
    out = []
    for a in accels:
        s = object_step(P, s, a, DT)
        out.append(s)
    return out


def series(states: list[ObjectState], name: str) -> np.ndarray:
    return np.array([getattr(s, name) for s in states])


def test_params_follow_the_paper() -> None:
    assert P.delta == pytest.approx(math.radians(75.0))
    assert P.tip_accel == pytest.approx(9.81 / math.tan(math.radians(75.0)))
    assert P.tip_accel == pytest.approx(2.6286, abs=1e-3)
    assert P.topple_tilt == pytest.approx(math.radians(15.0))


def test_below_g_cot_delta_it_never_tilts() -> None:
    a = 0.999 * P.tip_accel
    s = run(np.tile([a, -a, 0.0], (2000, 1)))
    assert np.all(series(s, "tilt") == 0.0)
    assert np.all(series(s, "tilt_rate") == 0.0)


def test_a_step_above_starts_tipping_at_the_formula_rate() -> None:
    a = 4.0
    s = object_step(P, ObjectState.rest(2), np.array([a, -a]), DT)
    expected = K * (a * math.sin(P.delta) - P.g * math.cos(P.delta))
    # Backwards (θ > 0) about the rear edge when accelerating, forwards when braking.
    np.testing.assert_allclose(s.tilt_rate / DT, [expected, -expected], rtol=1e-12)
    assert s.tilt[0] > 0.0 > s.tilt[1]


def test_a_short_spike_rocks_it_and_it_lands_flat() -> None:
    a = np.zeros((600, 2))
    a[:50, 0] = 4.0
    a[:50, 1] = -4.0
    s = run(a)
    tilt = series(s, "tilt")
    assert tilt[:, 0].max() > 0.005
    assert tilt[:, 1].min() < -0.005
    assert not series(s, "toppled").any()
    # Landed: exactly flat and still, and it stays so.
    landed = int(np.argmax(tilt[60:, 0] == 0.0)) + 60
    assert np.all(tilt[landed:] == 0.0)
    assert np.all(series(s, "tilt_rate")[landed:] == 0.0)
    np.testing.assert_array_equal(tilt[:, 0], -tilt[:, 1])  # mirror image


def _reference_topple_time(a: float) -> float:
    """Topple time of θ̈ = K(a sin(δ+θ) − g cos(δ+θ)) from rest, by an accurate ODE solver."""

    def rhs(_t: float, z: np.ndarray) -> list[float]:
        return [z[1], K * (a * math.sin(P.delta + z[0]) - P.g * math.cos(P.delta + z[0]))]

    def reached(_t: float, z: np.ndarray) -> float:
        return float(z[0] - P.topple_tilt)

    reached.terminal = True  # type: ignore[attr-defined]
    sol = solve_ivp(rhs, (0.0, 5.0), [0.0, 0.0], events=reached, rtol=1e-10, atol=1e-12)
    return float(sol.t_events[0][0])


def test_a_long_push_topples_it_at_90_minus_delta() -> None:
    a = 4.0
    s = run(np.full((800, 1), a))
    toppled = series(s, "toppled")[:, 0]
    assert toppled[-1]
    k = int(np.argmax(toppled))
    t_topple = (k + 1) * DT
    assert t_topple == pytest.approx(_reference_topple_time(a), abs=3 * DT)
    tilt = series(s, "tilt")[:, 0]
    assert tilt[k - 1] < P.topple_tilt <= tilt[k] + 1e-15
    # Energy: ½θ̇² = K[a(cos δ − cos(δ+θ)) − g(sin(δ+θ) − sin δ)] just before it falls.
    th, om = tilt[k - 1], series(s, "tilt_rate")[k - 1, 0]
    energy = K * (
        a * (math.cos(P.delta) - math.cos(P.delta + th))
        - P.g * (math.sin(P.delta + th) - math.sin(P.delta))
    )
    assert 0.5 * om * om == pytest.approx(energy, rel=0.02)
    # Absorbing: stopping and even braking hard do not stand it up again.
    later = run(np.tile([[0.0], [-8.0]], (200, 1)), s[-1])
    assert series(later, "toppled").all()
    assert np.all(series(later, "tilt") == P.topple_tilt)


def test_braking_hard_while_tilted_back_brings_it_down_sooner() -> None:
    push = np.full((60, 2), 4.0)
    after = np.array([[0.0, -2.0]] * 300)
    s = run(np.vstack([push, after]))
    tilt = series(s, "tilt")
    land = [int(np.argmax(tilt[60:, i] == 0.0)) for i in range(2)]
    assert 0 < land[1] < land[0]


def test_slides_only_above_mu_static_g() -> None:
    below = 0.99 * P.slip_accel
    s = run(np.full((300, 2), [below, -below]))
    assert not series(s, "sliding").any()
    assert not series(s, "slipped").any()
    assert np.all(series(s, "slide") == 0.0)


def test_sliding_follows_coulomb_and_sticks_again() -> None:
    a, n = 1.2 * P.slip_accel, 200
    accels = np.vstack([np.full((n, 2), [a, -a]), np.zeros((400, 2))])
    s = run(accels)
    rate = series(s, "slide_rate")
    # While pushed: ṡ = −(a − sign(a) μk g) t, backwards on the plate when accelerating.
    rel = a - P.mu_kinetic * P.g
    np.testing.assert_allclose(rate[n - 1], [-rel * n * DT, rel * n * DT], rtol=1e-12)
    # Then friction alone stops it: after v / (μk g).
    stop = rel * n * DT / (P.mu_kinetic * P.g)
    stopped = [int(np.argmax(rate[n:, i] == 0.0)) for i in range(2)]
    for k in stopped:
        assert (k + 1) * DT == pytest.approx(stop, abs=1.5 * DT)
    sliding = series(s, "sliding")
    assert sliding[n - 1].all()
    assert not sliding[-1].any()
    assert series(s, "slipped")[-1].all()
    slide = series(s, "slide")
    assert slide[-1, 0] < 0.0 < slide[-1, 1]
    np.testing.assert_array_equal(slide[-1], slide[-50])  # stuck again
    dist = rel * (n * DT) ** 2 / 2 + (rel * n * DT) ** 2 / (2 * P.mu_kinetic * P.g)
    assert slide[-1, 1] == pytest.approx(dist, rel=0.02)


def test_default_object_tips_before_it_slides() -> None:
    assert P.tip_accel < P.slip_accel
    cheap = dataclasses.replace(P, mu_static=0.1, mu_kinetic=0.1)
    assert cheap.slip_accel < cheap.tip_accel


def test_a_batch_step_equals_single_steps() -> None:
    rng = np.random.default_rng(5)
    accels = rng.normal(0.0, 3.0, (500, 6))
    accels[:, 3] = np.nan  # garbage in: treated as zero
    batch = run(accels)[-1]
    singles = [run(accels[:, i : i + 1])[-1] for i in range(6)]
    for f in dataclasses.fields(batch):
        if getattr(batch, f.name) is None:  # the planar fields, unused in 1-D
            assert all(getattr(x, f.name) is None for x in singles), f.name
            continue
        joined = np.concatenate([getattr(x, f.name) for x in singles])
        np.testing.assert_array_equal(getattr(batch, f.name), joined, err_msg=f.name)
    assert batch.tilt[3] == 0.0
    assert not batch.slipped[3]
    assert batch.slipped.any()
    assert batch.toppled.any() or np.any(batch.tilt != 0.0)


def test_a_steady_turn_tips_it_sideways_where_v2_over_r_passes_g_cot_delta() -> None:
    """A constant-radius turn at constant speed: the only acceleration is v²/r towards the
    centre. Just below v² / r = g cot δ it never tips; just above it starts at the 1-D
    formula's rate about the axis across the turn, outwards."""
    r = 0.5
    for factor, tips in ((0.999, False), (1.02, True)):
        v = math.sqrt(factor * P.tip_accel * r)
        lat = v * v / r  # left turn: towards +y
        s = ObjectState.rest(1)
        for _ in range(200):
            s = object_step(P, s, np.zeros(1), DT, np.array([lat]))
        assert (s.tilt[0] != 0.0) == tips
    s1 = object_step(P, ObjectState.rest(1), np.zeros(1), DT, np.array([1.02 * P.tip_accel]))
    assert s1.axis_x is not None
    assert s1.axis_y is not None
    assert (s1.axis_x[0], s1.axis_y[0]) == pytest.approx((0.0, 1.0))
    expected = K * (1.02 * P.tip_accel * math.sin(P.delta) - P.g * math.cos(P.delta))
    assert s1.tilt_rate[0] / DT == pytest.approx(expected, rel=1e-12)


def test_the_combined_acceleration_tips_it_where_neither_part_would() -> None:
    """0.8 g cot δ forwards and 0.8 g cot δ sideways: each below the threshold, together
    1.13 g cot δ: it tips, along the diagonal; the fore-aft model alone never would."""
    a = np.full(1, 0.8 * P.tip_accel)
    planar, fore_aft = ObjectState.rest(1), ObjectState.rest(1)
    for _ in range(300):
        planar = object_step(P, planar, a, DT, a)
        fore_aft = object_step(P, fore_aft, a, DT)
    assert planar.tilt[0] > 0.0
    assert fore_aft.tilt[0] == 0.0
    assert planar.axis_x is not None
    assert planar.axis_y is not None
    assert (planar.axis_x[0], planar.axis_y[0]) == pytest.approx((math.sqrt(0.5),) * 2)


def test_without_sideways_acceleration_the_planar_model_is_the_1d_one() -> None:
    rng = np.random.default_rng(9)
    accels = rng.normal(0.0, 3.0, (800, 5))
    one_d = run(accels)[-1]
    s = ObjectState.rest(5)
    # A sideways kick first fixes the planar fields, then only fore-aft accelerations.
    for a in accels:
        s = object_step(P, s, a, DT, np.zeros(5) + 1e-300)
    np.testing.assert_array_equal(s.tilt, one_d.tilt)
    np.testing.assert_array_equal(s.slide, one_d.slide)
    np.testing.assert_array_equal(s.toppled, one_d.toppled)


def test_sliding_follows_the_combined_acceleration() -> None:
    """Beyond μs g sideways (a hard bend on a slippery plate) it slides outwards, the
    rate growing at μk g − a_lat."""
    slippery = dataclasses.replace(P, mu_static=0.1, mu_kinetic=0.05, delta=math.radians(89.9))
    lat = np.full(1, 2.0)  # > μs g = 0.98 m/s²
    s = object_step(slippery, ObjectState.rest(1), np.zeros(1), DT, lat)
    assert s.sliding[0]
    assert s.slide_rate_y is not None
    assert s.slide_rate_y[0] / DT == pytest.approx(-(2.0 - 0.05 * P.g), rel=1e-12)
    assert s.slide_rate[0] == 0.0
