"""Eq. (15) guard: a course's corridor half width, and configurations refused unless forced."""

from __future__ import annotations

import math

import pytest

from schemas.config import Config, ReferenceParams
from schemas.course import Course, load_course
from schemas.errors import ConfigError, CourseError
from services.controller.guard import check_eq15, corridor_half_width, top_speed


def straight(d: float, angle: float = 0.0, offset: float = 0.0, length: float = 4.0) -> Course:
    """Walls at ±d about a centreline `offset` off the middle, rotated by `angle` (rad)."""
    c, s = math.cos(angle), math.sin(angle)

    def rot(x: float, y: float) -> tuple[float, float]:
        return (c * x - s * y, s * x + c * y)

    return Course(
        name=f"straight-{d}",
        walls=[
            [rot(-0.5, d), rot(length, d)],
            [rot(-0.5, -d), rot(length, -d)],
        ],
        start={"x": 0.0, "y": 0.0},
        goal=(rot(length - 0.5, -d), rot(length - 0.5, d)),
        centreline=[rot(0.0, offset), rot(length, offset)],
    )


def cfg_with(c_phi: float, angles: tuple[float, ...] = (40.0, 70.0)) -> Config:
    return Config(reference=ReferenceParams(c_phi=c_phi, sensor_angles_deg=angles))


def eq15_threshold(cfg: Config, d: float, v0: float) -> float:
    """Least C_φ of Eq. (15): max over ψ of I v0 cos ψ / (D sin ψ)."""
    inertia = cfg.robot.inertia
    return max(
        inertia * v0 * math.cos(math.radians(p)) / (d * math.sin(math.radians(p)))
        for p in cfg.reference.sensor_angles_deg
    )


@pytest.mark.parametrize("d", [0.2, 0.35, 0.6])
@pytest.mark.parametrize("angle", [0.0, 0.7, -2.0])
def test_half_width_of_a_straight_corridor_is_d(d: float, angle: float) -> None:
    assert corridor_half_width(straight(d, angle)) == pytest.approx(d, abs=1e-9)


def test_half_width_does_not_depend_on_where_the_centreline_runs() -> None:
    assert corridor_half_width(straight(0.35, 0.3, offset=0.2)) == pytest.approx(0.35)


def test_half_width_is_the_narrowest_place() -> None:
    # A 0.1 m bump on the left wall between x = 1 and 2: the corridor is 0.6 m wide there.
    course = Course(
        name="bump",
        walls=[
            [(-0.5, 0.35), (1.0, 0.35), (1.0, 0.25), (2.0, 0.25), (2.0, 0.35), (4.0, 0.35)],
            [(-0.5, -0.35), (4.0, -0.35)],
        ],
        start={"x": 0.0, "y": 0.0},
        goal=((3.5, -0.35), (3.5, 0.35)),
        centreline=[(0.0, 0.0), (4.0, 0.0)],
    )
    assert corridor_half_width(course) == pytest.approx(0.30)


def test_shipped_courses() -> None:
    assert corridor_half_width(load_course("corridor")) == pytest.approx(0.35)
    # 0.66 m beside each box, crossed on a slant by the weaving centreline.
    d = corridor_half_width(load_course("obstacles"))
    assert 0.33 <= d < 0.36
    for name in ("corridor", "obstacles"):
        assert check_eq15(Config(), load_course(name)).ok


def test_open_on_one_side_is_no_corridor() -> None:
    course = Course(
        name="wall",
        walls=[[(-0.5, 0.35), (4.0, 0.35)]],
        start={"x": 0.0, "y": 0.0},
        goal=((3.5, -0.35), (3.5, 0.35)),
        centreline=[(0.0, 0.0), (4.0, 0.0)],
    )
    assert math.isinf(corridor_half_width(course))
    check = check_eq15(cfg_with(0.001), course)
    assert check.ok
    assert check.report is None


def test_eq15_refused_just_below_its_threshold_and_accepted_just_above() -> None:
    course = straight(0.35)
    v0 = top_speed(Config())
    assert v0 == pytest.approx(1.6)  # 2·8 N / 10 N s/m
    threshold = eq15_threshold(Config(), 0.35, v0)
    with pytest.raises(ConfigError) as err:
        check_eq15(cfg_with(0.99 * threshold), course)
    assert err.value.field == "reference.c_phi"
    assert "ψ = 40 deg" in str(err.value)  # 70° still holds: only the flatter sensor fails
    assert "--force" in str(err.value)
    assert f"{threshold:.3g}" in str(err.value)
    ok = check_eq15(cfg_with(1.01 * threshold), course)
    assert ok.ok
    assert ok.report is not None
    assert ok.report.min_c_phi == pytest.approx(threshold)
    assert ok.half_width == pytest.approx(0.35)


def test_forced_check_reports_what_fails() -> None:
    course = straight(0.35)
    threshold = eq15_threshold(Config(), 0.35, 1.6)
    check = check_eq15(cfg_with(0.5 * threshold), course, force=True)
    assert not check.ok
    assert check.forced
    assert check.failing == (40.0,)


def test_slower_speed_moves_the_threshold() -> None:
    course = straight(0.35)
    c = 0.9 * eq15_threshold(Config(), 0.35, 1.6)
    with pytest.raises(ConfigError):
        check_eq15(cfg_with(c), course)
    assert check_eq15(cfg_with(c), course, speed=0.8).ok  # the threshold is linear in v0


def test_corridor_too_narrow_for_the_sensors_is_a_course_error() -> None:
    course = straight(0.05)  # D < R cos ψ: the walls would cut the body
    with pytest.raises(CourseError) as err:
        check_eq15(Config(), course)
    assert err.value.field == "walls"
    assert "0.050" in str(err.value)
    forced = check_eq15(Config(), course, force=True)
    assert not forced.ok
    assert forced.report is None
