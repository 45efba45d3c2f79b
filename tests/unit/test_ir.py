"""IR rays: closed-form ranges to walls and a box, range limits, noise, culling, sample-hold."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas.config import Config
from schemas.course import SHIPPED, load_course
from services.layout import sensor_layout
from services.simulator.ir import IrParams, SampleHold, cast, measure
from services.simulator.walls import Walls

CFG = Config()
P = IrParams.from_config(CFG)
LAYOUT = sensor_layout(CFG)
FRONT = np.r_[LAYOUT.front_left, LAYOUT.front_right]
REAR = np.r_[LAYOUT.rear_left, LAYOUT.rear_right]
WALLS = {name: Walls.from_course(load_course(name)) for name in SHIPPED}


def wall_ahead(d: float) -> Walls:
    return Walls.from_segments(np.array([[[d, -5.0], [d, 5.0]]]))


def test_wall_ahead_gives_the_closed_form_on_each_front_ray() -> None:
    d = 0.25
    r = cast(P, wall_ahead(d), [0.0], [0.0], [0.0])
    a = P.angles[FRONT]
    # Origin R(cos a, sin a), direction (cos a, sin a): x = d after d / cos a − R.
    np.testing.assert_allclose(r[0, FRONT], d / np.cos(a) - P.body_radius, rtol=1e-12)
    assert np.isnan(r[0, REAR]).all()


def test_rear_rays_see_a_wall_behind() -> None:
    d = 0.25
    a = P.angles[REAR]
    expected = d / np.abs(np.cos(a)) - P.body_radius
    # Turned round to face away from a wall at +x, and facing +x with a wall at −x.
    for walls, phi in ((wall_ahead(d), math.pi), (wall_ahead(-d), 0.0)):
        r = cast(P, walls, [0.0], [0.0], [phi])
        np.testing.assert_allclose(r[0, REAR], expected, rtol=1e-12)
        assert np.isnan(r[0, FRONT]).all()


def test_beyond_range_is_nan() -> None:
    assert np.isnan(cast(P, wall_ahead(0.5), [0.0], [0.0], [0.0])).all()
    # The wall just inside and just beyond range_max along the most forward ray.
    i = int(np.argmin(np.abs(P.angles)))
    d = (P.range_max + P.body_radius) * math.cos(P.angles[i])
    inside = cast(P, wall_ahead(d - 1e-9), [0.0], [0.0], [0.0])[0, i]
    assert inside == pytest.approx(P.range_max, abs=1e-8)
    assert np.isnan(cast(P, wall_ahead(d + 1e-9), [0.0], [0.0], [0.0])[0, i])


def test_a_box_obstacle_is_seen() -> None:
    w = WALLS["obstacles"]
    # The first box's face is x = 1.8 for y in [-0.6, 0.05]; robot 0.3 m before it.
    x, y = 1.5, -0.2
    r = cast(P, w, [x], [y], [0.0])[0]
    a = P.angles
    expected = 0.3 / np.cos(a) - P.body_radius
    hits_face = (np.cos(a) > 0) & (expected <= P.range_max)
    hit_y = y + (expected + P.body_radius) * np.sin(a)
    assert hits_face.sum() == 2
    assert np.all((hit_y[hits_face] > -0.6) & (hit_y[hits_face] < 0.05))
    np.testing.assert_allclose(r[hits_face], expected[hits_face], rtol=1e-12)
    assert np.isnan(r[~hits_face]).all()


def test_measure_clamps_and_drops_out_of_range() -> None:
    quiet = dataclasses.replace(P, noise_sd=0.0)
    rng = np.random.default_rng(0)
    true = np.array([[0.0, 0.02, 0.04, 0.15, 0.30, 0.31, np.nan, 0.039]])
    got = measure(quiet, true, rng)
    np.testing.assert_array_equal(got, [[0.04, 0.04, 0.04, 0.15, 0.30, np.nan, np.nan, 0.04]])


def test_measure_noise_has_the_configured_sd() -> None:
    rng = np.random.default_rng(42)
    n = 200_000
    got = measure(P, np.full((n // 8, 8), 0.15), rng)
    err = got - 0.15
    assert abs(err.mean()) < 4 * P.noise_sd / math.sqrt(n)
    assert err.std() == pytest.approx(P.noise_sd, rel=0.01)


def test_measure_draws_the_same_stream_whatever_is_seen() -> None:
    a = measure(P, np.array([[np.nan, 0.1]]), np.random.default_rng(3))
    b = measure(P, np.array([[0.2, 0.1]]), np.random.default_rng(3))
    assert a[0, 1] == b[0, 1]


@settings(max_examples=40, deadline=None)
@given(
    name=st.sampled_from(SHIPPED),
    seed=st.integers(0, 2**32 - 1),
)
def test_culling_gives_the_same_ranges_as_brute_force(name: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    b = 64
    x = rng.uniform(-0.6, 7.1, b)
    y = rng.uniform(-0.7, 2.5, b)
    phi = rng.uniform(-math.pi, math.pi, b)
    culled = cast(P, WALLS[name], x, y, phi)
    brute = cast(P, WALLS[name], x, y, phi, cull=False)
    np.testing.assert_array_equal(culled, brute)


def test_culling_matches_brute_force_on_the_centreline() -> None:
    # Where the robot actually drives, with walls in range: the ranges must be seen and equal.
    course = load_course("corridor")
    pts = np.array(course.centreline)
    t = np.linspace(0.0, 1.0, 200)[:, None]
    seg = pts[:-1]
    along = np.concatenate([seg[i] + t * (pts[i + 1] - seg[i]) for i in range(len(seg))])
    phi = np.full(along.shape[0], 0.6)
    culled = cast(P, WALLS["corridor"], along[:, 0], along[:, 1], phi)
    brute = cast(P, WALLS["corridor"], along[:, 0], along[:, 1], phi, cull=False)
    assert np.isfinite(brute).sum() > 100
    np.testing.assert_array_equal(culled, brute)


def test_a_batch_cast_equals_single_casts() -> None:
    rng = np.random.default_rng(7)
    x, y = rng.uniform(0.0, 6.0, 30), rng.uniform(-0.5, 0.5, 30)
    phi = rng.uniform(-3.0, 3.0, 30)
    w = WALLS["obstacles"]
    batch = cast(P, w, x, y, phi)
    singles = np.concatenate(
        [cast(P, w, x[i : i + 1], y[i : i + 1], phi[i : i + 1]) for i in range(30)]
    )
    np.testing.assert_array_equal(batch, singles)


def test_sample_and_hold_at_1_khz() -> None:
    hold: SampleHold[int] = SampleHold(P.period)
    ticks = []
    for k in range(1000):
        t = k * 0.001
        if hold.due(t):
            hold.hold(t, k)
            ticks.append(k)
    # Sample j is due at j·16.5 ms: the first 1 ms tick at or after it.
    expected = [math.ceil(j * P.period / 0.001 - 1e-9) for j in range(len(ticks))]
    assert ticks == expected
    assert len(ticks) == math.ceil(1.0 / P.period)
    assert hold.value == ticks[-1]


def test_sample_and_hold_late_caller_gets_one_sample() -> None:
    hold: SampleHold[str] = SampleHold(0.0165)
    assert hold.value is None
    assert hold.due(0.0)
    hold.hold(0.0, "a")
    assert not hold.due(0.016)
    assert hold.due(0.1)
    hold.hold(0.1, "b")
    assert hold.next_time == pytest.approx(7 * 0.0165)
    assert not hold.due(0.115)
    assert hold.value == "b"
    with pytest.raises(ValueError, match="period"):
        SampleHold(0.0)
