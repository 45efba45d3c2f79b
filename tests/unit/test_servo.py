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
from services.controller.servo import (
    ServoParams,
    ServoState,
    feedforward_torque,
    nominal_wheel_accel,
    observer_gains,
    servo_step,
)
from services.simulator.carried_object import ObjectParams, ObjectState, object_step
from services.simulator.plant import (
    PlantParams,
    PlantState,
    encoder_counts,
    plant_step,
    wheel_speeds,
)
from services.simulator.walls import Walls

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


def test_observer_gains_put_a_triple_pole_at_the_bandwidth() -> None:
    # Predict-correct filter on [angle, speed, acceleration] in counts per period^k: the
    # estimate's error evolves by (I − l c) A with c the angle row of A.
    l1, l2, l3 = observer_gains(P.observer_bandwidth, DT)
    a = np.array([[1.0, 1.0, 0.5], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
    err = a - np.outer([l1, l2, l3], a[0])
    pole = math.exp(-P.observer_bandwidth * DT)
    np.testing.assert_allclose(np.poly(err), np.poly([pole] * 3), atol=1e-12)


def test_observed_speed_is_the_count_rate_without_the_quantisation() -> None:
    # A wheel turning at a constant 10.3 rad/s: 62.3 counts a period, so count differences
    # flip between 62 and 63 (±0.08 rad/s). The observer settles on the true speed.
    pure = dataclasses.replace(P, kp=0.0, ki=0.0)  # no torque: the nominal robot coasts
    w = 10.3
    s = ServoState.zeros(1)
    est, raw = [], []
    for k in range(600):
        angle = 0.123 + w * k * DT
        c = math.floor(angle * P.counts_per_rad)
        prev = s.last_counts[0, 0]
        s, _ = servo_step(pure, s, ref_of(0, 0), counts(c, -c - 1), DT)
        if k >= 300:
            est.append(s.speed[0])
            raw.append((c - prev) / (P.counts_per_rad * DT))
    e, r = np.array(est), np.array(raw)
    assert np.abs(e[:, 0] - w).max() < 0.005 * w
    assert np.abs(e[:, 1] + w).max() < 0.005 * w
    assert np.abs(r - w).max() > 0.05  # what a count difference would have been
    assert e[:, 0].std() < 0.1 * r.std()  # ~4 %
    np.testing.assert_allclose(s.disturbance, 0.0, atol=1.0)  # rad/s²: nothing unexplained


def test_feedforward_is_the_nominal_robot() -> None:
    tau = feedforward_torque(P, np.array([2.0]), np.array([3.0]))
    f_l, f_r = tau[0] / P.wheel_radius
    assert f_l + f_r == pytest.approx(P.mass0 * 2.0)  # Eq. (2)
    assert (f_r - f_l) * P.half_track == pytest.approx(P.inertia * 3.0)  # Eq. (1)
    pure = dataclasses.replace(P, kp=0.0, ki=0.0)
    s, _ = servo_step(pure, ServoState.zeros(1), ref_of(0, 0), counts(0, 0), DT)
    _, out = servo_step(pure, s, ref_of(5.0, -5.0, 2.0, 3.0), counts(7, 9), DT)
    np.testing.assert_allclose(out, tau)


def test_observer_model_is_the_feedforwards_robot() -> None:
    # The observer's nominal robot turns the feed-forward torque back into the reference's
    # wheel accelerations (Eq. 5 differentiated).
    v_dot, omega_dot = np.array([1.3, -0.2, 0.0]), np.array([0.7, 2.0, -5.0])
    acc = nominal_wheel_accel(P, feedforward_torque(P, v_dot, omega_dot))
    expected = np.stack([v_dot - P.half_track * omega_dot, v_dot + P.half_track * omega_dot], 1)
    np.testing.assert_allclose(acc, expected / P.wheel_radius, rtol=1e-12, atol=1e-9)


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


def test_servo_on_the_simulated_plant_follows_a3() -> None:
    """Reference (a3) -> servo -> the simulator's plant (5.4 kg, friction, torque limit,
    500 PPR encoders) -> the carried object, ticked in the in-process runner's order.

    Full sticks from rest, then full reverse; a second robot the same on a curve. The
    tumble limit holds the reference at v̇max = g cot δ; the real robot must follow it
    within 10 % and hold the reference speed within 2 % once it has settled."""
    cfg = CFG
    rp = RefParams.from_config(cfg)
    pp = PlantParams.from_config(cfg)
    op = ObjectParams.from_config(cfg)
    far = Walls.from_segments(np.array([[[100.0, -1.0], [100.0, 1.0]]]))
    modes = condition_modes(["a3", "a3"])
    ref, servo = RefState.zeros(2), ServoState.zeros(2)
    plant, obj = PlantState.at(np.zeros((2, 3))), ObjectState.rest(2)
    nothing = np.full((2, rp.layout.count), np.nan)
    phase = 1500  # ticks per stick phase
    forward, reverse = np.array([[1.0, 1.0], [1.0, 0.6]]), np.array([[-1.0, -1.0], [-0.6, -1.0]])
    torque = np.zeros((2, 2))
    wheel_ref = np.zeros((2, 2))  # the reference wheel speeds for the current tick
    peak = np.zeros(2)
    worst_settled = 0.0
    for k in range(2 * phase + 1):
        if k > 0:
            plant = plant_step(pp, plant, torque, np.zeros(2, np.bool_), far, DT)
            obj = object_step(op, obj, plant.accel, DT)
            peak = np.maximum(peak, np.abs(plant.accel))
            if phase - 300 <= k <= phase or 2 * phase - 300 <= k:  # settled, sticks held
                wheels = wheel_speeds(pp, plant.v, plant.omega)
                worst_settled = max(
                    worst_settled, float((np.abs(wheels - wheel_ref) / np.abs(wheel_ref)).max())
                )
        c = encoder_counts(pp, plant)
        sticks = np.zeros((2, 2)) if k == 0 else forward if k <= phase else reverse
        ref, out = reference_step(rp, modes, ref, sticks[:, 0], sticks[:, 1], nothing, DT)
        servo, torque = servo_step(P, servo, out, c, DT)
        wheel_ref = np.stack([out.wheel_l, out.wheel_r], axis=1)
    limit = cfg.accel_limit
    print(
        f"servo on the plant, a3: peak |a| / v̇max {np.round(peak / limit, 4).tolist()},"
        f" settled wheel speed error {worst_settled:.2%}"
    )
    assert (peak <= 1.10 * limit).all()
    assert worst_settled < 0.02
    assert abs(ref.v[0]) > 1.2  # it did reverse to speed
    assert not obj.toppled.any()
    assert np.abs(obj.tilt).max() < math.radians(0.5)
