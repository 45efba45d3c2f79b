"""Lockstep determinism: a robot's numbers do not depend on how many robots share its batch,
nor on which ones, nor on its row. A trial alone equals the same trial among 1 to 39 others
bit for bit, every tick, on the numpy build that runs the tests (its BLAS, SIMD and FMA)."""

from __future__ import annotations

import dataclasses
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from schemas.config import Config
from schemas.messages import CONDITIONS
from services.controller.core import ControlStep
from services.controller.servo import ServoParams, nominal_wheel_accel
from services.inprocess import TrialOutcome, run_inprocess
from services.operator.track import Track, clearance
from services.simulator.carried_object import ObjectState
from services.simulator.plant import PlantState
from services.trial import TrialSpec
from tests.support.trials import GOAL_X, HALF_WIDTH, SHORT_COURSE, TIME_LIMIT, short_spec

# (batch size, the target's row): first, middle and last rows.
SIZES = ((2, 0), (3, 1), (5, 4), (8, 3), (17, 16), (40, 21))
# Batch sizes on either side of SIMD widths (2, 4, 8 doubles) and of BLAS kernel blocks.
ROWS = (1, 2, 3, 4, 5, 7, 8, 9, 16, 17, 33, 40, 100)


def _goal(x: float) -> str:
    return f"goal: [[{x}, -{HALF_WIDTH}], [{x}, {HALF_WIDTH}]]"


# The short corridor cut down: goal 0.2 m ahead, 0.6 s to reach it (the target does).
COURSE = SHORT_COURSE.replace(f"time_limit: {TIME_LIMIT}", "time_limit: 0.6").replace(
    _goal(GOAL_X), _goal(0.2)
)
TARGET = replace(
    short_spec(operator="10", condition="a4", seed=7, robot="target", run_id="target"),
    course_text=COURSE,
)


def _neighbour(j: int) -> TrialSpec:
    """Another trial for row j: operators, conditions and seeds in turn."""
    rid = f"n{j}"
    spec = short_spec(
        operator=str(j % 10 + 1), condition=CONDITIONS[j % 4], seed=11 + j, robot=rid, run_id=rid
    )
    return replace(spec, course_text=COURSE)


def _row(x: Any, i: int) -> list[bytes]:
    """Every array of a state or step dataclass, robot i's row, as bytes."""
    out: list[bytes] = []
    for f in dataclasses.fields(x):
        v = getattr(x, f.name)
        if dataclasses.is_dataclass(v):
            out += _row(v, i)
        elif v is None:  # an optional part not in use (the object's planar fields)
            out.append(b"none")
        else:
            out.append(np.asarray(v)[i].tobytes())
    return out


Ticks = list[list[bytes]]


def _run(cfg: Config, specs: list[TrialSpec], i: int) -> tuple[TrialOutcome, Ticks]:
    """Row i's outcome, and its plant, object and controller step at every tick."""
    ticks: Ticks = []

    def sink(k: int, t: float, plant: PlantState, obj: ObjectState, step: ControlStep) -> None:
        ticks.append(_row(plant, i) + _row(obj, i) + _row(step, i))

    out = run_inprocess(cfg, specs, keep_truth=True, on_tick=sink)
    return out[i], ticks


@pytest.fixture(scope="module")
def alone(cfg: Config) -> tuple[TrialOutcome, Ticks]:
    o, ticks = _run(cfg, [TARGET], 0)
    assert o.ended == "goal", "the target must cross the goal (a crossing time to compare)"
    return o, ticks


@pytest.mark.parametrize(("size", "at"), SIZES)
def test_a_trial_alone_equals_itself_in_a_batch(
    cfg: Config, alone: tuple[TrialOutcome, Ticks], size: int, at: int
) -> None:
    o_alone, t_alone = alone
    others = [_neighbour(j) for j in range(size - 1)]
    specs = [*others[:at], TARGET, *others[at:]]
    o, ticks = _run(cfg, specs, at)
    assert o.spec == TARGET
    assert (o.ended, o.end_t, o.goal_t) == (o_alone.ended, o_alone.end_t, o_alone.goal_t)
    assert o.truth == o_alone.truth
    # Every tick while the target ran (the batch may run on for its neighbours).
    assert len(ticks) >= len(t_alone)
    for k, (a, b) in enumerate(zip(t_alone, ticks, strict=False)):
        assert a == b, f"tick {k}: the target's numbers differ with {size - 1} neighbours"


@pytest.mark.parametrize("n", ROWS)
def test_nominal_wheel_accel_of_a_row_does_not_depend_on_the_others(cfg: Config, n: int) -> None:
    p = ServoParams.from_config(cfg)
    torque = np.random.default_rng(n).normal(0.0, 0.3, size=(n, 2))
    batch = nominal_wheel_accel(p, torque)
    rows = np.concatenate([nominal_wheel_accel(p, torque[i : i + 1]) for i in range(n)])
    assert batch.tobytes() == rows.tobytes()
    np.testing.assert_allclose(batch, torque @ p.accel_per_torque, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("n", ROWS)
def test_operator_geometry_of_a_row_does_not_depend_on_the_others(n: int) -> None:
    track = Track.from_points([[0.0, 0.0], [1.0, 0.3], [2.0, -0.2], [3.1, 0.4]])
    segs = np.array(
        [[[-0.5, 0.6], [3.5, 0.6]], [[-0.5, -0.6], [3.5, -0.6]], [[1.0, 0.0], [1.4, 0.1]]]
    )
    xy = np.random.default_rng(n).uniform([-0.2, -0.5], [3.2, 0.5], size=(n, 2))
    lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
    s, lateral = track.project(xy, lo, hi)
    c = clearance(xy, segs, 0.12)
    one = [
        (track.project(xy[i : i + 1], lo[:1], hi[:1]), clearance(xy[i : i + 1], segs, 0.12))
        for i in range(n)
    ]
    assert s.tobytes() == np.concatenate([r[0][0] for r in one]).tobytes()
    assert lateral.tobytes() == np.concatenate([r[0][1] for r in one]).tobytes()
    assert c.tobytes() == np.concatenate([r[1] for r in one]).tobytes()
