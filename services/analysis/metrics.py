"""Per-trial metrics from the log alone, with the same SafetyRules the online monitor uses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from schemas.config import Config
from schemas.errors import LogError
from services.analysis.trial import Trial, column
from services.safety.rules import GoalLine, GoalWatch, Occurrence, SafetyRules

REVERSAL_BAND = 0.2  # |forward stick| below this is neither forward nor backward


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
    touching or through; services.analysis.footprint).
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
    peak_horizontal_accel_ratio: float = 0.0
    wheel_clearance_left: float | None = None
    wheel_clearance_right: float | None = None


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
        peak_horizontal_accel_ratio=float(
            np.max(np.hypot(column(trial.truth, "accel"), column(trial.truth, "lat_accel")))
        )
        / cfg.object.tip_accel,
        **_wheel_clearances(trial, cfg),
    )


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
