"""Can the robot pass a course at all, per condition, before anything runs (issue 15).

Along the course's centreline up to the goal line, the robot centred on it: the noiseless IR
readings of the emulator, the Eq. (4) brake of the front half against the largest drive of
full sticks, the full-stick steady speed, and the free width (twice the distance to the
nearest wall or obstacle edge). a2/a3 brake on what their front sensors see, so a passage
can be too narrow for them however wide the robot fits; a1 (no brake) and a4 (which counts
only what lies on its outline's path) need only room for the outline, a4 with its margin.

Pure numpy, no I/O: `passability` raises nothing for a known condition (a course that
cannot be passed is a verdict), so a parameter sweep can call it per point; `refuse` turns
refusals into a CourseError for the commands that start a run.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from schemas.config import Config
from schemas.course import Course
from schemas.errors import ConfigError, CourseError
from schemas.messages import CONDITIONS, Condition
from services.layout import sensor_layout
from services.safety.rules import GoalLine
from services.simulator.ir import IrParams, cast, measure
from services.simulator.walls import Walls

FloatArray = npt.NDArray[np.float64]

SAMPLE_STEP = 0.02  # m between centreline samples
# m/s: below this full-stick speed a passage counts as impassable in practice (a 1 m stretch
# takes over 10 s; the operators' preferred speeds are several times more).
USABLE_SPEED = 0.1
# m: the heading at a sample points at the centreline this far on, as a driver turns into a
# bend before its vertex (the synthetic operator's pure-pursuit look-ahead at standstill).
# Along the segment's own heading the front sensors would face the outer wall of every bend
# from 4 cm before its vertex, and its brake (27 N in `corridor`) stop a2/a3 there, which a
# driver does not: the robot turns away. On a straight leg it is the segment's heading.
LOOK_AHEAD = 0.35
_TINY = 1e-12

Reason = Literal["", "cannot move", "cannot pass at a usable speed", "too narrow for the outline"]


@dataclass(frozen=True)
class Place:
    """A point of the centreline: arc length s from its start and position (m)."""

    s: float
    x: float
    y: float

    def __str__(self) -> str:
        return f"s = {self.s:.2f} m (x = {self.x:.3f}, y = {self.y:.3f})"


@dataclass(frozen=True)
class Profile:
    """The course along its centreline from the start to the goal line crossing, condition
    aside: per sample the place, heading (rad), front-half Eq. (4) brake (N) and free width
    (m); drive (N) and C_v (N s/m) of full sticks."""

    course: str
    s: FloatArray
    x: FloatArray
    y: FloatArray
    heading: FloatArray
    ranges: FloatArray  # (K, 4m) readings, NaN = nothing in range
    brake: FloatArray
    free_width: FloatArray
    drive: float
    c_v: float

    def place(self, i: int) -> Place:
        return Place(float(self.s[i]), float(self.x[i]), float(self.y[i]))

    @property
    def speed(self) -> FloatArray:
        """Full-stick steady speed under the brake, m/s: max(0, drive − brake)/C_v."""
        out: FloatArray = np.maximum(self.drive - self.brake, 0.0) / self.c_v
        return out

    @property
    def narrowest(self) -> int:
        """Index of the narrowest sample (the first of equal ones, rounding aside)."""
        w = self.free_width
        return int(np.flatnonzero(w <= w.min() + 1e-9)[0])


@dataclass(frozen=True)
class Passability:
    """One condition's verdict on a course.

    `place` is where it fails (first place the robot cannot move, the narrowest place too
    narrow for the outline, or the slowest place), or the worst place when it passes
    (slowest in a2/a3, narrowest in a1/a4); brake, speed and free width are those there.
    peak_brake/peak_place: the largest Eq. (4) brake of the course (reported for a4 too,
    which does not judge by it; 0 in a1, which has none).
    """

    course: str
    condition: Condition
    passable: bool
    reason: Reason
    place: Place
    brake: float  # N
    drive: float  # N, 2·stick_force
    speed: float  # m/s at full sticks
    usable_speed: float  # m/s
    free_width: float  # m
    needed_width: float  # m the outline needs (a4: with its side margins)
    peak_brake: float  # N
    peak_place: Place
    narrowest: Place
    narrowest_width: float  # m

    @property
    def judged_by_brake(self) -> bool:
        return self.condition in ("a2", "a3")

    def describe(self) -> str:
        """One line: verdict, place and numbers."""
        if self.passable:
            worst = "slowest" if self.judged_by_brake else "narrowest"
            head = f"{self.condition}: passable; {worst} at {self.place}"
        else:
            head = f"{self.condition}: refused, {self.reason} at {self.place}"
        fits = ">=" if self.free_width >= self.needed_width else "<"
        room = f"free width {self.free_width:.3f} m {fits} {self.needed_width:.3f} m"
        if self.judged_by_brake:
            rel = ">=" if self.brake >= self.drive else "<"
            return (
                f"{head}: Eq. (4) brake {self.brake:.2f} N {rel} full-stick drive "
                f"{self.drive:.2f} N, full-stick speed {self.speed:.3f} m/s (usable from "
                f"{self.usable_speed:g} m/s); {room} the outline needs"
            )
        if self.condition == "a1":
            return f"{head}: {room} the outline needs; full-stick speed {self.speed:.3f} m/s"
        eq4 = (
            f"Eq. (4) alone would brake up to {self.peak_brake:.2f} N at {self.peak_place}"
            if self.peak_brake > 0.0
            else "Eq. (4) alone would not brake"
        )
        return f"{head}: {room} its outline's path needs; {eq4} (a4 does not brake by it)"


def needed_width(cfg: Config, condition: Condition) -> float:
    """m of free width a condition needs: the outline's, 2·half_width (the tyres' circles);
    a4 also keeps clear of what lies ahead within side_reach + governor_side_margin of its
    line of travel (services.controller.reference's band), so a narrower passage stops it."""
    half = cfg.robot.half_width
    if condition == "a4":
        half = max(half, cfg.robot.side_reach + cfg.reference.governor_side_margin)
    return 2.0 * half


def course_profile(cfg: Config, course: Course, step: float = SAMPLE_STEP) -> Profile:
    """Sample `course` every `step` m of its centreline up to the goal line (and at its
    vertices): IR readings, front-half Eq. (4) brake and free width at each sample."""
    line = _distinct(np.asarray(course.centreline, dtype=np.float64))
    seg = np.diff(line, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(length)])
    end, goal_leg = _goal_crossing(course, line, cum)
    s = np.unique(np.concatenate([np.arange(0.0, end, step), cum[cum < end], [end]]))
    pts, _ = _point_at(line, cum, s)
    ahead, _ = _point_at(line, cum, s + LOOK_AHEAD)
    heading = np.arctan2(ahead[:, 1] - pts[:, 1], ahead[:, 0] - pts[:, 0])
    if len(line) < 2:  # a centreline of one point: the start pose's heading
        heading = np.full(s.shape, course.start.phi)

    ir = replace(IrParams.from_config(cfg), noise_sd=0.0)
    walls = Walls.from_course(course)
    true = cast(ir, walls, pts[:, 0], pts[:, 1], heading, cull=False)
    ranges = measure(ir, true, np.random.default_rng(0))  # noiseless: clamps, NaN beyond
    r = cfg.reference
    front = ranges[:, : 2 * sensor_layout(cfg).m]
    seen = np.isfinite(front)
    inv = np.where(seen, np.power(np.where(seen, front, 1.0), -1.0 / r.n), 0.0)
    brake = r.beta * inv.sum(axis=1)

    # On the leg that crosses the goal line, what lies beyond it does not count.
    gl = GoalLine(course)
    beyond_n = np.zeros_like(pts)
    if goal_leg is not None:
        beyond_n[s >= cum[goal_leg]] = (-gl.nx, -gl.ny)
    free = _free_width(pts, heading, course.segments, beyond_n, np.array([gl.ax, gl.ay]))
    return Profile(
        course=course.name,
        s=s,
        x=pts[:, 0].copy(),
        y=pts[:, 1].copy(),
        heading=heading,
        ranges=ranges,
        brake=brake,
        free_width=free,
        drive=2.0 * r.stick_force,
        c_v=r.c_v,
    )


def judge(profile: Profile, cfg: Config, condition: Condition) -> Passability:
    """The verdict of `condition` on a profile (see `Passability`)."""
    if condition not in CONDITIONS:
        raise ConfigError(
            "condition", condition, f"unknown condition (use {', '.join(CONDITIONS)})"
        )
    p = profile
    need = needed_width(cfg, condition)
    by_brake = condition in ("a2", "a3")
    brake = p.brake if condition != "a1" else np.zeros_like(p.brake)
    speed = p.speed if by_brake else np.full(p.s.shape, p.drive / p.c_v)
    narrow = p.narrowest
    reason: Reason = ""
    blocked = np.flatnonzero(brake >= p.drive) if by_brake else np.zeros(0, dtype=np.intp)
    if blocked.size:
        i, reason = int(blocked[0]), "cannot move"  # where the robot stops for good
    elif p.free_width[narrow] < need:
        i, reason = narrow, "too narrow for the outline"
    elif by_brake:
        i = int(np.argmin(speed))
        if speed[i] < USABLE_SPEED:
            reason = "cannot pass at a usable speed"
    else:
        i = narrow
    peak = int(np.argmax(brake))
    return Passability(
        course=p.course,
        condition=condition,
        passable=not reason,
        reason=reason,
        place=p.place(i),
        brake=float(brake[i]),
        drive=p.drive,
        speed=float(speed[i]),
        usable_speed=USABLE_SPEED,
        free_width=float(p.free_width[i]),
        needed_width=need,
        peak_brake=float(brake[peak]),
        peak_place=p.place(peak),
        narrowest=p.place(narrow),
        narrowest_width=float(p.free_width[narrow]),
    )


def passability(cfg: Config, course: Course, condition: Condition) -> Passability:
    """Whether `condition` can drive `course` from the start to the goal line at full sticks.

    Raises nothing for a known condition: what a sweep calls per parameter point."""
    return judge(course_profile(cfg, course), cfg, condition)


def check_all(cfg: Config, course: Course, conditions: Sequence[Condition]) -> list[Passability]:
    """`passability` of each condition, sampling the course once."""
    if not conditions:
        return []
    prof = course_profile(cfg, course)
    return [judge(prof, cfg, c) for c in conditions]


def summary(verdicts: Sequence[Passability]) -> list[str]:
    """Lines for a person: the narrowest gap, then each condition's verdict."""
    if not verdicts:
        return []
    v = verdicts[0]
    gap = f"narrowest gap {v.narrowest_width:.3f} m at {v.narrowest}"
    return [f"course '{v.course}': {gap}", *(x.describe() for x in verdicts)]


def refuse(
    cfg: Config,
    course: Course,
    conditions: Sequence[Condition],
    source: str,
    force: bool = False,
) -> list[Passability]:
    """The verdicts; unless `force`, a CourseError naming `source` (the course file), the
    conditions refused, their places and numbers, if any is refused."""
    verdicts = check_all(cfg, course, conditions)
    refused = [v for v in verdicts if not v.passable]
    if refused and not force:
        names = ", ".join(v.condition for v in refused)
        detail = "; ".join(v.describe() for v in refused)
        raise CourseError(
            source,
            "centreline",
            f"{names} cannot pass course '{course.name}': {detail}; pass --force to run it anyway",
        )
    return verdicts


def _distinct(line: FloatArray) -> FloatArray:
    """The polyline without repeated vertices."""
    keep = np.concatenate([[True], np.hypot(*np.diff(line, axis=0).T) > 1e-9])
    out: FloatArray = line[keep]
    return out


def _goal_crossing(course: Course, line: FloatArray, cum: FloatArray) -> tuple[float, int | None]:
    """Arc length where the centreline first crosses the goal line forward (the rule that
    ends a trial) and the index of that leg; the whole length and None if it never does."""
    gl = GoalLine(course)
    for k in range(len(line) - 1):
        f = gl.fraction(line[k, 0], line[k, 1], line[k + 1, 0], line[k + 1, 1])
        if f is not None:
            return float(cum[k] + f * (cum[k + 1] - cum[k])), k
    return float(cum[-1]), None


def _point_at(line: FloatArray, cum: FloatArray, s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Points at arc lengths `s`, the last leg extended straight beyond the end."""
    if len(line) < 2:
        return np.repeat(line[:1], len(s), axis=0), np.zeros(len(s))
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(line) - 2)
    seg = line[k + 1] - line[k]
    t = (s - cum[k]) / (cum[k + 1] - cum[k])
    return line[k] + t[:, None] * seg, t


def _free_width(
    pts: FloatArray, heading: FloatArray, segs: FloatArray, beyond_n: FloatArray, goal: FloatArray
) -> FloatArray:
    """2 × the distance from each point to the nearest wall or obstacle point that lies
    ahead of or abreast of it (along `heading`) and, where `beyond_n` is not zero, on the
    near side of the goal line (through `goal`, normal `beyond_n` pointing back).

    What lies behind was abreast at an earlier sample (or is behind the start: the back
    wall); each half plane clips segment a + t·e to an interval of t.
    """
    if segs.shape[0] == 0:
        return np.full(len(pts), math.inf)
    a = segs[None, :, 0, :]
    e = segs[None, :, 1, :] - a
    lo = np.zeros((len(pts), segs.shape[0]))
    hi = np.ones_like(lo)
    fwd = np.stack([np.cos(heading), np.sin(heading)], axis=1)
    for normal, origin in ((fwd, pts), (beyond_n, np.broadcast_to(goal, pts.shape))):
        n = normal[:, None, :]
        off = ((a - origin[:, None, :]) * n).sum(axis=2)  # q(t)·n − origin·n = off + t·rate
        rate = (e * n).sum(axis=2)
        with np.errstate(divide="ignore", invalid="ignore"):
            t0 = -off / rate
        lo = np.where(rate > _TINY, np.maximum(lo, t0), lo)
        hi = np.where(rate < -_TINY, np.minimum(hi, t0), hi)
        hi = np.where((np.abs(rate) <= _TINY) & (off < -1e-9), -1.0, hi)
    q = pts[:, None, :] - a
    t = (q * e).sum(axis=2) / (e * e).sum(axis=2)
    t = np.minimum(np.maximum(t, lo), hi)
    d = np.hypot(q[..., 0] - t * e[..., 0], q[..., 1] - t * e[..., 1])
    d = np.where(lo <= hi, d, np.inf)
    out: FloatArray = 2.0 * d.min(axis=1)
    return out
