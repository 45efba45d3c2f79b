"""Plant: Eq. (1)-(2) with friction against closed forms; saturation, encoders, brake, contact."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from schemas.config import Config
from schemas.course import Pose
from services.simulator.plant import (
    PlantParams,
    PlantState,
    encoder_counts,
    plant_step,
    wheel_speeds,
)
from services.simulator.walls import Walls

DT = 0.001
CFG = Config()
WITH_WHEELS = PlantParams.from_config(CFG)
# The body circle's contact in closed form: the tests below but the wheel ones take it alone.
P = dataclasses.replace(WITH_WHEELS, wheel_circle=0.0)
FAR = Walls.from_segments(np.array([[[100.0, -1.0], [100.0, 1.0]]]))  # nothing nearby
WALL_X1 = Walls.from_segments(np.array([[[1.0, -5.0], [1.0, 5.0]]]))  # wall across x = 1
WALL_Y = Walls.from_segments(np.array([[[-5.0, 0.5], [50.0, 0.5]]]))  # wall along y = 0.5


def run(
    p: PlantParams,
    s: PlantState,
    torque: np.ndarray,
    steps: int,
    walls: Walls = FAR,
    brake: bool = False,
) -> list[PlantState]:
    out = []
    for _ in range(steps):
        s = plant_step(p, s, torque, np.full(s.batch, brake), walls, DT)
        out.append(s)
    return out


def moving(
    p: PlantParams, v: float, omega: float = 0.0, pose: tuple[float, ...] = (0, 0, 0)
) -> PlantState:
    s = PlantState.at(np.array([pose], dtype=float))
    return dataclasses.replace(s, v=np.array([v]), omega=np.array([omega]))


def test_params_use_the_real_mass() -> None:
    assert P.mass == pytest.approx(CFG.plant.robot_mass + CFG.object.mass)
    assert P.counts_per_rad == pytest.approx(4 * 500 * CFG.plant.gear_ratio / (2 * math.pi))


def test_equal_torques_give_the_first_order_speed_response() -> None:
    tau = 0.3
    s = run(P, PlantState.at([Pose(x=0, y=0)]), np.array([[tau, tau]]), 1500)
    force = 2 * tau / P.wheel_radius
    t = DT * np.arange(1, 1501)
    expected = force / P.friction_v * (1 - np.exp(-P.friction_v * t / P.mass))
    np.testing.assert_allclose([x.v[0] for x in s], expected, rtol=1e-9)
    np.testing.assert_allclose([x.omega[0] for x in s], 0.0, atol=1e-15)
    np.testing.assert_allclose([x.accel[0] for x in s[1:]], np.diff(expected) / DT, rtol=1e-6)
    # Straight along +x: distance = ∫ v dt (trapezoid of the exact samples, error O(dt²)).
    dist = (
        force
        / P.friction_v
        * (t[-1] - P.mass / P.friction_v * (1 - math.exp(-P.friction_v * t[-1] / P.mass)))
    )
    assert s[-1].x[0] == pytest.approx(dist, rel=1e-6)
    assert s[-1].y[0] == 0.0


def test_opposite_torques_give_the_first_order_turn_rate() -> None:
    tau = 0.2
    s = run(P, PlantState.at([Pose(x=0, y=0)]), np.array([[-tau, tau]]), 800)
    moment = 2 * P.half_track * tau / P.wheel_radius
    t = DT * np.arange(1, 801)
    expected = moment / P.friction_phi * (1 - np.exp(-P.friction_phi * t / P.inertia))
    np.testing.assert_allclose([x.omega[0] for x in s], expected, rtol=1e-9)
    np.testing.assert_allclose([x.v[0] for x in s], 0.0, atol=1e-15)
    assert s[-1].x[0] == 0.0


def test_torques_saturate_at_the_motor_limit_and_garbage_is_zero() -> None:
    s0 = PlantState.at(np.zeros((5, 3)))
    torque = np.array(
        [[50.0, 50.0], [P.torque_limit] * 2, [-9.0, 3.0], [np.nan, np.inf], [0.0, 0.0]]
    )
    s = run(P, s0, torque, 10)[-1]
    assert s.v[0] == s.v[1]
    assert s.v[0] > 0
    ref = run(P, PlantState.at(np.zeros((1, 3))), np.array([[-P.torque_limit, 3.0]]), 10)[-1]
    assert s.v[2] == ref.v[0]
    assert s.omega[2] == ref.omega[0]
    assert s.v[3] == s.v[4] == 0.0
    assert s.omega[3] == 0.0
    for f in dataclasses.fields(s):
        val = getattr(s, f.name)
        assert np.all(np.isfinite(val)), f.name


def test_encoders_count_wheel_angle_times_counts_per_rad() -> None:
    p = dataclasses.replace(P, friction_v=0.0, friction_phi=0.0)
    v0, w0, steps = 0.4, 0.0, 500
    s = run(p, moving(p, v0), np.zeros((1, 2)), steps)[-1]
    angle = v0 * steps * DT / p.wheel_radius
    np.testing.assert_allclose(s.wheel, [[angle, angle]], rtol=1e-12)
    assert encoder_counts(p, s).tolist() == [[math.floor(angle * p.counts_per_rad)] * 2]
    # Spinning on the spot: the wheels turn opposite ways, floor (not truncation) below zero.
    w0 = 1.3
    s = run(p, moving(p, 0.0, w0), np.zeros((1, 2)), steps)[-1]
    angle = p.half_track * w0 * steps * DT / p.wheel_radius
    np.testing.assert_allclose(s.wheel, [[-angle, angle]], rtol=1e-12)
    counts = encoder_counts(p, s)[0]
    assert counts[1] == math.floor(angle * p.counts_per_rad)
    assert counts[0] == math.floor(-angle * p.counts_per_rad)
    assert counts.dtype == np.int64


def test_watchdog_brake_stops_without_reversing() -> None:
    v0 = 1.0
    s = run(P, moving(P, v0), np.array([[1.0, 1.0]]), 1000, brake=True)
    v = np.array([x.v[0] for x in s])
    assert np.all(np.diff(v) <= 0.0)
    assert np.all(v >= 0.0)
    assert v[-1] == 0.0
    # Both wheels brake: M v̇ = −2 τ_b / R_w − f v until v = 0.
    f, force = P.friction_v, 2 * P.brake_torque / P.wheel_radius
    t_stop = P.mass / f * math.log(1 + f * v0 / force)
    stopped_at = DT * (np.argmax(v == 0.0) + 1)
    assert stopped_at == pytest.approx(t_stop, abs=1.5 * DT)
    wheel = np.array([x.wheel[0] for x in s])
    assert np.all(np.diff(wheel, axis=0) >= 0.0)
    # A turning robot: neither wheel's rotation reverses and ω stops at 0.
    s2 = run(P, moving(P, 0.1, 3.0), np.array([[1.0, -1.0]]), 1000, brake=True)
    ws = np.array([wheel_speeds(P, x.v, x.omega)[0] for x in s2])
    assert np.all(ws[:, 0] <= 1e-12)
    assert np.all(ws[:, 1] >= -1e-12)
    assert s2[-1].omega[0] == 0.0
    assert s2[-1].v[0] == 0.0


def test_head_on_into_a_wall_stops_at_the_surface_with_a_spike() -> None:
    s = run(P, PlantState.at([Pose(x=0.0, y=0.0)]), np.full((1, 2), P.torque_limit), 600, WALL_X1)
    clear = np.array([x.clearance[0] for x in s])
    assert clear.min() >= -1e-9
    hit = int(np.argmax([x.contact[0] for x in s]))
    before, at = s[hit - 1], s[hit]
    assert before.v[0] > 0.5
    assert at.v[0] == 0.0
    assert at.accel[0] == pytest.approx(-before.v[0] / DT)
    assert at.accel[0] < -500.0
    assert at.x[0] == pytest.approx(1.0 - P.body_radius, abs=1e-12)
    # Pressed against the wall under full torque it stays there, stalled, in contact.
    assert all(x.contact[0] and x.v[0] == 0.0 for x in s[hit:])
    assert all(x.clearance[0] <= 0.0 for x in s[hit:])
    assert s[-1].x[0] == pytest.approx(1.0 - P.body_radius, abs=1e-9)
    assert not s[hit - 1].contact[0]


def test_glancing_contact_keeps_the_tangential_motion() -> None:
    p = dataclasses.replace(P, friction_v=0.0, friction_phi=0.0)
    angle = math.radians(10.0)
    v0 = 0.5
    s0 = moving(p, v0, 0.0, (0.0, 0.5 - p.body_radius - 1e-5, angle))
    s = run(p, s0, np.zeros((1, 2)), 1, WALL_Y)[0]
    assert s.contact[0]
    assert s.v[0] == pytest.approx(v0 * (1 - math.sin(angle) ** 2), rel=1e-12)
    assert s.clearance[0] >= -1e-9
    # Driven on, it slides along the wall: x keeps growing, it never enters the wall.
    after = run(p, s, np.full((1, 2), 0.3), 300, WALL_Y)
    xs = np.array([x.x[0] for x in after])
    assert np.all(np.diff(xs) > 0.0)
    assert xs[-1] - s.x[0] > 0.03
    assert min(x.clearance[0] for x in after) >= -1e-9
    assert np.allclose([x.y[0] for x in after], 0.5 - p.body_radius, atol=1e-9)


def test_corner_of_two_walls_is_never_entered() -> None:
    corner = Walls.from_segments(np.array([[[1.0, -2.0], [1.0, 1.0]], [[-2.0, 1.0], [1.0, 1.0]]]))
    s0 = PlantState.at(np.array([[0.0, 0.0, math.radians(45.0)]]), corner, P.body_radius)
    s = run(P, s0, np.full((1, 2), P.torque_limit), 1500, corner)
    assert min(x.clearance[0] for x in s) >= -1e-9
    assert s[-1].contact[0]
    # Pinned in the corner: each step's speed gain (a·dt) is projected out again, so what is
    # left of v is of the order of a·dt, and the body does not move.
    assert abs(s[-1].v[0]) < 2 * P.torque_limit * 2 / P.wheel_radius / P.mass * DT
    np.testing.assert_allclose([s[-1].x[0], s[-1].y[0]], 1.0 - P.body_radius, atol=1e-5)


def test_a_batch_step_equals_single_steps() -> None:
    poses = np.array([[0.0, 0.0, 0.0], [0.5, 0.2, 1.0], [0.7, -0.1, -0.3], [0.2, 0.3, 2.0]])
    torque = np.array([[1.2, 1.2], [0.4, -0.2], [0.9, 1.1], [np.nan, 0.5]])
    brake = np.array([False, False, True, False])
    batch = PlantState.at(poses, WALL_X1, P.body_radius)
    singles = [PlantState.at(poses[i : i + 1], WALL_X1, P.body_radius) for i in range(4)]
    for k in range(400):
        br = brake & (k > 100)
        batch = plant_step(P, batch, torque, br, WALL_X1, DT)
        singles = [
            plant_step(P, singles[i], torque[i : i + 1], br[i : i + 1], WALL_X1, DT)
            for i in range(4)
        ]
    assert batch.contact.any()
    for f in dataclasses.fields(batch):
        joined = np.concatenate([getattr(x, f.name) for x in singles])
        np.testing.assert_array_equal(getattr(batch, f.name), joined, err_msg=f.name)


def test_bad_dt_is_refused() -> None:
    with pytest.raises(ValueError, match="dt"):
        plant_step(P, PlantState.at(np.zeros((1, 3))), np.zeros((1, 2)), [False], FAR, 0.0)


def test_a_wheel_touching_a_wall_is_contact_while_the_body_circle_is_clear() -> None:
    """Side on to a wall along y = 0.5: the left tyre's circle (radius hypot(R_w, w/2) at
    +L) reaches it at y = 0.5 - L - r_w while the body circle is 4 cm clear; driven sideways
    it is stopped there, not at the body's 0.5 - R."""
    wp = dataclasses.replace(WITH_WHEELS, friction_v=0.0, friction_phi=0.0)
    r_w = CFG.robot.wheel_circle
    assert r_w == pytest.approx(math.hypot(CFG.robot.wheel_radius, CFG.robot.wheel_width / 2))
    y_touch = 0.5 - wp.half_track - r_w
    s0 = PlantState.at(np.array([[0.0, y_touch - 1e-4, 0.0]]), WALL_Y, params=wp)
    assert s0.clearance[0] == pytest.approx(1e-4, abs=1e-12)  # the wheel, not the body
    assert 0.5 - (y_touch - 1e-4) - wp.body_radius > 0.05  # the body circle is far
    # Heading +y (turned a quarter left) the wheels lie along x: the body leads, 0.5 - R.
    turned = PlantState.at(np.array([[0.0, 0.0, math.pi / 2]]), WALL_Y, params=wp)
    assert turned.clearance[0] == pytest.approx(0.5 - wp.body_radius)
    # Driving along the wall while drifting into it: a side-on robot cannot move sideways
    # by itself, so push it with its heading 10° into the wall.
    angle = math.radians(10.0)
    s1 = moving(wp, 0.5, 0.0, (0.0, y_touch - 1e-4, angle))
    after = run(wp, s1, np.zeros((1, 2)), 200, WALL_Y)
    assert any(x.contact[0] for x in after)
    assert min(x.clearance[0] for x in after) >= -1e-9
    left_wheel_y = [x.y[0] + wp.half_track * math.cos(x.phi[0]) for x in after]
    assert max(left_wheel_y) <= 0.5 - r_w + 1e-9


def test_footprint_body_alone_is_the_papers_circle() -> None:
    from schemas.config import RobotParams

    body = PlantParams.from_config(Config(robot=RobotParams(footprint="body")))
    assert body.wheel_circle == 0.0
    s0 = PlantState.at(np.array([[0.0, 0.25, 0.0]]), WALL_Y, params=body)
    assert s0.clearance[0] == pytest.approx(0.25 - body.body_radius)
