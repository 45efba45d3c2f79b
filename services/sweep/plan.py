"""The trials of a sweep: every point × course × seed × operator × condition, each point
checked (Eq. 15, passability) before anything runs, and the tasks (batches) they go out in.

A batch is one point on one course: one `Config`, one course, so one `run_inprocess` call
steps all its robots side by side. Batches are plain frozen data, cheap to pickle.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

from schemas.config import Config
from schemas.course import course_path, load_course
from schemas.errors import CourseError
from schemas.messages import Condition
from services.experiment.plan import operator_label
from services.sweep.spec import SweepSpec, Value, point_configs

Status = Literal["run", "refused", "forced"]
# The key of a row: parameter values (normalised), course, seed, operator, condition.
Key = tuple[str, ...]


@dataclass(frozen=True)
class PlannedTrial:
    """One row to be: `status` run (checks passed), refused (a check failed: not run) or
    forced (a check failed, run anyway); `reason` says which check and why."""

    point: int
    params: tuple[tuple[str, Value], ...]
    course: str
    seed: int
    operator: str
    condition: Condition
    status: Status
    reason: str = ""

    @property
    def run_id(self) -> str:
        return (
            f"p{self.point:03d}-{self.course}-s{self.seed}-"
            f"{operator_label(self.operator)}-{self.condition}"
        )

    @property
    def key(self) -> Key:
        return row_key(dict(self.params), self.course, self.seed, self.operator, self.condition)


@dataclass(frozen=True)
class Batch:
    """A task: trials of one point on one course. `log_dir`/`log_runs`: write the MCAP of
    these run ids there. `die_once`: a test hook, the path of a marker file; the first
    worker to take a batch with it creates the file and exits at once (a killed worker)."""

    index: int
    config_json: str
    course_text: str
    trials: tuple[PlannedTrial, ...]
    log_dir: str = ""
    log_runs: tuple[str, ...] = ()
    die_once: str = ""


@dataclass(frozen=True)
class SweepPlan:
    """Every trial in key order, the Config of each point and each course's text."""

    paths: tuple[str, ...]
    trials: tuple[PlannedTrial, ...]
    configs: tuple[Config, ...]
    course_texts: dict[str, str]


def norm(v: object) -> str:
    """A parameter value as key text: numbers as float repr, so 4, 4.0 and a table's
    read-back compare equal; tuples as JSON."""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, int | float):
        return repr(float(v))
    if isinstance(v, tuple | list):
        return json.dumps([float(x) if isinstance(x, int | float) else x for x in v])
    return str(v)


def row_key(
    params: dict[str, object], course: str, seed: int, operator: str, condition: str
) -> Key:
    return (*(norm(params[p]) for p in sorted(params)), course, str(int(seed)), operator, condition)


def course_name(course: str) -> str:
    """The table's name of a `--course` value: a shipped name, or a file's stem."""
    return Path(course).stem if course.endswith((".yaml", ".yml", ".json", ".toml")) else course


def point_reasons(cfg: Config, course: str, conditions: Sequence[Condition]) -> dict[str, str]:
    """Why each condition may not run this point on `course` ("" = it may): Eq. (15) in the
    course's narrowest corridor (every condition, as `mrc experiment` refuses), then the
    condition's passability."""
    from services.controller.guard import check_eq15
    from services.controller.passability import check_all

    track = load_course(course, cfg.robot.body_radius)
    eq15 = check_eq15(cfg, track, force=True)
    why = ""
    if not eq15.ok:
        if eq15.report is None:
            why = (
                f"Eq. (15): the narrowest corridor (D = {eq15.half_width:.3f} m) leaves no "
                "room for the sensors"
            )
        else:
            why = (
                f"Eq. (15) fails (D = {eq15.half_width:.3f} m, v0 = {eq15.speed:.3g} m/s) "
                f"for ψ = {', '.join(f'{p:g}' for p in eq15.failing)} deg: C_φ = "
                f"{eq15.report.c_phi:g} N m s/rad needs more than {eq15.report.min_c_phi:.3g}"
            )
    out: dict[str, str] = dict.fromkeys(conditions, why)
    if not why:
        for v in check_all(cfg, track, conditions):
            if not v.passable:
                out[v.condition] = f"passability: {v.describe()}"
    return out


def make_plan(spec: SweepSpec, source: str, force: bool = False) -> SweepPlan:
    """Validate every point and course and check each (point, course); the trials in key
    order. Raises ConfigError / CourseError naming the field or file before anything runs."""
    pcs = point_configs(spec, source)
    texts: dict[str, str] = {}
    for c in spec.courses:
        name = course_name(c)
        if name in texts:
            raise CourseError(c, "<name>", f"two courses are called '{name}'")
        load_course(c, spec.base.robot.body_radius)  # refuses a missing or broken file
        texts[name] = course_path(c).read_text(encoding="utf-8")
    trials: list[PlannedTrial] = []
    for i, (point, cfg) in enumerate(pcs):
        params = tuple(point.items())
        for c in spec.courses:
            reasons = point_reasons(cfg, c, spec.conditions)
            for seed in spec.seeds:
                for op in spec.operators:
                    for cond in spec.conditions:
                        why = reasons[cond]
                        status: Status = "run" if not why else ("forced" if force else "refused")
                        trials.append(
                            PlannedTrial(i, params, course_name(c), seed, op, cond, status, why)
                        )
    trials.sort(key=sort_key)
    return SweepPlan(spec.paths, tuple(trials), tuple(cfg for _, cfg in pcs), texts)


def sort_key(t: PlannedTrial) -> tuple[object, ...]:
    """Rows in order: parameter values, course, seed, operator (profiles by number),
    condition."""
    return row_sort_key(dict(t.params), t.course, t.seed, t.operator, t.condition)


def row_sort_key(
    params: dict[str, object], course: str, seed: int, operator: str, condition: str
) -> tuple[object, ...]:
    def one(v: object) -> tuple[int, float, str]:
        if isinstance(v, int | float) and not isinstance(v, bool):
            return (0, float(v), "")
        return (1, 0.0, norm(v))

    op = (0, int(operator), "") if operator.isdigit() else (1, 0, operator)
    return (*(one(params[p]) for p in params), course, int(seed), op, condition)


def batches(
    plan: SweepPlan,
    todo: Sequence[PlannedTrial],
    size: int = 0,
    log_dir: str = "",
    log_runs: frozenset[str] = frozenset(),
) -> list[Batch]:
    """The trials to run (status run or forced) grouped by point and course, in plan order,
    at most `size` robots a batch (0: no cap)."""
    groups: dict[tuple[int, str], list[PlannedTrial]] = {}
    for t in todo:
        if t.status != "refused":
            groups.setdefault((t.point, t.course), []).append(t)
    out: list[Batch] = []
    for (point, course), ts in groups.items():
        step = size or len(ts)
        for k in range(0, len(ts), step):
            chunk = tuple(ts[k : k + step])
            logged = tuple(t.run_id for t in chunk if t.run_id in log_runs)
            out.append(
                Batch(
                    index=len(out),
                    config_json=plan.configs[point].model_dump_json(),
                    course_text=plan.course_texts[course],
                    trials=chunk,
                    log_dir=log_dir if logged else "",
                    log_runs=logged,
                )
            )
    return out


def with_die_once(bs: list[Batch], marker: str) -> list[Batch]:
    """The batches with the test hook set (see Batch)."""
    return [replace(b, die_once=marker) for b in bs]
