"""The console service: the stick reader whose source is a person at a web page.

It is `stick` on the bus (the stick user under --secure, the stick token for the safety
monitor) for one robot, and publishes that robot's sticks at the stick period from the page
that drives; the page sees `truth`, `ir`, `reference`, `safety` and `run` live.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel, ConfigDict

from schemas.config import Config
from schemas.course import load_course, load_course_text
from schemas.errors import MrcError
from schemas.messages import IrScan, ReferenceState, RunEvent, SafetyEvent, StickInput, TruthState
from schemas.topics import alive_wildcard, parse_alive
from services.console.seat import Seat, StickInputError, parse_sticks
from services.console.server import Access, ConsoleServer
from services.console.view import LiveState, course_json, robot_json
from services.runner import Node, Rate, StopFlag, TopicPublisher
from services.stick.source import RELEASED, StickSample

DEFAULT_PORT = 8090


class ConsoleSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    robot: str = "r1"
    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    token: str | None = None  # required beyond loopback (made up when not given)
    course: str = "corridor"  # drawn until a run start brings the course it runs
    hide_condition: bool = False  # a study that keeps the condition from the participant
    frame_rate: float = 60.0  # Hz: the most frames a page is sent


@dataclass
class _Stats:
    frames: int = 0
    stick_messages: int = 0


class ConsoleService:
    name = "stick"

    def __init__(self, settings: ConsoleSettings, cfg: Config) -> None:
        self.s = settings
        self.cfg = cfg
        self._lock = threading.Lock()
        self.seat = Seat(timeout=cfg.timing.stick_timeout)
        self.live = LiveState(hide_condition=settings.hide_condition)
        course = load_course(settings.course, cfg.robot.body_radius)
        self._course = course_json(course)
        self._course_version = 0
        self._robot = robot_json(cfg)
        self._sent_version: dict[str, int] = {}
        self._pub: TopicPublisher[StickInput] | None = None
        self._run_pub: TopicPublisher[RunEvent] | None = None
        self._node: Node | None = None
        self.access = Access.make(settings.host, settings.port, settings.token)
        self.server: ConsoleServer | None = None
        self.stats = _Stats()
        self.url = ""

    # --- bus side -----------------------------------------------------------------------
    def setup(self, node: Node) -> None:
        self._node = node
        robots = (self.s.robot,)
        self._pub = node.publisher("stick", robot=self.s.robot)
        self._run_pub = node.publisher("run", robot=self.s.robot)
        node.subscribe_robots("truth", TruthState, self._on_truth, robots)
        node.subscribe_robots("ir", IrScan, self._on_ir, robots)
        node.subscribe_robots("reference", ReferenceState, self._on_reference, robots)
        node.subscribe_robots("safety", SafetyEvent, self._on_safety, robots)
        node.subscribe_robots("run", RunEvent, self._on_run, robots)
        node.bus.watch_alive(alive_wildcard(self.s.robot), self._on_alive)

    def _on_truth(self, robot: str, msg: TruthState) -> None:
        with self._lock:
            self.live.on_truth(msg, time.monotonic())

    def _on_ir(self, robot: str, msg: IrScan) -> None:
        with self._lock:
            self.live.on_ir(msg, time.monotonic())

    def _on_reference(self, robot: str, msg: ReferenceState) -> None:
        with self._lock:
            self.live.on_reference(msg, time.monotonic())

    def _on_safety(self, robot: str, msg: SafetyEvent) -> None:
        with self._lock:
            self.live.on_safety(msg, time.monotonic())

    def _on_run(self, robot: str, msg: RunEvent) -> None:
        course = None
        if msg.kind == "start" and msg.course_text:
            try:
                course = load_course_text(msg.course_text, "run start", self.cfg.robot.body_radius)
            except MrcError as exc:
                if self._node is not None:
                    self._node.log.warning("run %s: course not drawn: %s", msg.run_id, exc)
        with self._lock:
            if self.live.on_run(msg, time.monotonic()) and course is not None:
                self._course = course_json(course)
                self._course_version += 1
        if msg.kind == "start" and self._node is not None:
            self._node.epoch = time.monotonic()  # stamped from the run's start, as the others

    def _on_alive(self, key: str, up: bool) -> None:
        parsed = parse_alive(key)
        if parsed is None:
            return
        with self._lock:
            self.live.on_alive(parsed[1], up)

    # --- page side (the web server's thread) -----------------------------------------
    def join(self, page: str) -> dict[str, Any]:
        with self._lock:
            drives = self.seat.join(page)
            self._sent_version[page] = self._course_version
            return {
                "type": "hello",
                "page": page,
                "robot": self.s.robot,
                "drives": drives,
                "course": self._course,
                "geometry": self._robot,
                "hide_condition": self.s.hide_condition,
            }

    def leave(self, page: str) -> None:
        with self._lock:
            self.seat.leave(page)
            self._sent_version.pop(page, None)

    def on_page_message(self, page: str, msg: dict[str, Any]) -> None:
        kind = msg.get("type")
        if kind == "sticks":
            sample = parse_sticks(msg)
            with self._lock:
                self.seat.feed(page, sample, time.monotonic())
                self.stats.stick_messages += 1
        elif kind == "release":
            with self._lock:
                self.seat.release(page)
        elif kind in ("start", "abort"):
            self._run_control(page, kind)
        else:
            raise StickInputError(f"field 'type': unknown message type {kind!r}")

    def _run_control(self, page: str, kind: str) -> None:
        """The driving page's Start (the announced trial may begin: `go`) or Abort (the
        running trial ends: `abort`); from a watching page, or with nothing to start or
        end, ignored."""
        with self._lock:
            if page != self.seat.driver or self._node is None or self._run_pub is None:
                return
            if kind == "start":
                base, detail = self.live.ready, "the participant pressed Start"
            else:
                running = self.live.start is not None and self.live.end is None
                base, detail = (self.live.start if running else None), "aborted at the console"
            if base is None:
                return
            ev = base.model_copy(
                update={
                    "seq": self._run_pub.next_seq(),
                    "t": self._node.now(),
                    "kind": "go" if kind == "start" else "abort",
                    "detail": detail,
                    "course_text": "",
                    "config_json": "",
                }
            )
            if kind == "start":
                self.live.ready = None  # shown as starting until the run's start comes
        self._node.log.info("run %s: %s (%s)", ev.run_id, ev.kind, detail)
        self._run_pub.put(ev)

    def frame(self, page: str) -> str:
        now = time.monotonic()
        with self._lock:
            state = self.live.snapshot(now, self._published(now), self.seat.pages)
            state["drives"] = self.seat.driver == page
            state["driver_present"] = self.seat.driver is not None
            if self._sent_version.get(page, self._course_version) != self._course_version:
                self._sent_version[page] = self._course_version
                state["course"] = self._course
            self.stats.frames += 1
        return json.dumps(state)

    def _published(self, now: float) -> StickSample:
        """What goes out on `stick` now (caller holds the lock): the driver's fresh sticks
        while the deadman is held, else an explicit release."""
        sample = self.seat.sample(now)
        return sample if sample.deadman else RELEASED

    # --- the service's own loop ----------------------------------------------------------
    def run(self, node: Node, stop: StopFlag) -> None:
        self.server = ConsoleServer(self.access, self, self.s.frame_rate)
        self.server.start()
        self.url = self.access.url(self.server.port)
        node.log.info("console for %s: open %s", self.s.robot, self.url)
        print(f"console for {self.s.robot}: open {self.url}", flush=True)
        rate = Rate(self.cfg.timing.stick_period)
        try:
            while not stop:
                if not rate.sleep():
                    node.counters.deadline_misses += 1
                with self._lock:
                    sample = self._published(time.monotonic())
                self._put(node, sample)
        finally:
            self._put(node, RELEASED)
            self.server.stop()

    def _put(self, node: Node, s: StickSample) -> None:
        assert self._pub is not None
        self._pub.put(
            StickInput(
                seq=self._pub.next_seq(),
                t=node.now(),
                left=s.left,
                right=s.right,
                deadman=s.deadman,
                source="console",
            )
        )
