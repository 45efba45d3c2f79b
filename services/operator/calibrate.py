"""Calibration of the synthetic operators: the study's pattern (Table 2, Fig. 10) per seed.

`study_pattern` runs every profile in every condition on one course, in process (the same
code as the distributed services), judges each trial with the safety rules the report uses,
and returns a table: per trial, and per (seed, condition) the operators that collided, that
toppled the object, that finished, and the mean control time. `StudyTable.failures` lists
where the table misses the pattern of DESIGN §7 (issue 5). Run as a module to print it:
`python -m services.operator.calibrate [course] [seed ...]`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas.config import Config
from schemas.course import course_path
from schemas.messages import Condition, TruthState
from services.inprocess import run_inprocess
from services.operator.profiles import NUMBERS
from services.safety.rules import SafetyRules
from services.simulator.core import TruthRows
from services.trial import TrialSpec

CONDITIONS: tuple[Condition, ...] = ("a1", "a2", "a3", "a4")


@dataclass(frozen=True)
class TrialResult:
    """One trial as the report judges it; `time` is the control time (s) or None (timeout)."""

    seed: int
    operator: int
    condition: Condition
    time: float | None
    collisions: int
    toppled: bool
    peak_accel_ratio: float  # peak |a| / (g cot δ)
    min_clearance: float  # m


@dataclass(frozen=True)
class ConditionRow:
    """One (seed, condition): operator counts and the mean control time of those finished."""

    seed: int
    condition: Condition
    operators: int
    collided: int  # operators with at least one collision
    toppled: int
    finished: int
    mean_time: float | None  # s, over finished trials


@dataclass(frozen=True)
class StudyTable:
    course: str
    trials: tuple[TrialResult, ...]

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(sorted({r.seed for r in self.trials}))

    def row(self, seed: int, condition: Condition) -> ConditionRow:
        rs = [r for r in self.trials if r.seed == seed and r.condition == condition]
        times = [r.time for r in rs if r.time is not None]
        return ConditionRow(
            seed=seed,
            condition=condition,
            operators=len(rs),
            collided=sum(r.collisions > 0 for r in rs),
            toppled=sum(r.toppled for r in rs),
            finished=len(times),
            mean_time=float(np.mean(times)) if times else None,
        )

    def rows(self) -> list[ConditionRow]:
        return [self.row(s, c) for s in self.seeds for c in CONDITIONS]

    def failures(self) -> list[str]:
        """Where each seed misses the pattern of issue 14 (Table 2 within two of the paper's
        counts, Fig. 10's finding): a1 collisions 1-4 and topples 5-9 of 10 operators; a2 no
        collision and 3-7 topples; a3 and a4 neither; every a2-a4 trial finished; a1 longer
        than a2 for >= 80 % of operators and its mean >= 1.2 × a2's; a3 1.00-1.10 × a2."""
        out: list[str] = []
        for s in self.seeds:
            r = {c: self.row(s, c) for c in CONDITIONS}
            n = r["a1"].operators
            scale = n / 10.0  # the paper's counts are of ten operators
            a1, a2 = r["a1"], r["a2"]
            if not 1 * scale <= a1.collided <= 4 * scale:
                out.append(f"seed {s}: a1 {a1.collided} operators collided (not 1-4 of 10)")
            if not 5 * scale <= a1.toppled <= 9 * scale:
                out.append(f"seed {s}: a1 {a1.toppled} operators toppled (not 5-9 of 10)")
            if not 3 * scale <= a2.toppled <= 7 * scale:
                out.append(f"seed {s}: a2 {a2.toppled} operators toppled (not 3-7 of 10)")
            avoiding: tuple[Condition, ...] = ("a2", "a3", "a4")
            for c in avoiding:
                if r[c].collided:
                    out.append(f"seed {s}: {c} {r[c].collided} operators collided")
                if r[c].finished < r[c].operators:
                    out.append(f"seed {s}: {c} {r[c].operators - r[c].finished} did not finish")
            for c in avoiding[1:]:
                if r[c].toppled:
                    out.append(f"seed {s}: {c} {r[c].toppled} operators toppled")
            out.extend(self._fig10_failures(s, r))
        return out

    def _fig10_failures(self, s: int, r: dict[Condition, ConditionRow]) -> list[str]:
        out: list[str] = []
        n = r["a1"].operators
        a1, a2 = r["a1"], r["a2"]
        times = {
            c: {t.operator: t.time for t in self.trials if t.seed == s and t.condition == c}
            for c in CONDITIONS
        }
        both = [o for o in times["a1"] if times["a1"][o] is not None and times["a2"].get(o)]
        longer = sum(times["a1"][o] > times["a2"][o] for o in both)  # type: ignore[operator]
        if longer < 0.8 * n:
            out.append(f"seed {s}: a1 longer than a2 for {longer} of {n} operators (< 80 %)")
        t1, t2, t3 = a1.mean_time, a2.mean_time, r["a3"].mean_time
        if t1 is None or t2 is None or t3 is None:
            return [*out, f"seed {s}: a condition has no finished trial"]
        if t1 < 1.2 * t2:
            out.append(f"seed {s}: mean a1 {t1:.1f} s < 1.2 × a2 {t2:.1f} s")
        if not 1.0 * t2 <= t3 <= 1.1 * t2:
            out.append(f"seed {s}: mean a3 {t3:.1f} s not 1.00-1.10 × a2 {t2:.1f} s")
        return out

    def format(self, per_trial: bool = False) -> str:
        lines = [f"course {self.course}"]
        if per_trial:
            lines.append("seed op cond   time  coll topple  peak  minclr")
            for r in self.trials:
                tm = f"{r.time:6.2f}" if r.time is not None else "  none"
                lines.append(
                    f"{r.seed:4d} {r.operator:2d} {r.condition}  {tm} {r.collisions:5d} "
                    f"{'yes' if r.toppled else 'no':>6} {r.peak_accel_ratio:5.2f} "
                    f"{r.min_clearance:7.3f}"
                )
        lines.append("seed cond collided toppled finished mean_time")
        for row in self.rows():
            tm = f"{row.mean_time:9.2f}" if row.mean_time is not None else "     none"
            lines.append(
                f"{row.seed:4d} {row.condition:>4} {row.collided:5d}/{row.operators:<2d} "
                f"{row.toppled:4d}/{row.operators:<2d} {row.finished:5d}/{row.operators:<2d} {tm}"
            )
        fails = self.failures()
        lines.append("pattern holds" if not fails else "pattern misses:")
        lines.extend(f"  {f}" for f in fails)
        return "\n".join(lines)


def _truth(k: int, t: float, rows: TruthRows, i: int) -> TruthState:
    # model_construct: the rows come from the simulator, already valid; this is the hot path.
    return TruthState.model_construct(seq=k, t=t, **rows.fields(i))


def _goal_side(rows: TruthRows, g0: np.ndarray, g1: np.ndarray) -> np.ndarray:
    e = g1 - g0
    out: np.ndarray = e[0] * (np.asarray(rows.y) - g0[1]) - e[1] * (np.asarray(rows.x) - g0[0])
    return out


def _within(rows: TruthRows, g0: np.ndarray, g1: np.ndarray) -> np.ndarray:
    e = g1 - g0
    along = (e[0] * (np.asarray(rows.x) - g0[0]) + e[1] * (np.asarray(rows.y) - g0[1])) / (e @ e)
    out: np.ndarray = (along >= 0.0) & (along <= 1.0)
    return out


def study_pattern(
    cfg: Config,
    seeds: Sequence[int],
    course: str = "corridor",
    operators: Sequence[int] = NUMBERS,
    conditions: Sequence[Condition] = CONDITIONS,
) -> StudyTable:
    """Every operator × condition × seed on `course` (a name or a path), in one batch."""
    text = course_path(course).read_text()
    specs = [
        TrialSpec(
            run_id=f"s{s}-op{o}-{c}",
            robot=f"s{s}-op{o}-{c}",
            operator=str(o),
            condition=c,
            course_name=course,
            course_text=text,
            seed=int(s),
            body_radius=cfg.robot.body_radius,
        )
        for s in seeds
        for o in operators
        for c in conditions
    ]
    rules = [SafetyRules(cfg) for _ in specs]
    done = np.zeros(len(specs), dtype=np.bool_)
    g0, g1 = (np.asarray(g, dtype=np.float64) for g in specs[0].course.goal)
    side = np.full(len(specs), np.nan)

    def on_truth(k: int, t: float, rows: TruthRows) -> None:
        # Judge a trial up to its goal crossing only, as the report does.
        for i in np.flatnonzero(~done):
            rules[i].feed(_truth(k, t, rows, int(i)))
        now = _goal_side(rows, g0, g1)
        done[:] |= (side * now < 0.0) & _within(rows, g0, g1)
        side[:] = now

    outcomes = run_inprocess(cfg, specs, on_truth=on_truth)
    trials: list[TrialResult] = []
    for spec, out, rule in zip(specs, outcomes, rules, strict=True):
        s = rule.summary()
        trials.append(
            TrialResult(
                seed=spec.seed,
                operator=int(spec.operator),
                condition=spec.condition,
                time=out.goal_t if out.ended == "goal" else None,
                collisions=s.collisions,
                toppled=s.toppled,
                peak_accel_ratio=s.peak_accel_ratio,
                min_clearance=s.min_clearance if s.min_clearance is not None else float("nan"),
            )
        )
    return StudyTable(course=course, trials=tuple(trials))


if __name__ == "__main__":
    args = sys.argv[1:]
    name = args[0] if args and not args[0].isdigit() else "corridor"
    seed_args = [int(a) for a in args if a.isdigit()] or [1, 2, 3]
    print(study_pattern(Config(), seed_args, name).format(per_trial=True))
