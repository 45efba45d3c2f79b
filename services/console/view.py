"""What the console page is sent: the course, the robot's outline, and the newest live state.

Pure: messages go in as they arrive (with the caller's clock), a snapshot comes out as a
JSON-ready dict. Only the newest state is kept: the page draws at its own frame rate from
whatever came last, so a slow page never receives a queue of stale frames.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from schemas.config import Config
from schemas.course import Course
from schemas.messages import IrScan, ReferenceState, RunEvent, SafetyEvent, TruthState
from services.stick.source import StickSample

Json = dict[str, Any]

LOST_AFTER = 0.5  # s without truth (simulator) or reference (controller) during a run
EVENTS_KEPT = 12  # the newest safety events a snapshot carries
WATCHED = ("simulator", "controller")  # services whose loss the page announces


def course_json(course: Course) -> Json:
    """The course's geometry for the page (m, world frame, y up)."""
    return {
        "name": course.name,
        "description": course.description,
        "walls": [[list(p) for p in w] for w in course.walls],
        "obstacles": [[list(p) for p in o] for o in course.obstacles],
        "goal": [list(p) for p in course.goal],
        "centreline": [list(p) for p in course.centreline],
        "start": [course.start.x, course.start.y, course.start.phi],
        "time_limit": course.time_limit,
    }


def robot_json(cfg: Config) -> Json:
    """The robot's outline and the limits the page draws against."""
    return {
        "body_radius": cfg.robot.body_radius,
        "half_track": cfg.robot.half_track,
        "wheel_radius": cfg.robot.wheel_radius,
        "wheel_width": cfg.robot.wheel_width,
        "sensor_radius": cfg.robot.body_radius,  # Table 1: the sensors sit at R
        "range_max": cfg.sensors.range_max,
        "tip_accel": cfg.object.tip_accel,  # g cot δ
        "topple_angle": math.pi / 2 - cfg.object.delta,
        "stick_period": cfg.timing.stick_period,
        "stick_timeout": cfg.timing.stick_timeout,
    }


@dataclass
class LiveState:
    """The newest of each topic for one robot, and what the page is told about the run."""

    hide_condition: bool = False
    truth: TruthState | None = None
    ir: IrScan | None = None
    reference: ReferenceState | None = None
    start: RunEvent | None = None
    end: RunEvent | None = None
    ready: RunEvent | None = None  # a person's next trial, announced, not yet started
    # The last trial that ended, as the page showed it, kept once the next one is announced:
    # the ready screen tells the participant how it went.
    previous: Json | None = None
    events: deque[Json] = field(default_factory=lambda: deque(maxlen=EVENTS_KEPT))
    estop: bool = False
    alive: dict[str, bool] = field(default_factory=dict)
    _heard: dict[str, float] = field(default_factory=dict)  # topic -> arrival (caller's clock)
    _events_seen: int = 0

    def on_truth(self, msg: TruthState, now: float) -> None:
        self.truth = msg
        self._heard["truth"] = now

    def on_ir(self, msg: IrScan, now: float) -> None:
        self.ir = msg

    def on_reference(self, msg: ReferenceState, now: float) -> None:
        self.reference = msg
        self._heard["reference"] = now

    def on_run(self, msg: RunEvent, now: float) -> bool:
        """A run event; True when it starts a run (the page may need a new course)."""
        if msg.kind == "ready":
            started = self.start is not None and self.start.run_id == msg.run_id
            if not started:
                self.ready = msg
                if self.end is not None:  # the last trial is over: its state goes too
                    self.previous = self._run()
                    self.start, self.end = None, None
                    self.truth, self.ir, self.reference = None, None, None
            return False
        if msg.kind == "start":
            self.start, self.end, self.ready = msg, None, None
            self.truth, self.ir, self.reference = None, None, None
            self._heard.clear()
            return True
        if msg.kind in ("goal", "timeout", "abort", "end") and self.end is None:
            self.end = msg
        return False

    def on_safety(self, msg: SafetyEvent, now: float) -> None:
        if msg.kind == "estop":
            self.estop = msg.phase != "end"
        self._events_seen += 1
        self.events.append(
            {
                "n": self._events_seen,
                "t": msg.t,
                "kind": msg.kind,
                "phase": msg.phase,
                "detail": msg.detail,
            }
        )

    def on_alive(self, service: str, up: bool) -> None:
        if service in WATCHED:
            self.alive[service] = up

    def lost(self, now: float) -> list[str]:
        """Services the page should say are lost: token gone, or silent during a run."""
        out = [s for s in WATCHED if self.alive.get(s) is False]
        running = self.start is not None and self.end is None
        for service, name in (("simulator", "truth"), ("controller", "reference")):
            at = self._heard.get(name)
            if service in out or not running:
                continue
            if at is not None and now - at > LOST_AFTER:
                out.append(service)
        return out

    def _run(self) -> Json | None:
        s = self.start
        if s is None:
            return None
        t = self.truth.t if self.truth is not None else s.t
        end = self.end
        return {
            "id": s.run_id,
            "operator": s.operator,
            "condition": None if self.hide_condition else s.condition,
            "course": s.course,
            "state": "running" if end is None else end.kind,
            "detail": "" if end is None else end.detail,
            "elapsed": max(0.0, (end.t if end is not None else t) - s.t),
            "control_time": end.t - s.t if end is not None and end.kind == "goal" else None,
            "practice": s.practice,
        }

    def _announced(self, r: RunEvent) -> Json:
        return {
            "id": r.run_id,
            "operator": r.operator,
            "condition": None if self.hide_condition else r.condition,
            "course": r.course,
            "detail": r.detail,
            "practice": r.practice,
        }

    def snapshot(self, now: float, sticks: StickSample, pages: int) -> Json:
        """The page's next frame: the newest state of everything."""
        tr, ir, ref = self.truth, self.ir, self.reference
        return {
            "type": "state",
            "truth": None if tr is None else tr.model_dump(),
            "ir": None if ir is None else {"angles": ir.angles, "ranges": ir.ranges},
            "reference": None
            if ref is None
            else {
                "v": ref.v,
                "omega": ref.omega,
                "brake": ref.brake,
                "governor": ref.governor,
                "avoidance": ref.avoidance,
                "tumble_limit": ref.tumble_limit,
                "condition": None if self.hide_condition else ref.condition,
            },
            "run": self._run(),
            "ready": None if self.ready is None else self._announced(self.ready),
            "previous": self.previous,
            "events": list(self.events),
            "estop": self.estop,
            "lost": self.lost(now),
            "sticks": {"left": sticks.left, "right": sticks.right, "deadman": sticks.deadman},
            "pages": pages,
        }
