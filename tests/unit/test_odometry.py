"""Odometry: straight and circular wheel-angle histories give the closed-form pose."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.config import Config
from services.controller.odometry import OdomParams, OdomState, odom_step

P = OdomParams.from_config(Config())
DT = 0.001
QUANT = P.wheel_radius / P.counts_per_rad  # m of travel per count


def drive(theta_l: np.ndarray, theta_r: np.ndarray, state: OdomState) -> OdomState:
    """Feed the counts of wheel-angle histories (steps, B) through odom_step."""
    for k in range(theta_l.shape[0]):
        c = np.stack([theta_l[k], theta_r[k]], axis=1) * P.counts_per_rad
        state = odom_step(P, state, np.round(c).astype(np.int64), DT)
    return state


def test_first_call_only_records() -> None:
    s = odom_step(P, OdomState.start(1, 1.0, 2.0, 0.5), np.array([[5000, -7000]]), DT)
    assert (s.x[0], s.y[0], s.phi[0], s.v[0]) == (1.0, 2.0, 0.5, 0.0)
    assert s.last_counts.tolist() == [[5000, -7000]]


def test_start_takes_one_pose_per_robot() -> None:
    s = OdomState.start(2, np.array([1.0, 2.0]), 0.5, np.array([0.0, 0.1]))
    assert s.x.tolist() == [1.0, 2.0]
    assert s.y.tolist() == [0.5, 0.5]
    assert s.phi.tolist() == [0.0, 0.1]


def test_straight_line() -> None:
    speed = 0.8  # m/s
    t = np.arange(2001) * DT
    theta = (speed * t / P.wheel_radius)[:, None]
    s = drive(theta + 3.0, theta + 3.0, OdomState.start(1, 0.0, 0.0, 0.3))
    dist = speed * t[-1]
    assert s.x[0] == pytest.approx(dist * math.cos(0.3), abs=2 * QUANT)
    assert s.y[0] == pytest.approx(dist * math.sin(0.3), abs=2 * QUANT)
    assert s.phi[0] == pytest.approx(0.3, abs=1e-12)
    assert s.v[0] == pytest.approx(speed, abs=QUANT / DT)


def test_circle() -> None:
    # v = 0.5 m/s, ω = 1.2 rad/s (CCW): a circle of radius v/ω about (0, v/ω) from the origin.
    v, w = 0.5, 1.2
    t = np.arange(6001) * DT
    wl = (v - P.half_track * w) / P.wheel_radius
    wr = (v + P.half_track * w) / P.wheel_radius
    s = drive((wl * t)[:, None], (wr * t)[:, None], OdomState.start(1))
    T = t[-1]
    r = v / w
    tol = 3 * QUANT * (1 + 1 / P.half_track)  # a count of heading error, carried over the arc
    assert s.phi[0] == pytest.approx(w * T, abs=QUANT / P.half_track)
    assert s.x[0] == pytest.approx(r * math.sin(w * T), abs=tol)
    assert s.y[0] == pytest.approx(r * (1 - math.cos(w * T)), abs=tol)
    assert s.omega[0] == pytest.approx(w, abs=QUANT / (P.half_track * DT))


def test_spin_on_the_spot_and_batch() -> None:
    t = np.arange(1001) * DT
    spin = (0.3 * t / P.wheel_radius)[:, None]
    both = drive(np.hstack([-spin, spin]), np.hstack([spin, spin]), OdomState.start(2))
    assert both.x[0] == pytest.approx(0.0, abs=1e-12)
    assert both.phi[0] == pytest.approx(0.3 * t[-1] / P.half_track, abs=QUANT / P.half_track)
    single = drive(spin, spin, OdomState.start(1))
    np.testing.assert_array_equal(both.x[1:], single.x)
    np.testing.assert_array_equal(both.phi[1:], single.phi)
