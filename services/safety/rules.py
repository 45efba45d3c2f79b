"""Safety rules over the truth stream, the goal line and stale topics (online and offline).

The safety monitor feeds these message by message as they arrive; the report feeds the
same classes from a log, so that a collision or a tumble means the same thing in both.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

from schemas.config import Config
from schemas.course import Course
from schemas.errors import ConfigError
from schemas.messages import SafetyEvent, SafetyKind, TruthState

Phase = Literal["start", "end", "instant"]


@dataclass(frozen=True, slots=True)
class Occurrence:
    """Something the rules saw: `kind`, `phase` (start / end / instant) at run time `t` (s).

    `value` is the measured quantity: clearance (m) for collisions, |a| (m/s²) for tumble
    onsets, tilt (rad) for toppled, slide (m) for slips, silence (s) for stale topics.
    """

    kind: SafetyKind
    phase: Phase
    t: float
    detail: str = ""
    value: float | None = None

    def event(self, seq: int) -> SafetyEvent:
        """This occurrence as the wire message the safety monitor publishes."""
        value = self.value if self.value is None or math.isfinite(self.value) else None
        return SafetyEvent(
            seq=seq, t=self.t, kind=self.kind, phase=self.phase, detail=self.detail, value=value
        )


@dataclass(frozen=True, slots=True)
class RulesSummary:
    """What SafetyRules has seen so far (counts are of starts / instants)."""

    messages: int
    collisions: int
    first_collision_t: float | None
    tumble_onsets: int
    toppled: bool
    toppled_t: float | None
    slips: int
    min_clearance: float | None  # m, least clearance seen
    peak_accel: float  # m/s², largest |a| seen
    peak_accel_ratio: float  # peak_accel / (g cot δ)
    active: tuple[SafetyKind, ...]  # episodes still open at the last message


@dataclass(slots=True)
class _Episode:
    start: float
    extreme: float


class SafetyRules:
    """Collision, tumble onset, toppled and slip rules over TruthState messages, in order.

    Each message carries aggregates of the physics steps since the previous one
    (`peak_accel`, `min_clearance`, `sliding`), so an episode starts at the first message
    whose interval contains it and ends at the first message that is clear at its own time.
    A touch that begins and ends between two messages gives a start and an end at the same t.
    """

    def __init__(self, cfg: Config) -> None:
        self.tip_accel = cfg.object.tip_accel  # g cot δ, m/s² (Eq. 18)
        self._collision: _Episode | None = None
        self._tumble: _Episode | None = None
        self._slip: _Episode | None = None
        self._toppled_t: float | None = None
        self._counts = {"collision": 0, "tumble_onset": 0, "slip": 0}
        self._first_collision: float | None = None
        self._messages = 0
        self._min_clearance: float | None = None
        self._peak_accel = 0.0

    def feed(self, truth: TruthState) -> list[Occurrence]:
        """Occurrences that begin or end with this message (empty most of the time)."""
        t = truth.t
        out: list[Occurrence] = []
        self._messages += 1

        clearance = truth.clearance
        if truth.min_clearance is not None:
            clearance = min(clearance, truth.min_clearance)
        touching_now = truth.contact or truth.clearance <= 0.0
        if self._min_clearance is None or clearance < self._min_clearance:
            self._min_clearance = clearance
        ep = self._collision
        if ep is None and (touching_now or clearance <= 0.0):
            ep = self._collision = _Episode(t, clearance)
            self._counts["collision"] += 1
            if self._first_collision is None:
                self._first_collision = t
            why = "contact" if truth.contact else "touch"
            out.append(
                Occurrence(
                    "collision", "start", t, f"{why}, clearance {clearance:.4f} m", clearance
                )
            )
        if ep is not None:
            ep.extreme = min(ep.extreme, clearance)
            if not touching_now:
                out.append(
                    Occurrence(
                        "collision",
                        "end",
                        t,
                        f"clear after {t - ep.start:.3f} s, least clearance {ep.extreme:.4f} m",
                        ep.extreme,
                    )
                )
                self._collision = None

        a_now = abs(truth.accel)
        a_peak = max(a_now, truth.peak_accel)
        self._peak_accel = max(self._peak_accel, a_peak)
        tep = self._tumble
        if tep is None and a_peak > self.tip_accel:
            tep = self._tumble = _Episode(t, a_peak)
            self._counts["tumble_onset"] += 1
            out.append(
                Occurrence(
                    "tumble_onset",
                    "start",
                    t,
                    f"|a| {a_peak:.3f} m/s² > g cot δ = {self.tip_accel:.3f} m/s²",
                    a_peak,
                )
            )
        if tep is not None:
            tep.extreme = max(tep.extreme, a_peak)
            if a_now <= self.tip_accel:
                out.append(
                    Occurrence(
                        "tumble_onset",
                        "end",
                        t,
                        f"|a| back under g cot δ after {t - tep.start:.3f} s, "
                        f"peak {tep.extreme:.3f} m/s²",
                        tep.extreme,
                    )
                )
                self._tumble = None

        if truth.toppled and self._toppled_t is None:
            self._toppled_t = t
            out.append(
                Occurrence(
                    "toppled",
                    "instant",
                    t,
                    f"object toppled, tilt {truth.tilt:.3f} rad",
                    truth.tilt,
                )
            )

        sep = self._slip
        if sep is None and truth.sliding:
            self._slip = _Episode(t, truth.slide)
            self._counts["slip"] += 1
            out.append(
                Occurrence(
                    "slip", "start", t, f"object slides, at {truth.slide:.4f} m", truth.slide
                )
            )
        elif sep is not None and not truth.sliding:
            out.append(
                Occurrence(
                    "slip",
                    "end",
                    t,
                    f"object rests after {t - sep.start:.3f} s, at {truth.slide:.4f} m",
                    truth.slide,
                )
            )
            self._slip = None
        return out

    def summary(self) -> RulesSummary:
        """Counts and extremes of everything fed so far."""
        active: list[SafetyKind] = []
        if self._collision is not None:
            active.append("collision")
        if self._tumble is not None:
            active.append("tumble_onset")
        if self._slip is not None:
            active.append("slip")
        return RulesSummary(
            messages=self._messages,
            collisions=self._counts["collision"],
            first_collision_t=self._first_collision,
            tumble_onsets=self._counts["tumble_onset"],
            toppled=self._toppled_t is not None,
            toppled_t=self._toppled_t,
            slips=self._counts["slip"],
            min_clearance=self._min_clearance,
            peak_accel=self._peak_accel,
            peak_accel_ratio=self._peak_accel / self.tip_accel,
            active=tuple(active),
        )


class GoalLine:
    """The course's goal segment and the direction in which crossing it counts.

    Forward is the direction of the centreline where it crosses the goal (or, when it does
    not, from the start pose toward the goal's midpoint).
    """

    def __init__(self, course: Course) -> None:
        (self.ax, self.ay), (gx1, gy1) = course.goal
        self.ex, self.ey = gx1 - self.ax, gy1 - self.ay  # along the goal segment, m
        dx, dy = _course_direction(course)
        sign = 1.0 if -self.ey * dx + self.ex * dy >= 0.0 else -1.0
        self.nx, self.ny = -sign * self.ey, sign * self.ex  # normal pointing forward

    def side(self, x: float, y: float) -> float:
        """Signed, scaled distance from the goal line: < 0 before it, >= 0 on or past it."""
        return self.nx * (x - self.ax) + self.ny * (y - self.ay)

    def fraction(self, x0: float, y0: float, x1: float, y1: float) -> float | None:
        """Where along the step (x0, y0) -> (x1, y1) it crosses forward, in [0, 1], or None."""
        s0 = self.side(x0, y0)
        s1 = self.side(x1, y1)
        if not (s0 < 0.0 <= s1):
            return None
        f = s0 / (s0 - s1)
        px = x0 + f * (x1 - x0) - self.ax
        py = y0 + f * (y1 - y0) - self.ay
        u = (px * self.ex + py * self.ey) / (self.ex * self.ex + self.ey * self.ey)
        return f if 0.0 <= u <= 1.0 else None

    def crossed(self, x0: float, y0: float, x1: float, y1: float) -> bool:
        """Does the centre's step (x0, y0) -> (x1, y1) cross the goal segment forward?"""
        return self.fraction(x0, y0, x1, y1) is not None


def _course_direction(course: Course) -> tuple[float, float]:
    (gx0, gy0), (gx1, gy1) = course.goal
    ex, ey = gx1 - gx0, gy1 - gy0
    for (px, py), (qx, qy) in itertools.pairwise(course.centreline):
        dx, dy = qx - px, qy - py
        den = dx * ey - dy * ex
        if den == 0.0:
            continue
        wx, wy = gx0 - px, gy0 - py
        s = (wx * ey - wy * ex) / den
        u = (wx * dy - wy * dx) / den
        if 0.0 <= s <= 1.0 and 0.0 <= u <= 1.0:
            return dx, dy
    return (gx0 + gx1) / 2.0 - course.start.x, (gy0 + gy1) / 2.0 - course.start.y


class GoalWatch:
    """Incremental goal detection over centre positions: the crossing time, once."""

    def __init__(self, line: GoalLine) -> None:
        self.line = line
        self.time: float | None = None
        self._prev: tuple[float, float, float] | None = None

    def feed(self, t: float, x: float, y: float) -> float | None:
        """The crossing time (s, interpolated along the step) when this step crosses first."""
        prev = self._prev
        self._prev = (t, x, y)
        if self.time is not None or prev is None:
            return None
        t0, x0, y0 = prev
        f = self.line.fraction(x0, y0, x, y)
        if f is None:
            return None
        self.time = t0 + f * (t - t0)
        return self.time


class StaleWatch:
    """Per-topic silence: a stale start once when a topic is quiet for its timeout (s).

    Pure: the caller passes `now` (s). A topic never seen is timed from the first call.
    The end of a stale episode is reported by the next `check`, at the time it came back.

    `max_gap` (s): checks further apart than this mean the watcher itself was not running (a
    starved process hears nothing either); the time past it is not counted as anyone's
    silence, so a busy machine does not make the monitor e-stop a robot that was talking all
    along. `blind` sums that time.
    """

    def __init__(self, timeouts: Mapping[str, float], max_gap: float | None = None) -> None:
        for name, timeout in timeouts.items():
            if not (timeout > 0.0 and math.isfinite(timeout)):
                raise ConfigError("stale timeouts", name, f"must be a positive time, got {timeout}")
        if max_gap is not None and not (max_gap > 0.0 and math.isfinite(max_gap)):
            raise ConfigError("stale watch", "max_gap", f"must be a positive time, got {max_gap}")
        self.timeouts = dict(timeouts)
        self.max_gap = max_gap
        self.blind = 0.0
        self._checked: float | None = None
        self._origin: float | None = None
        self._last: dict[str, float] = {}
        self._stale: dict[str, float] = {}  # topic -> when it was last heard of
        self._ends: list[Occurrence] = []

    @property
    def stale(self) -> frozenset[str]:
        """Topics that are stale now."""
        return frozenset(self._stale)

    def seen(self, topic: str, now: float) -> None:
        """A message on `topic` arrived at `now`."""
        if self._origin is None:
            self._origin = now
        if topic not in self.timeouts:
            return
        since = self._stale.pop(topic, None)
        if since is not None:
            gap = now - since
            self._ends.append(
                Occurrence("stale", "end", now, f"{topic}: back after {gap:.3f} s", gap)
            )
        self._last[topic] = now

    def check(self, now: float) -> list[Occurrence]:
        """Ends since the last check, then a start for each topic that has just gone stale."""
        if self._origin is None:
            self._origin = now
        if self.max_gap is not None and self._checked is not None:
            lost = now - self._checked - self.max_gap
            if lost > 0.0:
                self.blind += lost
                self._origin += lost
                for topic in self._last:
                    self._last[topic] = min(now, self._last[topic] + lost)
        self._checked = now
        out, self._ends = self._ends, []
        for topic, timeout in self.timeouts.items():
            if topic in self._stale:
                continue
            last = self._last.get(topic, self._origin)
            age = now - last
            if age >= timeout:
                self._stale[topic] = last
                out.append(
                    Occurrence(
                        "stale",
                        "start",
                        now,
                        f"{topic}: no message for {age:.3f} s (timeout {timeout:g} s)",
                        age,
                    )
                )
        return out
