"""Per-trial metrics from the log alone, with the same SafetyRules the online monitor uses."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from schemas.config import Config
from schemas.errors import LogError
from services.analysis.trial import Trial, column
from services.operator.track import Track
from services.safety.rules import GoalLine, GoalWatch, Occurrence, SafetyRules

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

REVERSAL_BAND = 0.2  # |forward stick| below this is neither forward nor backward

# How a trial ended, in order of precedence: any collision; else the goal line crossed; else
# a stall (no progress while the operator drove forward); else the run just ran out.
Outcome = Literal["finished", "collided", "stalled", "timed_out"]
OUTCOMES: tuple[Outcome, ...] = ("finished", "collided", "stalled", "timed_out")
# A stall: over STALL_TIME the robot's arc length along the course centreline grew less than
# STALL_DISTANCE while, for more than DRIVE_FRACTION of that time, the deadman was held and
# the mean forward stick (left + right) / 2 was above DRIVE_STICK. This is what the
# obstacle brake (a2 / a3) does on a narrow course: it holds the robot at the start line
# against full forward sticks until the time limit.
STALL_TIME = 5.0  # s
STALL_DISTANCE = 0.05  # m
DRIVE_STICK = 0.3  # mean forward stick, of full deflection 1
DRIVE_FRACTION = 0.8  # of the STALL_TIME window
PROGRESS_DT = 0.1  # s between progress samples: STALL_TIME / PROGRESS_DT samples a window
PROGRESS_REACH = 0.5  # m: progress moves at most this far between samples (5 m/s)


@dataclass(frozen=True)
class TrialMetrics:
    """What Table 2 and Fig. 10 need of one trial.

    collision / tumble (the object toppled) / slip / tumble_onset (|a| > g cot δ at least
    once); control_time: run start to the goal crossing (s), None when it did not finish;
    min_clearance (m); peak_accel_ratio: max |a| / g cot δ; stick_reversals: sign changes
    of the forward command across ±0.2; duration: run start to the last truth message (s);
    peak_horizontal_accel_ratio: max of the combined horizontal acceleration
    sqrt(a² + (v ω)²) over g cot δ (the controller limits only a, Section 3.3);
    wheel_clearance_left / _right: the closest each wheel's outline came to a wall (m, 0 =
    touching or through; services.analysis.footprint); outcome: one of OUTCOMES (a collided
    trial keeps its control time if it reached the goal); stall_s / stall_t: where (m along
    the centreline) and when (s from run start) the first stall began, None without one
    (a trial that stalled and then went on to finish or collide keeps them too).
    """

    collision: bool
    tumble: bool
    slip: bool
    tumble_onset: bool
    collisions: int
    control_time: float | None
    finished: bool
    goal_t: float | None
    min_clearance: float | None
    peak_accel_ratio: float
    stick_reversals: int
    duration: float
    occurrences: tuple[Occurrence, ...]
    outcome: Outcome
    peak_horizontal_accel_ratio: float = 0.0
    wheel_clearance_left: float | None = None
    wheel_clearance_right: float | None = None
    stall_s: float | None = None
    stall_t: float | None = None


def safety_occurrences(trial: Trial, cfg: Config | None = None) -> list[Occurrence]:
    """Every occurrence of SafetyRules over the trial's truth stream."""
    rules = SafetyRules(cfg or trial.config)
    return [occ for msg in trial.truth for occ in rules.feed(msg)]


def stick_reversals(
    left: npt.NDArray[np.float64],
    right: npt.NDArray[np.float64],
    band: float = REVERSAL_BAND,
) -> int:
    """Sign changes of (left + right) / 2 between > band and < -band (inside counts as neither)."""
    fwd = (left + right) / 2.0
    sign = np.where(fwd > band, 1, np.where(fwd < -band, -1, 0))
    held = sign[sign != 0]
    return int(np.count_nonzero(held[1:] != held[:-1]))


def trial_metrics(trial: Trial, cfg: Config | None = None) -> TrialMetrics:
    """Metrics of `trial`; `cfg` defaults to the configuration recorded in the log."""
    cfg = cfg or trial.config
    if not trial.truth:
        raise LogError(str(trial.path), f"no truth messages on mrc/{trial.info.robot}/truth")
    start = trial.start_t
    rules = SafetyRules(cfg)
    goal = GoalWatch(GoalLine(trial.course))
    occurrences: list[Occurrence] = []
    for msg in trial.truth:
        occurrences.extend(rules.feed(msg))
        goal.feed(msg.t, msg.x, msg.y)
    seen = rules.summary()
    goal_t = goal.time if goal.time is not None and goal.time >= start else None

    left = column(trial.stick, "left")
    right = column(trial.stick, "right")
    held = column(trial.stick, "deadman") > 0.5  # the controller zeroes released sticks
    stall = trial_stall(trial, cfg, trial.truth[-1].t if goal_t is None else goal_t)
    outcome = outcome_of(seen.collisions > 0, goal_t is not None, stall is not None)
    return TrialMetrics(
        collision=seen.collisions > 0,
        tumble=seen.toppled,
        slip=seen.slips > 0,
        tumble_onset=seen.tumble_onsets > 0,
        collisions=seen.collisions,
        control_time=None if goal_t is None else goal_t - start,
        finished=goal_t is not None,
        goal_t=goal_t,
        min_clearance=seen.min_clearance,
        peak_accel_ratio=seen.peak_accel_ratio,
        stick_reversals=stick_reversals(np.where(held, left, 0.0), np.where(held, right, 0.0)),
        duration=trial.truth[-1].t - start,
        occurrences=tuple(occurrences),
        outcome=outcome,
        stall_t=None if stall is None else stall[0],
        stall_s=None if stall is None else stall[1],
        peak_horizontal_accel_ratio=float(
            np.max(np.hypot(column(trial.truth, "accel"), column(trial.truth, "lat_accel")))
        )
        / cfg.object.tip_accel,
        **_wheel_clearances(trial, cfg),
    )


def outcome_of(collided: bool, finished: bool, stalled: bool) -> Outcome:
    """The trial's outcome by the precedence of OUTCOMES' comment."""
    if collided:
        return "collided"
    if finished:
        return "finished"
    return "stalled" if stalled else "timed_out"


def progress_along(track: Track, xy: FloatArray, reach: float = PROGRESS_REACH) -> FloatArray:
    """Arc length (m) along `track` of each point of the path `xy` (N, 2), in order.

    Each point is projected within `reach` of the last one's arc length (the first within
    `reach` of the start), so where another leg of the course passes close by, progress
    stays on the leg the robot is driving.
    """
    s = np.empty(len(xy), dtype=np.float64)
    last = 0.0
    for i in range(len(xy)):
        got, _ = track.project(xy[i : i + 1], np.array([last - reach]), np.array([last + reach]))
        last = s[i] = float(got[0])
    return s


def held_index(t: FloatArray, at: FloatArray) -> npt.NDArray[np.intp]:
    """Index of the last sample of times `t` at or before each of `at`; -1 before the first."""
    out: npt.NDArray[np.intp] = np.searchsorted(t, at, side="right") - 1
    return out


def driving_forward(
    t: FloatArray,
    left: FloatArray,
    right: FloatArray,
    held: BoolArray,
    at: FloatArray,
    timeout: float,
) -> BoolArray:
    """Whether, at each of `at`, the stick last sent (no older than `timeout`, as the
    controller takes it) had the deadman held and (left + right) / 2 above DRIVE_STICK."""
    if not len(t):
        return np.zeros(len(at), dtype=np.bool_)
    i = held_index(t, at)
    j = np.maximum(i, 0)
    fresh = (i >= 0) & (at - t[j] <= timeout)
    out: BoolArray = fresh & held[j] & ((left[j] + right[j]) / 2.0 > DRIVE_STICK)
    return out


def first_stall(s: FloatArray, driving: BoolArray, n: int) -> int | None:
    """The first k where s[k + n] - s[k] < STALL_DISTANCE while `driving` held for more than
    DRIVE_FRACTION of samples k .. k + n - 1; None when there is none."""
    if n < 1 or len(s) <= n:
        return None
    growth = s[n:] - s[:-n]
    driven = np.concatenate([[0], np.cumsum(driving, dtype=np.int64)])
    share = (driven[n : len(s)] - driven[: len(s) - n]) / n
    hits = np.flatnonzero((growth < STALL_DISTANCE) & (share > DRIVE_FRACTION))
    return int(hits[0]) if len(hits) else None


def trial_stall(trial: Trial, cfg: Config, end: float) -> tuple[float, float] | None:
    """When (s from run start) and where (m along the centreline) the trial's first stall
    began, looking from its run start to `end` (run time, s); None when it did not stall."""
    start = trial.start_t
    at = start + PROGRESS_DT * np.arange(max(0, int(np.floor((end - start) / PROGRESS_DT))) + 1)
    try:
        track = Track.from_points(trial.course.centreline)
    except ValueError as exc:
        raise LogError(str(trial.path), f"course.yaml centreline: {exc}") from exc
    tt = column(trial.truth, "t")
    k = np.maximum(held_index(tt, at), 0)
    xy = np.stack([column(trial.truth, "x")[k], column(trial.truth, "y")[k]], axis=1)
    s = progress_along(track, xy)
    drive = driving_forward(
        column(trial.stick, "t"), column(trial.stick, "left"), column(trial.stick, "right"),
        column(trial.stick, "deadman") > 0.5, at, cfg.timing.stick_timeout,
    )  # fmt: skip
    i = first_stall(s, drive, round(STALL_TIME / PROGRESS_DT))
    return None if i is None else (float(at[i] - start), float(s[i]))


def _wheel_clearances(trial: Trial, cfg: Config) -> dict[str, float | None]:
    """The least distance of each wheel to a wall over the run (from its start)."""
    from services.analysis.footprint import least_wheel_clearances

    truth = [m for m in trial.truth if m.t >= trial.start_t] or list(trial.truth)
    r = cfg.robot
    left, right = least_wheel_clearances(
        column(truth, "x"), column(truth, "y"), column(truth, "phi"), trial.course.segments,
        r.half_track, r.wheel_radius, r.wheel_width,
    )  # fmt: skip
    return {"wheel_clearance_left": left, "wheel_clearance_right": right}
