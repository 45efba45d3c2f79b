"""Wheel servo: counts to speed, feed-forward of Eq. (1)-(2), anti-windup, limits, tracking."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas.config import Config
from services.controller.reference import (
    RefOutput,
    RefParams,
    RefState,
    condition_modes,
    reference_step,
)
from services.controller.servo import ServoParams, ServoState, feedforward_torque, servo_step

CFG = Config()
P = ServoParams.from_config(CFG)
DT = CFG.timing.control_period


def ref_of(wheel_l: float, wheel_r: float, v_dot: float = 0.0, omega_dot: float = 0.0) -> RefOutput:
    z = np.zeros(1)
    return RefOutput(
        u_l=z, u_r=z, v=z, omega=z, v_dot=np.array([v_dot]), omega_dot=np.array([omega_dot]),
        mass=z + 5.4, steer=z, brake=z, governor=z, d_l=z + math.nan, d_r=z + math.nan,
        wheel_l=np.array([wheel_l]), wheel_r=np.array([wheel_r]),
    )  # fmt: skip


def counts(cl: int, cr: int) -> np.ndarray:
    return np.array([[cl, cr]], dtype=np.int64)


def test_first_call_only_records_counts() -> None:
    s, tau = servo_step(P, ServoState.zeros(1), ref_of(10.0, 10.0, 2.0), counts(123, -45), DT)
    assert tau.tolist() == [[0.0, 0.0]]
    assert s.initialised.tolist() == [True]
    assert s.last_counts.tolist() == [[123, -45]]
    assert s.integral.tolist() == [[0.0, 0.0]]


def test_speed_from_count_differences() -> None:
    s, _ = servo_step(P, ServoState.zeros(1), ref_of(0, 0), counts(1000, 1000), DT)
    s, _ = servo_step(P, s, ref_of(0, 0), counts(1100, 900), DT)
    np.testing.assert_allclose(
        s.speed, [[100 / (P.counts_per_rad * DT), -100 / (P.counts_per_rad * DT)]]
    )


def test_feedforward_is_the_nominal_robot() -> None:
    tau = feedforward_torque(P, np.array([2.0]), np.array([3.0]))
    f_l, f_r = tau[0] / P.wheel_radius
    assert f_l + f_r == pytest.approx(P.mass0 * 2.0)  # Eq. (2)
    assert (f_r - f_l) * P.half_track == pytest.approx(P.inertia * 3.0)  # Eq. (1)
    pure = dataclasses.replace(P, kp=0.0, ki=0.0)
    s, _ = servo_step(pure, ServoState.zeros(1), ref_of(0, 0), counts(0, 0), DT)
    _, out = servo_step(pure, s, ref_of(5.0, -5.0, 2.0, 3.0), counts(7, 9), DT)
    np.testing.assert_allclose(out, tau)


def test_anti_windup() -> None:
    # A blocked wheel asked to turn: the output saturates, the integral must not wind up, so
    # the torque falls back as soon as the reference comes back to the wheel's speed.
    s, _ = servo_step(P, ServoState.zeros(1), ref_of(0, 0), counts(0, 0), DT)
    for _ in range(2000):
        s, tau = servo_step(P, s, ref_of(20.0, -20.0), counts(0, 0), DT)
        assert tau.tolist() == [[P.torque_limit, -P.torque_limit]]
    s, tau = servo_step(P, s, ref_of(0.0, 0.0), counts(0, 0), DT)
    assert np.abs(tau).max() < 0.05 * P.torque_limit
    assert np.abs(s.integral).max() <= 2 * P.torque_limit / P.ki


finite_or_not = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e3, 1e3))
big_int = st.integers(-(2**62), 2**62)


@settings(max_examples=300, deadline=None)
@given(
    refs=st.lists(st.tuples(finite_or_not, finite_or_not, finite_or_not, finite_or_not),
                  min_size=3, max_size=3),
    cnts=st.lists(st.tuples(big_int, big_int), min_size=3, max_size=3),
    dt=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(1e-6, 0.1)),
    kp=st.floats(0, 1e6),
    ki=st.floats(0, 1e6),
)  # fmt: skip
def test_torques_always_finite_and_limited(
    refs: list[tuple[float, float, float, float]],
    cnts: list[tuple[int, int]],
    dt: float,
    kp: float,
    ki: float,
) -> None:
    p = dataclasses.replace(P, kp=kp, ki=ki)
    s = ServoState.zeros(1)
    for (wl, wr, vd, wd), (cl, cr) in zip(refs, cnts, strict=True):
        s, tau = servo_step(p, s, ref_of(wl, wr, vd, wd), counts(cl, cr), dt)
        assert np.isfinite(tau).all()
        assert (np.abs(tau) <= p.torque_limit).all()
        assert np.isfinite(s.integral).all()


def test_tracks_the_reference_on_the_nominal_plant() -> None:
    """Closed loop: reference model -> servo -> Eq. (1)-(2) plant -> 500 PPR encoders."""
    cfg = CFG
    rp = RefParams.from_config(cfg)
    mass, inertia = cfg.plant_mass, cfg.plant.inertia
    a1 = condition_modes(["a1"])
    ref = RefState.zeros(1)
    servo = ServoState.zeros(1)
    v = w = 0.0
    wheel_angle = np.zeros(2)
    nothing = np.full((1, rp.layout.count), np.nan)
    worst = 0.0
    for k in range(3000):
        sl, sr = (0.9, 0.5) if k < 1500 else (-0.6, 0.2)
        ref, out = reference_step(rp, a1, ref, np.array([sl]), np.array([sr]), nothing, DT)
        c = np.floor(wheel_angle * P.counts_per_rad).astype(np.int64)[None]
        servo, tau = servo_step(P, servo, out, c, DT)
        f_l, f_r = tau[0] / P.wheel_radius
        v += DT * (f_l + f_r - cfg.plant.friction_v * v) / mass
        w += DT * ((f_r - f_l) * P.half_track - cfg.plant.friction_phi * w) / inertia
        wheel_angle += DT * np.array([v - P.half_track * w, v + P.half_track * w]) / P.wheel_radius
        if k > 200 and abs(k - 1500) > 200:
            worst = max(worst, abs(v - out.v[0]), P.half_track * abs(w - out.omega[0]))
    print(f"servo tracking: worst speed error {worst * 1000:.1f} mm/s away from transients")
    assert worst < 0.02
