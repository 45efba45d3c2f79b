"""One task of a sweep: a batch of trials stepped side by side in one `run_inprocess` call,
each judged with the report's SafetyRules, as table rows. `run_batch` is what a worker
process (local or Dask) runs; it is top-level and takes plain data, so it pickles.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from schemas.config import Config
from schemas.messages import TruthState
from services.controller.core import ControlStep
from services.inprocess import TrialOutcome, run_inprocess
from services.safety.rules import SafetyRules
from services.simulator.carried_object import ObjectState
from services.simulator.core import TruthRows
from services.simulator.plant import PlantState
from services.sweep.plan import Batch, PlannedTrial
from services.trial import TrialSpec

# Per-trial metrics, named as in `mrc report --format json` (services.analysis.table).
METRICS = (
    "collision", "tumble", "slip", "tumble_onset", "collisions", "finished", "control_time",
    "min_clearance", "peak_accel_ratio", "peak_horizontal_accel_ratio", "stick_reversals",
    "wheel_clearance_left", "wheel_clearance_right", "duration", "outcome",
)  # fmt: skip
IDENTITY = ("course", "seed", "operator", "condition", "point", "run_id", "status", "reason")
Row = dict[str, Any]


@dataclass(frozen=True)
class BatchResult:
    """The rows of a batch, with where and how long it ran (not part of the rows, which must
    not depend on the executor)."""

    index: int
    rows: tuple[Row, ...]
    seconds: float
    pid: int
    logs: tuple[str, ...] = ()


def trial_row(t: PlannedTrial, metrics: Row | None) -> Row:
    """A table row: parameters, identity, status and the metrics (None when not run)."""
    row: Row = dict(t.params)
    row.update(course=t.course, seed=t.seed, operator=t.operator, condition=t.condition,
               point=t.point, run_id=t.run_id, status=t.status, reason=t.reason)  # fmt: skip
    row.update(metrics if metrics is not None else dict.fromkeys(METRICS))
    return row


class _Judge:
    """Each trial as the report judges its log, which ends at the goal crossing: fed to
    SafetyRules up to it, with its peak combined horizontal acceleration, its poses (for the
    wheels' clearances), the sticks as its log records them (every stick period: the applied
    command over full deflection; for the reversals) and, every PROGRESS_DT, its position
    and whether the operator drove forward (for the stall rule)."""

    def __init__(self, cfg: Config, specs: Sequence[TrialSpec]) -> None:
        from services.analysis.metrics import PROGRESS_DT

        self.cfg = cfg
        self.rules = [SafetyRules(cfg) for _ in specs]
        b = len(specs)
        self.done = np.zeros(b, dtype=np.bool_)
        self.g0, self.g1 = (np.asarray(g, dtype=np.float64) for g in specs[0].course.goal)
        self.side = np.full(b, np.nan)
        self.peak_h = np.zeros(b)
        self.dt = cfg.timing.control_period
        self.stick_every = max(1, round(cfg.timing.stick_period / self.dt))
        self.sample_every = max(1, round(PROGRESS_DT / cfg.timing.truth_period))
        self.samples: list[np.ndarray] = []  # (b, 2) x, y every PROGRESS_DT
        self.poses: list[np.ndarray] = []  # (b, 3) x, y, phi of every truth
        self.fed = np.zeros(b, dtype=np.int64)  # truths each trial was judged on
        self.stick_t: list[float] = []  # the stick periods' times, s
        self.sticks: list[np.ndarray] = []  # (b, 2) left, right at each
        self.sticks_fed = np.zeros(b, dtype=np.int64)  # stick periods while each trial ran
        self.truths = 0
        self.centreline = specs[0].course.centreline
        self.segments = specs[0].course.segments

    def feed(self, k: int, t: float, rows: TruthRows) -> None:
        live = np.flatnonzero(~self.done)
        for i in live.tolist():
            # model_construct: the rows come from the simulator, already valid (hot path).
            self.rules[i].feed(TruthState.model_construct(seq=k, t=t, **rows.fields(i)))
        self.fed[live] += 1
        x0, y0 = np.asarray(rows.x, dtype=np.float64), np.asarray(rows.y, dtype=np.float64)
        self.poses.append(np.stack([x0, y0, np.asarray(rows.phi, dtype=np.float64)], axis=1))
        h = np.hypot(np.asarray(rows.accel), np.asarray(rows.lat_accel))
        self.peak_h[live] = np.maximum(self.peak_h[live], h[live])
        if self.truths % self.sample_every == 0:
            self.samples.append(np.stack([x0, y0], axis=1))
        self.truths += 1
        e = self.g1 - self.g0
        x, y = x0 - self.g0[0], y0 - self.g0[1]
        now = e[0] * y - e[1] * x
        along = (e[0] * x + e[1] * y) / (e @ e)
        self.done |= (self.side * now < 0.0) & (along >= 0.0) & (along <= 1.0)
        self.side = now

    def tick(self, k: int, step: ControlStep) -> None:
        """After tick k's control step: at the stick period, the sticks as the log has them
        (the applied command over full deflection, stamped t_k)."""
        if k % self.stick_every:
            return
        force = self.cfg.reference.stick_force
        self.stick_t.append(k * self.dt)
        self.sticks.append(np.clip(np.stack([step.ref.u_l, step.ref.u_r], axis=1) / force, -1, 1))
        self.sticks_fed[~self.done] += 1

    def _sticks(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Trial i's stick times, left and right, up to its goal crossing."""
        n = int(self.sticks_fed[i])
        lr = np.stack([s[i] for s in self.sticks[:n]]) if n else np.zeros((0, 2))
        return np.asarray(self.stick_t[:n]), lr[:, 0], lr[:, 1]

    def metrics(self, i: int, outcome: TrialOutcome) -> Row:
        s = self.rules[i].summary()
        finished = outcome.ended == "goal" and outcome.goal_t is not None
        collided = s.collisions > 0
        stalled = not finished and not collided and self._stalled(i, outcome)
        from services.analysis.metrics import outcome_of, stick_reversals

        left, right = self._wheel_clearances(i)
        return {
            "collision": collided,
            "tumble": s.toppled,
            "slip": s.slips > 0,
            "tumble_onset": s.tumble_onsets > 0,
            "collisions": s.collisions,
            "finished": finished,
            "control_time": outcome.goal_t if finished else None,
            "min_clearance": s.min_clearance,
            "peak_accel_ratio": s.peak_accel_ratio,
            "peak_horizontal_accel_ratio": float(self.peak_h[i]) / self.cfg.object.tip_accel,
            "stick_reversals": stick_reversals(*self._sticks(i)[1:]),
            "wheel_clearance_left": left,
            "wheel_clearance_right": right,
            "duration": outcome.end_t,
            "outcome": outcome_of(collided, finished, stalled),
        }

    def _wheel_clearances(self, i: int) -> tuple[float, float]:
        from services.analysis.footprint import least_wheel_clearances

        n = int(self.fed[i])
        pose = np.stack([p[i] for p in self.poses[:n]]) if n else np.zeros((0, 3))
        r = self.cfg.robot
        left, right = least_wheel_clearances(
            pose[:, 0], pose[:, 1], pose[:, 2], self.segments,
            r.half_track, r.wheel_radius, r.wheel_width,
        )  # fmt: skip
        return float(left), float(right)

    def _stalled(self, i: int, outcome: TrialOutcome) -> bool:
        """The report's stall rule: no progress along the centreline over STALL_TIME while
        the operator drove forward (their sticks, as the trial's log records them)."""
        from services.analysis.metrics import (
            PROGRESS_DT,
            STALL_TIME,
            driving_forward,
            first_stall,
            progress_along,
        )  # fmt: skip
        from services.operator.track import Track

        end = outcome.end_t or 0.0
        n_at = min(int(np.floor(end / PROGRESS_DT)) + 1, len(self.samples))
        xy = np.stack([s[i] for s in self.samples[:n_at]])
        t, left, right = self._sticks(i)
        at = PROGRESS_DT * np.arange(n_at, dtype=np.float64)
        held = np.ones(len(t), dtype=np.bool_)  # the log's deadman: always held
        drive = driving_forward(t, left, right, held, at, self.cfg.timing.stick_timeout)
        track = Track.from_points(self.centreline)
        s = progress_along(track, xy)
        n = round(STALL_TIME / PROGRESS_DT)
        return first_stall(s, drive, n) is not None


def _die_once(marker: str) -> None:
    """The test hook of Batch.die_once: the first caller creates the marker and dies."""
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return
    os.close(fd)
    os._exit(17)


def run_batch(batch: Batch) -> BatchResult:
    """Run a batch's trials side by side and judge each: its rows, in the batch's order."""
    if batch.die_once:
        _die_once(batch.die_once)
    t0 = time.perf_counter()
    cfg = Config.model_validate_json(batch.config_json)
    specs = [
        TrialSpec(
            run_id=t.run_id,
            robot=t.run_id,
            operator=t.operator,
            condition=t.condition,
            course_name=t.course,
            course_text=batch.course_text,
            seed=t.seed,
            body_radius=cfg.robot.body_radius,
        )
        for t in batch.trials
    ]
    judge = _Judge(cfg, specs)
    logs = None
    if batch.log_runs:
        from services.sweep.logs import TrialLogs

        chosen = [i for i, t in enumerate(batch.trials) if t.run_id in batch.log_runs]
        logs = TrialLogs(Path(batch.log_dir), cfg, specs, chosen)

    def on_truth(k: int, t: float, rows: TruthRows) -> None:
        judge.feed(k, t, rows)
        if logs is not None:
            logs.truth(k, t, rows, judge.done)

    def on_tick(k: int, t: float, plant: PlantState, obj: ObjectState, step: ControlStep) -> None:
        judge.tick(k, step)
        if logs is not None:
            logs.tick(k, t, plant, obj, step)

    outcomes = run_inprocess(cfg, specs, on_truth=on_truth, on_tick=on_tick)
    written = logs.close(outcomes) if logs is not None else []
    rows = tuple(
        trial_row(t, judge.metrics(i, o))
        for i, (t, o) in enumerate(zip(batch.trials, outcomes, strict=True))
    )
    return BatchResult(
        batch.index, rows, time.perf_counter() - t0, os.getpid(), tuple(map(str, written))
    )
