"""Walls: clearance, nearest point and normal against closed forms; culling drops nothing."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas.course import SHIPPED, load_course, point_segment_distance
from schemas.errors import CourseError
from services.simulator.walls import Walls

R = 0.11
BOX = [(1.0, 1.0), (2.0, 1.0), (2.0, 1.5), (1.0, 1.5)]
SHIPPED_WALLS = {name: Walls.from_course(load_course(name)) for name in SHIPPED}


def box_walls() -> Walls:
    """A wall along y = 0 from x = -1 to 3 and a closed box obstacle above it."""
    segs = [[(-1.0, 0.0), (3.0, 0.0)]]
    segs += [[BOX[i], BOX[(i + 1) % 4]] for i in range(4)]
    return Walls.from_segments(np.array(segs), [BOX])


def test_clearance_to_a_wall_and_past_its_end() -> None:
    w = box_walls()
    x = np.array([0.0, 4.0, 0.5])
    y = np.array([0.5, 0.3, -0.2])
    c = w.contact(x, y, R)
    # Above the wall, beyond its end (distance to the end point), below the wall.
    np.testing.assert_allclose(c.clearance, [0.5 - R, np.hypot(1.0, 0.3) - R, 0.2 - R])
    np.testing.assert_allclose(c.point, [[0.0, 0.0], [3.0, 0.0], [0.5, 0.0]])
    np.testing.assert_allclose(c.normal[0], [0.0, 1.0])
    np.testing.assert_allclose(c.normal[1], np.array([1.0, 0.3]) / np.hypot(1.0, 0.3))
    np.testing.assert_allclose(c.normal[2], [0.0, -1.0])


def test_overlap_is_negative_and_the_normal_leads_out() -> None:
    w = box_walls()
    c = w.contact(np.array([0.0]), np.array([0.05]), R)
    np.testing.assert_allclose(c.clearance, [0.05 - R])
    moved = w.clearance(
        np.array([0.0 - c.clearance[0] * c.normal[0, 0]]),
        np.array([0.05 - c.clearance[0] * c.normal[0, 1]]),
        R,
    )
    np.testing.assert_allclose(moved, [0.0], atol=1e-12)


def test_centre_inside_an_obstacle() -> None:
    w = box_walls()
    # 0.1 m inside the box's bottom edge (y = 1.0), far from the other edges.
    c = w.contact(np.array([1.5]), np.array([1.1]), R)
    assert w.inside(np.array([1.5]), np.array([1.1]))[0]
    np.testing.assert_allclose(c.clearance, [-(0.1 + R)])
    np.testing.assert_allclose(c.normal, [[0.0, -1.0]])  # out through the nearest edge
    x = 1.5 - c.clearance[0] * c.normal[0, 0]
    y = 1.1 - c.clearance[0] * c.normal[0, 1]
    np.testing.assert_allclose(w.clearance(np.array([x]), np.array([y]), R), [0.0], atol=1e-12)


def test_centre_on_a_segment_has_a_unit_normal() -> None:
    c = box_walls().contact(np.array([0.5]), np.array([0.0]), R)
    np.testing.assert_allclose(np.linalg.norm(c.normal, axis=1), [1.0])
    np.testing.assert_allclose(c.clearance, [-R])


@pytest.mark.parametrize("name", SHIPPED)
def test_matches_course_clearance_outside_obstacles(name: str) -> None:
    course = load_course(name)
    w = Walls.from_course(course)
    rng = np.random.default_rng(1)
    x = rng.uniform(-0.4, 6.9, 300)
    y = rng.uniform(-0.5, 2.3, 300)
    out = ~w.inside(x, y)
    got = w.clearance(x, y, R)
    for xi, yi, gi, oi in zip(x, y, got, out, strict=True):
        if oi:
            assert gi == pytest.approx(course.clearance(xi, yi, R), abs=1e-12)
        else:
            edges = course.segments[w.is_edge]
            d = point_segment_distance(np.array([xi, yi]), edges).min()
            assert gi == pytest.approx(-(d + R), abs=1e-12)


def test_obstacle_course_inside_test() -> None:
    w = Walls.from_course(load_course("obstacles"))
    inside = w.inside(np.array([2.0, 3.8, 2.0, 0.0]), np.array([-0.3, 0.3, 0.3, 0.0]))
    assert inside.tolist() == [True, True, False, False]


def _brute_near(w: Walls, x: float, y: float, radius: float) -> set[int]:
    d = point_segment_distance(np.array([x, y]), np.stack([w.start, w.end], axis=1))
    return {int(i) for i in np.flatnonzero(d <= radius)}


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(SHIPPED),
    x=st.floats(-1.5, 8.0),
    y=st.floats(-1.5, 3.5),
    radius=st.sampled_from([0.05, 0.41, 1.0]),
)
def test_culling_keeps_every_segment_within_radius(
    name: str, x: float, y: float, radius: float
) -> None:
    w = SHIPPED_WALLS[name]
    idx, valid = w.near(np.array([x]), np.array([y]), radius)
    assert _brute_near(w, x, y, radius) <= {int(i) for i in idx[0][valid[0]]}


def test_culling_far_away_gives_nothing_and_grid_is_reused() -> None:
    w = Walls.from_course(load_course("corridor"))
    _, valid = w.near(np.array([100.0, 1.0]), np.array([100.0, 0.0]), 0.41)
    assert not valid[0].any()
    assert valid[1].any()
    assert w.grid(0.41) is w.grid(0.41)
    # The culled set is much smaller than the course somewhere in the middle of a straight.
    _, v = w.near(np.array([1.0]), np.array([0.0]), 0.41)
    assert v.sum() < w.count


def test_inside_an_obstacle_by_a_wall_leaves_through_the_obstacle() -> None:
    # A box whose bottom edge lies 0.02 m above a wall: a centre inside the box just above
    # the wall is nearer the wall, but the way out is the box's bottom edge.
    box = [(0.0, 0.02), (1.0, 0.02), (1.0, 1.0), (0.0, 1.0)]
    segs = [[(-1.0, 0.0), (2.0, 0.0)]] + [[box[i], box[(i + 1) % 4]] for i in range(4)]
    w = Walls.from_segments(np.array(segs), [box])
    c = w.contact(np.array([0.5]), np.array([0.025]), R)
    np.testing.assert_allclose(c.clearance, [-(0.005 + R)])
    np.testing.assert_allclose(c.normal, [[0.0, -1.0]], atol=1e-12)
    np.testing.assert_allclose(c.point, [[0.5, 0.02]])


def test_bad_segments_are_refused() -> None:
    with pytest.raises(CourseError, match="walls"):
        Walls.from_segments(np.zeros((0, 2, 2)))
    with pytest.raises(CourseError, match=r"segments\.1"):
        Walls.from_segments(np.array([[[0, 0], [1, 0]], [[2, 2], [2, 2]]]))
    with pytest.raises(CourseError, match="obstacle edge"):
        Walls.from_segments(np.array([[[0, 0], [1, 0]]]), [BOX])
