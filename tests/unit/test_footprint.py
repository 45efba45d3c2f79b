"""Each wheel's outline against the walls, against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.config import Config
from services.analysis.footprint import polygon_segment_distance, wheel_corners

R = Config().robot
L, RW, W = R.half_track, R.wheel_radius, R.wheel_width


def wheels(x: float, y: float, phi: float) -> np.ndarray:
    return wheel_corners(np.array([x]), np.array([y]), np.array([phi]), L, RW, W)[0]


def dist(corners: np.ndarray, *segs: tuple[tuple[float, float], tuple[float, float]]) -> float:
    return float(polygon_segment_distance(corners[None], np.asarray(segs, dtype=float))[0])


def test_a_wall_beside_the_robot_is_that_far_from_the_outer_tyre_edge() -> None:
    left, right = wheels(0.0, 0.0, 0.0)
    wall = ((-1.0, L + W / 2 + 0.05), (1.0, L + W / 2 + 0.05))
    assert dist(left, wall) == pytest.approx(0.05)
    assert dist(right, wall) == pytest.approx(2 * L + 0.05)  # from its inner edge
    # The body circle is 0.18 + 0.05 - 0.11 = 0.12 m from it: a wheel nears a wall first.
    assert L + W / 2 + 0.05 - R.body_radius == pytest.approx(0.12)


def test_turned_a_quarter_the_wheels_lie_along_x() -> None:
    left, right = wheels(1.0, 2.0, math.pi / 2)
    wall = ((1.0 - L - W / 2 - 0.03, -5.0), (1.0 - L - W / 2 - 0.03, 5.0))  # x = const, left
    assert dist(left, wall) == pytest.approx(0.03)
    assert dist(right, wall) == pytest.approx(2 * L + 0.03)


def test_a_wheel_through_a_wall_is_at_zero_while_the_body_circle_is_clear() -> None:
    left, _ = wheels(0.0, 0.0, 0.0)
    wall = ((-1.0, L), (1.0, L))  # along the left axle's end
    assert dist(left, wall) == 0.0
    assert L - R.body_radius > 0.05  # the body circle 6 cm clear of that wall
    # A short segment wholly inside the tyre's outline counts as touching too.
    assert dist(left, ((-0.005, L), (0.005, L))) == 0.0


def test_a_wall_end_pointing_at_the_tyre_is_measured_from_its_end() -> None:
    left, _ = wheels(0.0, 0.0, 0.0)
    # A wall coming from ahead along y = L, ending 4 cm before the tyre's front.
    wall = ((RW + 0.04, L), (2.0, L))
    assert dist(left, wall) == pytest.approx(0.04)


def test_the_pruned_least_clearance_equals_every_pose_exactly() -> None:
    from schemas.course import load_course
    from services.analysis.footprint import least_wheel_clearances

    course = load_course("corridor")
    rng = np.random.default_rng(3)
    n = 3000
    x, y = rng.uniform(-0.3, 6.3, n), rng.uniform(-0.3, 2.3, n)
    phi = rng.uniform(-math.pi, math.pi, n)
    got = least_wheel_clearances(x, y, phi, course.segments, L, RW, W)
    corners = wheel_corners(x, y, phi, L, RW, W)
    want = [float(polygon_segment_distance(corners[:, w], course.segments).min()) for w in (0, 1)]
    assert got == pytest.approx(tuple(want), abs=0.0)
