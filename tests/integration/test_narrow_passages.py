"""Narrow passages (issue 15): the paper's brake holds the robot in a2/a3, a4 passes.

In process (the same batches as the distributed services), on the test courses in
docs/courses/: full sticks from a stick script, and the ten synthetic operators.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from schemas.config import Config
from schemas.course import course_path
from services.inprocess import run_inprocess
from services.operator.profiles import NUMBERS
from services.simulator.core import TruthRows
from services.trial import TrialSpec

pytestmark = pytest.mark.slow

CFG = Config()
COURSES = Path(__file__).resolve().parents[2] / "docs" / "courses"
TIP = CFG.object.tip_accel


def run(course: Path, pairs: list[tuple[str, str]]) -> list[dict[str, object]]:
    """The (operator, condition) trials side by side on `course`, seed 1."""
    text = course_path(course).read_text()
    specs = [
        TrialSpec(
            run_id=f"{op}-{c}",
            robot=f"r{i}",
            operator=op,
            condition=c,  # type: ignore[arg-type]
            course_name=str(course),
            course_text=text,
            seed=1,
        )
        for i, (op, c) in enumerate(pairs)
    ]
    b = len(specs)
    contact = np.zeros(b, dtype=bool)
    toppled = np.zeros(b, dtype=bool)
    peak = np.zeros(b)

    def on_truth(k: int, t: float, rows: TruthRows) -> None:
        contact[:] |= rows.contact
        toppled[:] |= rows.toppled
        peak[:] = np.maximum(peak, rows.peak_accel)

    outcomes = run_inprocess(CFG, specs, on_truth=on_truth)
    return [
        {
            "condition": o.spec.condition,
            "operator": o.spec.operator,
            "goal": o.ended == "goal",
            "contact": bool(contact[i]),
            "toppled": bool(toppled[i]),
            "peak": float(peak[i]) / TIP,
        }
        for i, o in enumerate(outcomes)
    ]


# Full sticks forward from a script, named by a relative path: a trial's noise is seeded
# by its operator's name, and a temporary folder's would change it every run.
FULL = "script:full.csv"
NAMES = ["corridor-065", "corridor-060", "corridor-055", "corridor-050", "doorway-045", "narrowing"]
# Corridors at or below 0.6 m and the narrowing's 0.5 m waist: Eq. (4)'s brake holds a2, a3.
HELD = {"corridor-060", "corridor-055", "corridor-050", "narrowing"}


@pytest.fixture(scope="module", params=NAMES)
def course(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> tuple[str, list[dict[str, object]]]:
    """One batch per course for both tests (a held a2 / a3 runs to the time limit, and the
    operators' trials take most of it): full sticks in a2, a3 and a4, and the ten
    operators in a4 (and a2 where its outcome is asserted, corridor-060)."""
    name: str = request.param
    ops = [str(n) for n in NUMBERS]
    pairs = [(FULL, c) for c in ("a2", "a3", "a4")]
    pairs += [(op, c) for op in ops for c in (["a2", "a4"] if name == "corridor-060" else ["a4"])]
    folder = tmp_path_factory.mktemp(name)
    (folder / "full.csv").write_text("t,left,right\n0,1,1\n60,1,1\n")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(folder)
        rows = run(COURSES / f"{name}.yaml", pairs)
    return name, rows


# corridor-065 included: there the walls are beyond the sensors from the centreline, so
# at a bend's end wall a4 has to look round for the way on (LOOK_AFTER).
def test_full_sticks_a4_passes_where_a2_a3_are_held_or_topple(
    course: tuple[str, list[dict[str, object]]],
) -> None:
    name, rows = course
    res = {r["condition"]: r for r in rows if r["operator"] == FULL}
    a4 = res["a4"]
    assert a4["goal"]
    assert not a4["contact"]
    assert not a4["toppled"]
    assert isinstance(a4["peak"], float)
    assert a4["peak"] <= 1.05  # |a| within 5 % of g cot δ
    if name in HELD:
        assert not res["a2"]["goal"]
        assert not res["a3"]["goal"]


def test_ten_operators_a4_reaches_the_goal_without_collision_or_tumble(
    course: tuple[str, list[dict[str, object]]],
) -> None:
    name, rows = course
    ops = [r for r in rows if r["operator"] != FULL]
    a4 = [r for r in ops if r["condition"] == "a4"]
    assert len(a4) == len(NUMBERS)
    assert all(r["goal"] for r in a4), [r["operator"] for r in a4 if not r["goal"]]
    assert not any(r["contact"] or r["toppled"] for r in a4)
    peaks = [r["peak"] for r in a4]
    assert all(isinstance(p, float) and p <= 1.05 for p in peaks), peaks  # |a| ≤ 1.05 g cot δ
    if name == "corridor-060":  # brake 27 N against 16 N of full sticks: nobody leaves
        assert not any(r["goal"] for r in ops if r["condition"] == "a2")
