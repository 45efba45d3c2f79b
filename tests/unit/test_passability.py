"""Passability: the Eq. (4) brake and the free width along a course's centreline, per condition."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from schemas.config import Config, ReferenceParams
from schemas.course import Course, load_course
from schemas.errors import CourseError
from schemas.messages import CONDITIONS
from services.controller.passability import (
    USABLE_SPEED,
    course_profile,
    needed_width,
    passability,
    refuse,
)
from services.controller.reference import RefParams, RefState, condition_modes, reference_step

DOCS = Path(__file__).resolve().parents[2] / "docs" / "courses"
NARROW = sorted(DOCS.glob("*.yaml"))


def course_file(name: str) -> Course:
    return load_course(DOCS / f"{name}.yaml")


def closed_form_brake(cfg: Config, h: float) -> float:
    """β Σ d^(-1/n) of the front sensors centred between walls at ±h: a sensor on the body
    at θ from ahead looks along a ray at θ, d = (h − R sin θ)/sin θ, counted if in range."""
    r, radius = cfg.reference, cfg.robot.body_radius
    total = 0.0
    for psi in r.sensor_angles_deg:
        theta = math.radians(90.0 - psi)
        d = (h - radius * math.sin(theta)) / math.sin(theta)
        if d <= cfg.sensors.range_max:
            total += 2 * max(d, cfg.sensors.range_min) ** (-1.0 / r.n)  # left and right
    return r.beta * total


def straight(width: float, back: float = -0.5, end: float = 4.0, goal: float = 3.5) -> Course:
    """A straight corridor `width` wide along +x, back wall at x = `back`, walls to `end`."""
    h = width / 2
    return Course(
        name=f"straight-{width}",
        walls=[[(back, h), (end, h)], [(back, -h), (end, -h)], [(back, -h), (back, h)]],
        start={"x": 0.0, "y": 0.0},
        goal=((goal, -h), (goal, h)),
        centreline=[(0.0, 0.0), (end, 0.0)],
    )


@pytest.mark.parametrize("condition", ["a2", "a3"])
def test_corridor_060_cannot_move_in_a2_a3_from_the_start(cfg: Config, condition: str) -> None:
    v = passability(cfg, course_file("corridor-060"), condition)  # type: ignore[arg-type]
    expected = closed_form_brake(cfg, 0.30)
    assert 26.0 < expected < 29.0  # ≈ 27 N: both 50° sensors at 28 cm
    assert not v.passable
    assert v.reason == "cannot move"
    assert (v.place.s, v.place.x, v.place.y) == (0.0, 0.0, 0.0)
    assert v.brake == pytest.approx(expected, rel=1e-9)
    assert v.drive == pytest.approx(2 * cfg.reference.stick_force) == 16.0
    assert v.brake > v.drive
    assert v.speed == 0.0
    assert "cannot move at s = 0.00 m" in v.describe()
    assert f"{expected:.2f} N >= full-stick drive 16.00 N" in v.describe()


def test_the_brake_is_the_reference_models_and_it_holds_the_robot(cfg: Config) -> None:
    """The profile's brake is reference_step's Eq. (4) term, and at rest full sticks do not
    move the robot in a2 where it refuses."""
    prof = course_profile(cfg, course_file("corridor-060"))
    p = RefParams.from_config(cfg)
    modes = condition_modes(["a2"])
    ranges = prof.ranges[:1]
    ones = np.ones(1)
    _, moving = reference_step(
        p, modes, RefState(np.full(1, 0.5), np.zeros(1)), ones, ones, ranges, 1e-3
    )
    assert moving.brake[0] == pytest.approx(prof.brake[0], rel=1e-12)
    state = RefState.zeros(1)
    for _ in range(200):
        state, _ = reference_step(p, modes, state, ones, ones, ranges, cfg.timing.control_period)
    assert state.v[0] == 0.0


@pytest.mark.parametrize("name", ["corridor-050", "corridor-055"])
@pytest.mark.parametrize("condition", ["a2", "a3"])
def test_narrower_corridors_refuse_a2_a3(cfg: Config, name: str, condition: str) -> None:
    v = passability(cfg, course_file(name), condition)  # type: ignore[arg-type]
    assert not v.passable
    assert v.reason == "cannot move"
    h = float(name.split("-")[1]) / 200.0
    assert v.brake == pytest.approx(closed_form_brake(cfg, h), rel=1e-9)


@pytest.mark.parametrize("name", ["corridor", "obstacles", "switchback"])
@pytest.mark.parametrize("condition", CONDITIONS)
def test_shipped_courses_pass_every_condition(cfg: Config, name: str, condition: str) -> None:
    v = passability(cfg, load_course(name), condition)
    assert v.passable, v.describe()
    assert v.reason == ""
    assert v.speed >= USABLE_SPEED


@pytest.mark.parametrize("path", NARROW, ids=[p.stem for p in NARROW])
@pytest.mark.parametrize("condition", ["a1", "a4"])
def test_narrow_courses_pass_a1_and_a4(cfg: Config, path: Path, condition: str) -> None:
    v = passability(cfg, load_course(path), condition)  # type: ignore[arg-type]
    assert v.passable, v.describe()
    assert v.narrowest_width >= v.needed_width


def test_narrow_course_files_are_all_checked() -> None:
    assert {p.stem for p in NARROW} >= {
        "corridor-050",
        "corridor-055",
        "corridor-060",
        "corridor-065",
        "doorway-045",
        "narrowing",
    }


def test_doorway_gap_is_its_045_and_fits_a4(cfg: Config) -> None:
    v = passability(cfg, course_file("doorway-045"), "a4")
    assert v.narrowest_width == pytest.approx(0.45, abs=1e-9)
    assert 3.0 <= v.narrowest.x <= 3.1
    assert v.narrowest.y == pytest.approx(0.0)
    need = 2 * max(cfg.robot.half_width, cfg.robot.side_reach + cfg.reference.governor_side_margin)
    assert v.needed_width == pytest.approx(need)
    assert v.narrowest_width >= need
    assert needed_width(cfg, "a1") == pytest.approx(2 * cfg.robot.half_width)


def test_a1_and_a4_refuse_what_the_outline_does_not_fit(cfg: Config) -> None:
    a1_need, a4_need = needed_width(cfg, "a1"), needed_width(cfg, "a4")
    assert a1_need < a4_need
    between = straight((a1_need + a4_need) / 2)
    assert passability(cfg, between, "a1").passable
    v = passability(cfg, between, "a4")
    assert not v.passable
    assert v.reason == "too narrow for the outline"
    assert v.free_width == pytest.approx((a1_need + a4_need) / 2)
    tight = passability(cfg, straight(a1_need - 0.01), "a1")
    assert not tight.passable
    assert tight.reason == "too narrow for the outline"
    assert f"free width {a1_need - 0.01:.3f} m < {a1_need:.3f} m" in tight.describe()


def test_a_full_stick_speed_below_usable_is_refused() -> None:
    # β so that the brake in a 0.6 m corridor leaves half the usable speed.
    ref = Config()
    target = ref.reference.stick_force * 2 - ref.reference.c_v * USABLE_SPEED / 2
    beta = ref.reference.beta * target / closed_form_brake(ref, 0.30)
    cfg = Config(reference=ReferenceParams(beta=beta))
    v = passability(cfg, course_file("corridor-060"), "a2")
    assert not v.passable
    assert v.reason == "cannot pass at a usable speed"
    assert v.brake == pytest.approx(target)
    assert v.speed == pytest.approx(USABLE_SPEED / 2)


def test_a1_has_no_brake_and_a4_reports_eq4_without_judging_by_it(cfg: Config) -> None:
    course = course_file("corridor-060")
    a1 = passability(cfg, course, "a1")
    assert a1.brake == 0.0
    assert a1.peak_brake == 0.0
    assert a1.speed == pytest.approx(2 * cfg.reference.stick_force / cfg.reference.c_v)
    a4 = passability(cfg, course, "a4")
    assert a4.passable
    assert a4.peak_brake == pytest.approx(closed_form_brake(cfg, 0.30), rel=1e-6)
    assert "a4 does not brake by it" in a4.describe()


def test_walls_behind_the_start_and_past_the_goal_do_not_count(cfg: Config) -> None:
    # The back wall 0.15 m behind the centre, and the corridor closed 0.1 m past the goal.
    course = Course(
        name="closed",
        walls=[
            [(-0.15, 0.35), (3.6, 0.35), (3.6, -0.35), (-0.15, -0.35), (-0.15, 0.35)],
        ],
        start={"x": 0.0, "y": 0.0},
        goal=((3.5, -0.35), (3.5, 0.35)),
        centreline=[(0.0, 0.0), (4.0, 0.0)],
    )
    prof = course_profile(cfg, course)
    assert prof.s[-1] == pytest.approx(3.5)  # sampling stops at the goal line
    assert float(prof.free_width.min()) == pytest.approx(0.7)
    assert np.all(np.diff(prof.s) <= 0.02 + 1e-12)


def test_the_heading_is_the_legs_on_a_straight_and_turns_into_a_bend(cfg: Config) -> None:
    prof = course_profile(cfg, load_course("corridor"))
    assert prof.heading[0] == 0.0
    at_vertex = int(np.argmin(np.abs(prof.s - 3.0)))
    assert 0.0 < prof.heading[at_vertex] <= math.pi / 2
    assert prof.s[-1] == pytest.approx(8.0)  # 3 + 2 + 3 m to the goal line at x = 6


def test_refuse_names_the_file_the_place_and_force(cfg: Config) -> None:
    course = course_file("corridor-060")
    with pytest.raises(CourseError) as err:
        refuse(cfg, course, ["a1", "a2", "a3"], "docs/courses/corridor-060.yaml")
    text = str(err.value)
    assert text.startswith("docs/courses/corridor-060.yaml: ")
    assert "a2, a3 cannot pass course" in text
    assert "s = 0.00 m" in text
    assert "--force" in text
    assert "a1:" not in text
    forced = refuse(cfg, course, ["a2"], "x", force=True)
    assert not forced[0].passable
    assert [v.passable for v in refuse(cfg, course, ["a1", "a4"], "x")] == [True, True]


@pytest.mark.parametrize("beta", [0.0, 1.0, 10.0, 100.0])
@pytest.mark.parametrize("angles", [(40.0, 70.0), (10.0, 80.0)])
def test_a_sweep_point_gives_a_verdict_and_raises_nothing(
    beta: float, angles: tuple[float, ...]
) -> None:
    cfg = Config(reference=ReferenceParams(beta=beta, sensor_angles_deg=angles))
    for condition in CONDITIONS:
        v = passability(cfg, course_file("narrowing"), condition)
        assert v.condition == condition
        assert math.isfinite(v.brake)
        assert v.speed >= 0.0
    if beta == 0.0:
        assert passability(cfg, course_file("narrowing"), "a2").passable
