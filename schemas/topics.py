"""The one registry of topics: name -> key expression template -> message model."""

from __future__ import annotations

from dataclasses import dataclass

from schemas import messages as m
from schemas.errors import UnknownTopicError

DEFAULT_ROBOT = "r1"
ROOT = "mrc"


@dataclass(frozen=True)
class Topic:
    """A topic: `template` is a key expression with `{robot}` (and maybe `{service}`)."""

    name: str
    template: str
    model: type[m.Message]
    publisher: str

    def key(self, robot: str = DEFAULT_ROBOT, **parts: str) -> str:
        """The concrete key expression for `robot` (and any further placeholders)."""
        _check_chunk("robot", robot)
        for part, value in parts.items():
            _check_chunk(part, value)
        try:
            return self.template.format(robot=robot, **parts)
        except KeyError as exc:
            raise UnknownTopicError(
                f"topic '{self.name}': key template {self.template} needs {exc.args[0]}"
            ) from None

    def wildcard(self, robot: str = "*") -> str:
        """A key expression matching this topic for `robot` ('*' = any robot)."""
        return self.template.replace("{robot}", robot).replace("{service}", "*")


def _check_chunk(what: str, value: str) -> None:
    if not value or any(c in value for c in "/*$?#"):
        raise UnknownTopicError(f"{what} '{value}' is not a valid key expression chunk")


_TOPICS = (
    Topic("stick", "mrc/{robot}/stick", m.StickInput, "stick reader"),
    Topic("motor", "mrc/{robot}/motor", m.MotorCommand, "controller"),
    Topic("encoders", "mrc/{robot}/encoders", m.EncoderReading, "simulator / driver"),
    Topic("ir", "mrc/{robot}/ir", m.IrScan, "simulator / driver"),
    Topic("reference", "mrc/{robot}/reference", m.ReferenceState, "controller"),
    Topic("odom", "mrc/{robot}/odom", m.Odometry, "controller"),
    Topic("truth", "mrc/{robot}/truth", m.TruthState, "simulator"),
    Topic("safety", "mrc/{robot}/safety", m.SafetyEvent, "safety monitor"),
    Topic("run", "mrc/{robot}/run", m.RunEvent, "experiment driver"),
    Topic("recording", "mrc/{robot}/recording", m.RecordingEvent, "recorder"),
    Topic("clock", "mrc/{robot}/clock", m.ClockTick, "simulator (lockstep)"),
    Topic("done", "mrc/{robot}/done/{service}", m.TickDone, "lockstep participants"),
)

TOPICS: dict[str, Topic] = {t.name: t for t in _TOPICS}
ALIVE_TEMPLATE = "mrc/{robot}/alive/{service}"
ALL_KEYS = "mrc/**"


def topic(name: str) -> Topic:
    """The registered topic called `name`."""
    try:
        return TOPICS[name]
    except KeyError:
        known = ", ".join(TOPICS)
        raise UnknownTopicError(f"unknown topic '{name}' (known: {known})") from None


def key(name: str, robot: str = DEFAULT_ROBOT, **parts: str) -> str:
    """Key expression of topic `name` for `robot`."""
    return topic(name).key(robot, **parts)


def alive_key(service: str, robot: str = DEFAULT_ROBOT) -> str:
    """Liveliness token key of `service` on `robot`."""
    _check_chunk("robot", robot)
    _check_chunk("service", service)
    return ALIVE_TEMPLATE.format(robot=robot, service=service)


def alive_wildcard(robot: str = DEFAULT_ROBOT) -> str:
    """Key expression matching every liveliness token of `robot`."""
    return ALIVE_TEMPLATE.format(robot=robot, service="*")


def parse_key(key_expr: str) -> tuple[str, Topic]:
    """Split a concrete key `mrc/{robot}/{name}[/...]` into (robot, topic)."""
    parts = key_expr.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise UnknownTopicError(
            f"key expression '{key_expr}' is not of the form mrc/<robot>/<name>"
        )
    robot, name = parts[1], parts[2]
    found = TOPICS.get(name)
    if found is None or len(parts) != len(found.template.split("/")):
        raise UnknownTopicError(f"key expression '{key_expr}' names no registered topic")
    return robot, found


def parse_alive(key_expr: str) -> tuple[str, str] | None:
    """(robot, service) of a liveliness key, or None if `key_expr` is not one."""
    parts = key_expr.split("/")
    if len(parts) == 4 and parts[0] == ROOT and parts[2] == "alive":
        return parts[1], parts[3]
    return None


def robot_of(key_expr: str) -> str:
    """The robot chunk of a concrete key `mrc/{robot}/...`, without checking the rest: for
    paths that run once per message on keys a subscription already matched."""
    root, _, rest = key_expr.partition("/")
    robot, sep, _ = rest.partition("/")
    if root != ROOT or not sep or not robot:
        raise UnknownTopicError(f"key expression '{key_expr}' is not of the form mrc/<robot>/...")
    return robot


def parts_of(key_expr: str, t: Topic) -> dict[str, str]:
    """The values of `t`'s placeholders other than the robot in a concrete key of `t`
    (`{"service": "stick"}` for `mrc/r1/done/stick`)."""
    names = t.template.split("/")
    values = key_expr.split("/")
    if len(names) != len(values):
        raise UnknownTopicError(f"key expression '{key_expr}' is not a key of topic '{t.name}'")
    return {
        n[1:-1]: v
        for n, v in zip(names, values, strict=True)
        if n.startswith("{") and n != "{robot}"
    }
