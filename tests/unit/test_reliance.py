"""Reliance on the assistance: what the synthetic operator still carries, and what changes
with the condition it is told (services/operator/reliance.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.config import Config
from schemas.course import load_course
from services.operator.model import OperatorBatch
from services.operator.profiles import OperatorError, profile
from services.operator.reliance import ASSISTANCE, Reliance

CFG = Config()
CORRIDOR = load_course("corridor", CFG.robot.body_radius)
DT = CFG.timing.stick_period
QUIET = {"remnant": 0.0, "jab_rate": 0.0, "late_turn_prob": 0.0, "hard_stop_prob": 0.0,
         "overcorrect_prob": 0.0}  # fmt: skip


def params(**kw: float) -> dict[str, np.ndarray]:
    base = {"trust_prior": 0.6, "trust_rate": 0.2, "trust_loss": 0.5, "wall_time": 0.5,
            "wall_creep": 0.1, "care_accel": 0.8}  # fmt: skip
    base.update(kw)
    return {k: np.array([v] * 4) for k, v in base.items()}


def test_each_condition_offers_what_the_paper_says_it_does() -> None:
    r = Reliance(["a1", "a2", "a3", "a4"], params())
    np.testing.assert_allclose(r.carried("walls"), [1.0, 0.4, 0.4, 0.4])
    np.testing.assert_allclose(r.carried("cup"), [1.0, 1.0, 0.4, 0.4])
    np.testing.assert_allclose(r.workload(), [1.0, 2.4 / 3, 1.8 / 3, 1.8 / 3])
    assert ASSISTANCE["a1"] == frozenset()


def test_uneventful_driving_raises_reliance_in_closed_form() -> None:
    p = params(trust_prior=0.3, trust_rate=0.25)
    r = Reliance(["a1", "a2", "a3", "a3"], p)
    moving = np.array([1.0, 1.0, 1.0, 0.0])  # the last one stands still
    n, dt = 400, 0.01
    for _ in range(n):
        r.update(dt, moving, np.zeros(4, dtype=bool))
    t = n * dt
    grown = 1.0 - (1.0 - 0.3) * math.exp(-0.25 * t)  # dT/dt = rate (1 - T)
    np.testing.assert_allclose(r.trust["walls"], [0.0, grown, grown, 0.3], rtol=1e-12)
    np.testing.assert_allclose(r.trust["cup"], [0.0, 0.0, grown, 0.3], rtol=1e-12)


def test_a_touch_costs_wall_reliance_once_per_touch() -> None:
    r = Reliance(["a2"], {k: v[:1] for k, v in params(trust_rate=0.0).items()})
    touching = np.array([True])
    r.update(0.01, np.array([0.5]), touching)
    r.update(0.01, np.array([0.5]), touching)  # the same touch: no second loss
    assert r.trust["walls"][0] == pytest.approx(0.6 * 0.5)
    r.update(0.01, np.array([0.5]), ~touching)
    r.update(0.01, np.array([0.5]), touching)  # a new touch
    assert r.trust["walls"][0] == pytest.approx(0.6 * 0.25)


def test_the_wall_cap_is_the_steering_law_over_the_share_carried() -> None:
    r = Reliance(["a1", "a2", "a3", "a4"], params(trust_prior=1.0))
    room = np.array([0.2, 0.2, 0.2, 0.2])
    cap = r.wall_speed(room)
    assert cap[0] == pytest.approx(0.1 + 0.2 / 0.5)
    assert np.isinf(cap[1:]).all()  # handed over whole: no cap
    half = Reliance(["a2"], {k: v[:1] for k, v in params(trust_prior=0.5).items()})
    assert half.wall_speed(np.array([0.2]))[0] == pytest.approx(0.1 + 0.2 / (0.5 * 0.5))
    assert r.wall_speed(np.array([-0.01] * 4))[0] == pytest.approx(0.1)  # touching: creeps


def test_profiles_refuse_reliance_out_of_range() -> None:
    with pytest.raises(OperatorError, match="trust_prior"):
        profile(1).with_(trust_prior=1.5)
    with pytest.raises(OperatorError, match="wall_time"):
        profile(1).with_(wall_time=0.0)
    with pytest.raises(OperatorError, match="trust_rate"):
        profile(1).with_(trust_rate=-0.1)


def cruise(k_steps: int, v: float, y: float = 0.0) -> np.ndarray:
    t = np.arange(k_steps) * DT
    z = np.zeros(k_steps)
    return np.stack([v * t, z + y, z, z + v, z], axis=1)[:, :, None]


def open_loop(op: OperatorBatch, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    out = [op.step(k * DT, *row) for k, row in enumerate(truth)]
    return np.array([o[0] for o in out]), np.array([o[1] for o in out])


@pytest.mark.parametrize("n", [1, 5, 10])
def test_a1_and_a2_differ_only_through_the_documented_parameters(n: int) -> None:
    """Same profile, same seed, same view: told a2, a driver that relies on the robot for
    the walls with trust T (fixed: trust_rate 0) gives exactly the sticks of the a1 driver
    whose steering-law time is wall_time × (1 − T). Nothing else depends on the condition."""
    trust = 0.7
    prof = profile(n).with_(**QUIET, trust_prior=trust, trust_rate=0.0, stall_time=10.0)
    truth = cruise(250, 0.4, y=0.08)  # off the centreline, towards the left wall
    told_a2 = OperatorBatch([prof], CORRIDOR, CFG, [3], ["a2"])
    as_a1 = OperatorBatch(
        [prof.with_(wall_time=prof.wall_time * (1.0 - trust))], CORRIDOR, CFG, [3], ["a1"]
    )
    l2, r2 = open_loop(told_a2, truth)
    l1, r1 = open_loop(as_a1, truth)
    # Quiet, the workload gates nothing; the cup is carried whole in both.
    np.testing.assert_allclose(l2, l1, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(r2, r1, rtol=1e-12, atol=1e-15)
    # ... and relying on nothing, a2 is a1 exactly.
    none = prof.with_(trust_prior=0.0)
    l0, _ = open_loop(OperatorBatch([none], CORRIDOR, CFG, [3], ["a2"]), truth)
    l0a, _ = open_loop(OperatorBatch([none], CORRIDOR, CFG, [3], ["a1"]), truth)
    np.testing.assert_array_equal(l0, l0a)
    # With reliance it wants more speed near the wall than the a1 driver does.
    a1 = OperatorBatch([prof], CORRIDOR, CFG, [3], ["a1"])
    open_loop(a1, truth)
    assert told_a2.v_des[0] > a1.v_des[0]


def test_carrying_the_cup_it_speeds_up_at_its_care_acceleration() -> None:
    prof = profile(8).with_(**QUIET, wall_time=1e-9, stall_time=10.0, trust_prior=1.0)
    still = np.zeros((60, 5, 1))  # at rest on the start line, nothing near
    a2 = OperatorBatch([prof], CORRIDOR, CFG, [0], ["a2"])  # carries the cup
    a3 = OperatorBatch([prof], CORRIDOR, CFG, [0], ["a3"])  # hands it over whole
    for k, row in enumerate(still):
        a2.step(k * DT, *row)
        a3.step(k * DT, *row)
        want = min(prof.preferred_speed, prof.care_accel * (k + 1) * DT)
        assert a2.v_des[0] == pytest.approx(want, rel=1e-9)
        assert a3.v_des[0] == pytest.approx(prof.preferred_speed)


def test_condition_count_must_match_the_profiles() -> None:
    with pytest.raises(OperatorError, match="conditions"):
        OperatorBatch([profile(1), profile(2)], CORRIDOR, CFG, [1, 2], ["a1"])
