"""The cores' shortcuts give the same bits as the general formulas they skip."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from schemas.config import load_config
from services.controller import reference
from services.controller.odometry import _sinc
from services.controller.reference import (
    RefParams,
    RefState,
    condition_modes,
    reference_step,
)
from services.controller.servo import ServoParams, feedforward_torque
from services.simulator import carried_object
from services.simulator.carried_object import ObjectParams, ObjectState, object_step
from services.simulator.plant import PlantParams, wheel_speeds
from services.simulator.walls import Walls

CFG = load_config(None)
R = 0.11
BOX = [(1.0, 1.0), (2.0, 1.0), (2.0, 1.5), (1.0, 1.5)]


def same(a: object, b: object) -> bool:
    """Bitwise equality of arrays or of every array field of two dataclasses."""
    if dataclasses.is_dataclass(a) and dataclasses.is_dataclass(b):
        return all(same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    x, y = np.asarray(a), np.asarray(b)
    return x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()


@pytest.mark.parametrize("obstacle", [False, True])
def test_clearance_is_contacts_clearance_bit_for_bit(obstacle: bool) -> None:
    segs = [[(-1.0, 0.0), (3.0, 0.0)], [(3.0, 0.0), (3.0, 2.0)]]
    if obstacle:
        segs += [[BOX[i], BOX[(i + 1) % 4]] for i in range(4)]
    w = Walls.from_segments(np.array(segs), [BOX] if obstacle else [])
    rng = np.random.default_rng(7)
    x = np.concatenate([rng.uniform(-2.0, 4.0, 500), [0.0, 3.0, 1.5, 1.5, np.nan]])
    y = np.concatenate([rng.uniform(-1.0, 3.0, 500), [0.0, 1.0, 1.2, 1.0, 0.0]])
    assert same(w.clearance(x, y, R), w.contact(x, y, R).clearance)
    if obstacle:  # the points inside the box take the general path; still the same
        assert w.inside(x, y).any()


def quiet_state(b: int) -> ObjectState:
    rest = ObjectState.rest(b)
    # One toppled, one that once slid: both stay as they are under a small acceleration.
    toppled = rest.toppled.copy()
    toppled[0] = True
    tilt = rest.tilt.copy()
    tilt[0] = ObjectParams.from_config(CFG).topple_tilt
    slide = rest.slide.copy()
    slide[1] = -0.03
    return dataclasses.replace(rest, tilt=tilt, toppled=toppled, slide=slide)


@pytest.mark.parametrize("peak", [0.0, 1.0, 2.5, 2.7, 6.0, np.nan, np.inf])
def test_object_quiet_step_equals_the_full_step(
    peak: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    p = ObjectParams.from_config(CFG)
    state = quiet_state(4)
    accel = np.array([peak, -0.5 * peak, 0.1, peak])
    fast = object_step(p, state, accel, 0.001)
    monkeypatch.setattr(carried_object, "_quiet", lambda *_: False)
    full = object_step(p, state, accel, 0.001)
    assert same(fast, full)
    # Below both thresholds nothing changes, so the shortcut applies.
    assert (fast is state) == (abs(peak) <= min(p.tip_accel, p.slip_accel))


def test_object_tipping_or_sliding_is_never_quiet() -> None:
    p = ObjectParams.from_config(CFG)
    rest = ObjectState.rest(2)
    tipping = dataclasses.replace(rest, tilt_rate=np.array([0.0, 1e-6]))
    sliding = dataclasses.replace(rest, sliding=np.array([False, True]))
    small = np.zeros(2)
    assert object_step(p, tipping, small, 0.001) is not tipping
    assert object_step(p, sliding, small, 0.001) is not sliding


def test_reference_with_a_remembered_scan_equals_a_fresh_model() -> None:
    modes = condition_modes(["a1", "a2", "a3", "a4"] * 3)
    b = 12
    rng = np.random.default_rng(3)
    scans = [rng.uniform(0.02, 0.35, (b, 8)) for _ in range(3)]
    for s in scans:
        s[rng.random(s.shape) < 0.3] = np.nan
    memo_p = RefParams.from_config(CFG)
    state = RefState(v=rng.uniform(-0.5, 0.8, b), omega=rng.uniform(-1.0, 1.0, b))
    state.v[:2] = 0.0  # at rest: the brake cap applies
    sticks = rng.uniform(-1.0, 1.0, (b, 2))
    for scan in [scans[0], scans[0], scans[1], scans[0].copy(), scans[2], scans[2]]:
        fresh_p = RefParams.from_config(CFG)  # nothing remembered
        got = reference_step(memo_p, modes, state, sticks[:, 0], sticks[:, 1], scan, 0.001)
        want = reference_step(fresh_p, modes, state, sticks[:, 0], sticks[:, 1], scan, 0.001)
        assert same(got[0], want[0])
        assert same(got[1], want[1])
        state = got[0]
    # And the memo was in play: it holds the last scan's terms, which an equal scan (another
    # array of the same bytes) gets back as they are, not recomputed.
    held = memo_p.range_memo.value
    assert held is not None
    assert reference._ranges(memo_p, scans[2].copy()) is held
    assert reference._ranges(memo_p, scans[1]) is not held


def test_sinc_is_numpys() -> None:
    x = np.array([0.0, -0.0, 1e-300, -3e-5, 0.25, 1.0, 7.5, np.inf, np.nan])
    x = np.concatenate([x, np.random.default_rng(1).normal(0.0, 1e-3, 1000)])
    with np.errstate(invalid="ignore"):
        assert same(_sinc(x), np.sinc(x))


def test_two_column_helpers_match_stacking() -> None:
    rng = np.random.default_rng(5)
    a, c = rng.normal(size=30), rng.normal(size=30)
    pp = PlantParams.from_config(CFG)
    want = np.stack([a - pp.half_track * c, a + pp.half_track * c], axis=-1) / pp.wheel_radius
    assert same(wheel_speeds(pp, a, c), want)
    sp = ServoParams.from_config(CFG)
    total, diff = sp.mass0 * a, sp.inertia * c / sp.half_track
    want = np.stack([(total - diff) / 2.0, (total + diff) / 2.0], axis=1) * sp.wheel_radius
    assert same(feedforward_torque(sp, a, c), want)
