"""What `mrc view` shows the Foxglove app: the channels a recording has, live.

Each robot topic's key is a channel named by the key, carrying its model's JSON Schema
(named after the model), exactly as the recorder writes it into MCAP (`routing.key_info`,
`LogWriter.channel`); the course and the robot are `/foxglove/scene`, its pose
`/foxglove/tf`, built by the recorder's own `services.recorder.foxglove` and capped like
the recorder's (≤ 50 Hz in log time and in run time). A layout made on a recording works
live.

Pure: bytes in, (channel, JSON payload, log time) out; the I/O is `services.view.node`.
"""

from __future__ import annotations

import json
from collections.abc import Collection
from dataclasses import dataclass
from functools import cache, lru_cache

from schemas import messages as m
from schemas.codec import decode_as
from schemas.course import Course, load_course_text
from schemas.errors import DecodeError, MrcError
from schemas.export import model_schema
from schemas.topics import ALL_KEYS, TOPICS
from services.recorder import foxglove as fx
from services.recorder.routing import (
    DEFAULT_BODY_RADIUS,
    NOT_RECORDED,
    KeyInfo,
    key_info,
    publish_ns,
)
from services.recorder.routing import _body_radius as body_radius

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
COURSE_ID = "course"  # entity ids and child frame of the first robot, as in a recording
ROBOT_ID = fx.ROBOT_FRAME


@dataclass(frozen=True)
class ChannelSpec:
    """A Foxglove channel: its topic, and the name and data of its JSON Schema."""

    topic: str
    schema_name: str
    schema: bytes


SCENE = ChannelSpec(fx.SCENE_TOPIC, fx.SCENE_SCHEMA_NAME, fx.schema_bytes(fx.SCENE_UPDATE_SCHEMA))
TF = ChannelSpec(fx.TF_TOPIC, fx.TF_SCHEMA_NAME, fx.schema_bytes(fx.FRAME_TRANSFORM_SCHEMA))


@cache
def _schema_data(model: type[m.Message]) -> bytes:
    """The schema data LogWriter.channel registers for a key carrying `model`."""
    return json.dumps(model_schema(model)).encode()


@lru_cache(maxsize=4096)
def _route(key: str) -> tuple[ChannelSpec, KeyInfo] | None:
    info = key_info(key)
    if info is None:
        return None
    return ChannelSpec(key, info.model.__name__, _schema_data(info.model)), info


def key_channel(key: str) -> ChannelSpec | None:
    """The channel of a robot topic's key (the recorder's channel for it), or None for a key
    the recorder does not record (unknown, malformed, its own announcements)."""
    route = _route(key)
    return route[0] if route else None


def robot_channels(robots: Collection[str]) -> list[ChannelSpec]:
    """The channel of every recorded topic of each named robot, to advertise before any of
    its messages comes. Besides giving a layout its channels from the start, this keeps a
    client's subscription clear of a race in foxglove-sdk (0.30): it sends a new channel's
    advertisement before it records the channel for that client, so a client that answers
    at once while the view's thread is preempted (two busy cores) is told "unknown
    channel" and never gets the topic."""
    out: list[ChannelSpec] = []
    for r in robots:
        for t in TOPICS.values():
            if t.name in NOT_RECORDED or "{service}" in t.template:
                continue
            spec = key_channel(t.key(r))
            if spec is not None:
                out.append(spec)
    return out


def key_exprs(robots: Collection[str]) -> list[str]:
    """What to subscribe to: every key for no robots given, else each recorded topic of each
    robot (so that other robots' traffic stays in the router)."""
    if not robots:
        return [ALL_KEYS]
    return [t.wildcard(r) for r in robots for t in TOPICS.values() if t.name not in NOT_RECORDED]


@dataclass(frozen=True)
class Outgoing:
    """One message for the app: `name` is the topic name it counts under."""

    channel: ChannelSpec
    payload: bytes
    log_ns: int
    name: str


@dataclass(frozen=True)
class Verdict:
    """What became of one sample. `name`: its topic name, "" when it is not one to show;
    `error`: why it was rejected (invalid against its key's model); `warning`: something
    to log about a valid message (a start event whose course cannot be read)."""

    name: str
    out: tuple[Outgoing, ...] = ()
    error: str = ""
    warning: str = ""


@dataclass
class _Robot:
    scene_id: str  # entity id of its body in /foxglove/scene, and its child frame in /foxglove/tf
    course_id: str  # entity id of its course
    throttle: fx.PoseThrottle
    radius: float = DEFAULT_BODY_RADIUS
    course: Course | None = None


class LiveView:
    """Turns the robots' samples into Foxglove messages.

    `robots`: the robots to show (empty: every robot seen); `course`: the course drawn
    until a robot's `run` start event brings its own. The first robot (the first of
    `robots`, else the first seen) is drawn as a recording draws its robot: entities
    `course` and `robot`, frame `robot`; any other robot R as `course/R`, `robot/R`.
    """

    def __init__(
        self,
        robots: Collection[str] = (),
        course: Course | None = None,
        period_ns: int = fx.MIN_PERIOD_NS,
    ) -> None:
        self.robots = tuple(dict.fromkeys(robots))
        self.course = course
        self.period_ns = period_ns
        self._wanted = frozenset(self.robots)
        self._primary: str | None = self.robots[0] if self.robots else None
        self._robots: dict[str, _Robot] = {}

    def _robot(self, name: str) -> _Robot:
        r = self._robots.get(name)
        if r is None:
            if self._primary is None:
                self._primary = name
            primary = name == self._primary
            r = self._robots[name] = _Robot(
                scene_id=ROBOT_ID if primary else f"{ROBOT_ID}/{name}",
                course_id=COURSE_ID if primary else f"{COURSE_ID}/{name}",
                throttle=fx.PoseThrottle(self.period_ns),
            )
        return r

    def handle(self, log_ns: int, key: str, payload: bytes) -> Verdict:
        """One sample received at `log_ns` (ns since the epoch): validated against its key's
        model, then forwarded as is, with the scene and transform a `truth` calls for."""
        route = _route(key)
        if route is None:
            return Verdict("")
        ch, info = route
        if self._wanted and info.robot not in self._wanted:
            return Verdict("")
        try:
            msg = decode_as(info.model, payload, key)
        except DecodeError as exc:
            return Verdict(info.name, error=str(exc))
        out = [Outgoing(ch, payload, log_ns, info.name)]
        warning = ""
        if isinstance(msg, m.TruthState):
            out += self._pose(info.robot, log_ns, msg)
        elif isinstance(msg, m.RunEvent) and msg.kind == "start":
            warning = self._start(info.robot, msg)
            r = self._robot(info.robot)
            if r.course is not None:
                out.append(self._course(r.course, r.course_id, log_ns))
        else:
            self._robot(info.robot)
        return Verdict(info.name, tuple(out), warning=warning)

    def _start(self, robot: str, run: m.RunEvent) -> str:
        r = self._robot(robot)
        r.radius = body_radius(run.config_json)
        if not run.course_text:
            return ""
        try:
            r.course = load_course_text(run.course_text, f"run {run.run_id} course_text", r.radius)
        except MrcError as exc:
            return f"no course drawn for run {run.run_id} of {robot}: {exc}"
        return ""

    def _pose(self, robot: str, log_ns: int, truth: m.TruthState) -> list[Outgoing]:
        r = self._robot(robot)
        if not r.throttle.due(log_ns, publish_ns(truth.t)):
            return []
        x, y, phi = truth.x, truth.y, truth.phi
        scene = fx.robot_scene(x, y, phi, r.radius, log_ns)
        scene["entities"][0]["id"] = r.scene_id
        tf = fx.frame_transform(x, y, phi, log_ns)
        tf["child_frame_id"] = r.scene_id
        return [
            Outgoing(SCENE, json.dumps(scene).encode(), log_ns, SCENE.topic),
            Outgoing(TF, json.dumps(tf).encode(), log_ns, TF.topic),
        ]

    @staticmethod
    def _course(course: Course, entity_id: str, log_ns: int) -> Outgoing:
        scene = fx.course_scene(course, log_ns)
        scene["entities"][0]["id"] = entity_id
        return Outgoing(SCENE, json.dumps(scene).encode(), log_ns, SCENE.topic)

    def courses(self, log_ns: int) -> list[Outgoing]:
        """The scene of every course known (for a client that just subscribed: the app keeps
        no message it was not there for)."""
        out = []
        drawn = set()
        for r in self._robots.values():
            if r.course is not None:
                out.append(self._course(r.course, r.course_id, log_ns))
                drawn.add(r.course_id)
        if self.course is not None and COURSE_ID not in drawn:
            out.insert(0, self._course(self.course, COURSE_ID, log_ns))
        return out
