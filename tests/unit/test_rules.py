"""Safety rules against hand-built truth streams: exact samples, thresholds, goal, stale."""

from __future__ import annotations

import math
from typing import Any

import pytest

from schemas.config import Config, G
from schemas.course import Course, load_course
from schemas.errors import ConfigError
from schemas.messages import TruthState
from services.safety import GoalLine, GoalWatch, Occurrence, SafetyRules, StaleWatch

CFG = Config()
DT = 0.005


def truth(i: int, **kw: Any) -> TruthState:
    zero = ("x", "y", "phi", "v", "omega", "accel", "lat_accel", "tilt", "slide")
    base: dict[str, Any] = dict.fromkeys(zero, 0.0)
    base.update(seq=i, t=i * DT, toppled=False, contact=False, clearance=0.2)
    base.update(kw)
    return TruthState(**base)


def run(rules: SafetyRules, stream: list[TruthState]) -> list[tuple[int, Occurrence]]:
    return [(msg.seq, occ) for msg in stream for occ in rules.feed(msg)]


def test_collision_starts_and_ends_at_the_crossing_samples() -> None:
    clear = [0.05, 0.01, 0.0, -0.002, -0.001, 0.003, 0.02, -0.01, 0.04]
    got = run(SafetyRules(CFG), [truth(i, clearance=c) for i, c in enumerate(clear)])
    assert [(i, o.kind, o.phase) for i, o in got] == [
        (2, "collision", "start"),
        (5, "collision", "end"),
        (7, "collision", "start"),
        (8, "collision", "end"),
    ]
    assert got[0][1].t == pytest.approx(2 * DT)
    assert got[1][1].value == pytest.approx(-0.002)  # least clearance of the episode


def test_collision_by_contact_flag_and_between_samples() -> None:
    rules = SafetyRules(CFG)
    stream = [
        truth(0, clearance=0.01),
        truth(1, clearance=0.004, min_clearance=-0.001),  # touched and left between samples
        truth(2, clearance=0.01),
        truth(3, clearance=0.001, contact=True),
        truth(4, clearance=0.001, contact=True),
        truth(5, clearance=0.002),
    ]
    got = [(i, o.phase) for i, o in run(rules, stream)]
    assert got == [(1, "start"), (1, "end"), (3, "start"), (5, "end")]
    s = rules.summary()
    assert s.collisions == 2
    assert s.first_collision_t == pytest.approx(DT)
    assert s.min_clearance == pytest.approx(-0.001)
    assert s.active == ()


def test_tumble_onset_threshold_is_g_cot_delta() -> None:
    rules = SafetyRules(CFG)
    tip = G / math.tan(math.radians(75.0))
    assert rules.tip_accel == pytest.approx(tip)
    assert tip == pytest.approx(2.6286, abs=1e-4)
    stream = [
        truth(0, accel=tip),  # at the threshold: not yet
        truth(1, accel=-tip * 1.001),  # braking counts too
        truth(2, accel=tip * 1.2),
        truth(3, accel=1.0),
        truth(4, accel=1.0, peak_accel=tip * 1.5),  # a spike between samples
        truth(5, accel=0.5),
    ]
    got = [(i, o.phase, o.value) for i, o in run(rules, stream) if o.kind == "tumble_onset"]
    assert [(i, p) for i, p, _ in got] == [(1, "start"), (3, "end"), (4, "start"), (4, "end")]
    assert got[1][2] == pytest.approx(tip * 1.2)  # episode peak
    s = rules.summary()
    assert s.tumble_onsets == 2
    assert s.peak_accel_ratio == pytest.approx(1.5)


def test_toppled_once_and_slip() -> None:
    rules = SafetyRules(CFG)
    stream = [
        truth(0),
        truth(1, sliding=True, slide=0.001),
        truth(2, sliding=True, slide=0.004),
        truth(3, sliding=False, slide=0.005),
        truth(4, toppled=True, tilt=0.26),
        truth(5, toppled=True, tilt=0.3),
        truth(6, toppled=True, tilt=0.3, sliding=True),
    ]
    got = [(i, o.kind, o.phase) for i, o in run(rules, stream)]
    assert got == [
        (1, "slip", "start"),
        (3, "slip", "end"),
        (4, "toppled", "instant"),
        (6, "slip", "start"),
    ]
    s = rules.summary()
    assert (s.toppled, s.toppled_t, s.slips, s.active) == (True, 4 * DT, 2, ("slip",))


def test_occurrence_as_safety_event() -> None:
    occ = Occurrence("collision", "start", 1.5, "touch", -0.01)
    ev = occ.event(seq=7)
    assert (ev.seq, ev.t, ev.kind, ev.phase, ev.detail, ev.value) == (
        7, 1.5, "collision", "start", "touch", -0.01,
    )  # fmt: skip


def straight() -> Course:
    return Course.model_validate(
        {
            "name": "straight",
            "walls": [[[-0.5, 0.5], [10.0, 0.5]], [[-0.5, -0.5], [10.0, -0.5]]],
            "start": {"x": 0.0, "y": 0.0},
            "goal": [[5.0, 0.5], [5.0, -0.5]],  # drawn right to left: direction from the course
            "centreline": [[0.0, 0.0], [10.0, 0.0]],
        }
    )


def test_goal_line_direction_and_extent() -> None:
    line = GoalLine(straight())
    assert line.crossed(4.9, 0.0, 5.1, 0.0)
    assert not line.crossed(5.1, 0.0, 4.9, 0.0)  # backwards
    assert not line.crossed(4.9, 0.7, 5.1, 0.7)  # beside the goal segment
    assert not line.crossed(4.0, 0.0, 4.9, 0.0)
    assert line.crossed(4.9, 0.0, 5.0, 0.0)  # reaching the line counts, once
    assert not line.crossed(5.0, 0.0, 5.1, 0.0)
    corridor = GoalLine(load_course("corridor"))  # goal at x = 6, travelled along +x
    assert corridor.crossed(5.99, 2.0, 6.01, 2.1)
    assert not corridor.crossed(6.01, 2.0, 5.99, 2.0)


def test_goal_watch_interpolates_the_crossing_time_once() -> None:
    watch = GoalWatch(GoalLine(straight()))
    assert watch.feed(1.0, 4.98, 0.1) is None
    t = watch.feed(1.01, 5.03, 0.1)  # 2/5 of the step is before the line
    assert t == pytest.approx(1.004, abs=1e-12)
    assert watch.feed(1.02, 4.9, 0.1) is None
    assert watch.feed(1.03, 5.2, 0.1) is None  # crossing again is not news
    assert watch.time == pytest.approx(1.004, abs=1e-12)


def test_stale_timing() -> None:
    watch = StaleWatch({"truth": 0.25, "stick": 0.1})
    watch.seen("truth", 0.0)  # the watch's clock starts here
    watch.seen("other", 0.0)  # not watched: ignored
    assert watch.check(0.09) == []
    (s1,) = watch.check(0.1)  # stick never came: timed from the start
    assert (s1.kind, s1.phase, s1.t, s1.value) == ("stale", "start", 0.1, 0.1)
    assert "stick" in s1.detail
    watch.seen("truth", 0.2)
    assert watch.check(0.44) == []  # once per episode
    (s2,) = watch.check(0.45)
    assert s2.phase == "start"
    assert "truth" in s2.detail
    assert s2.value == pytest.approx(0.25)
    assert watch.stale == {"truth", "stick"}
    watch.seen("truth", 0.6)
    (e,) = watch.check(0.61)
    assert (e.phase, e.t) == ("end", 0.6)
    assert e.value == pytest.approx(0.4)
    assert watch.stale == {"stick"}
    (s3,) = watch.check(0.85)  # quiet again for 0.25 s after it came back
    assert s3.t == 0.85


def test_a_watcher_that_did_not_run_does_not_call_the_others_silent() -> None:
    """Checks 20 ms apart; then the watcher's own process is starved for 0.4 s (on a loaded
    machine it hears nothing either): not a stale topic. A topic that stays silent after the
    watcher is back is stale once its timeout has passed in time the watcher saw."""
    watch = StaleWatch({"truth": 0.25}, max_gap=0.1)
    t = 0.0
    while t < 1.0:
        watch.seen("truth", t)
        assert watch.check(t) == []
        t = round(t + 0.02, 10)
    assert watch.check(1.0 + 0.4) == []  # the last truth at 0.98: 0.42 s, 0.32 of them blind
    assert watch.blind == pytest.approx(1.4 - 0.98 - 0.1)
    watch.seen("truth", 1.41)
    for k in range(1, 12):
        assert watch.check(1.41 + 0.02 * k) == []
    (s,) = watch.check(1.41 + 0.26)  # silent for 0.26 s the watcher saw
    assert (s.kind, s.phase) == ("stale", "start")
    assert watch.stale == {"truth"}
    unwatched = StaleWatch({"truth": 0.25})  # no max_gap: every second counts
    unwatched.seen("truth", 0.0)
    assert [o.phase for o in unwatched.check(0.4)] == ["start"]


def test_stale_refuses_bad_timeouts() -> None:
    with pytest.raises(ConfigError, match="truth"):
        StaleWatch({"truth": 0.0})
    with pytest.raises(ConfigError, match="max_gap"):
        StaleWatch({"truth": 0.25}, max_gap=float("nan"))
