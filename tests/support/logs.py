"""Synthetic trial logs in the format of docs/log-format.md, written with mcap directly.

A trial drives straight along +x on a straight corridor at a constant speed, so its goal
crossing, collisions, topple and slips are known in closed form.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from schemas import messages as m
from schemas.codec import encode
from schemas.config import Config
from schemas.export import model_schema
from schemas.topics import key

GOAL_X = 5.0  # m, the goal line of STRAIGHT_COURSE
CLEAR = 0.39  # m, clearance of the body on the centreline (0.5 half width - 0.11 radius)
STRAIGHT_COURSE = """\
name: straight
description: a straight 1 m wide corridor, goal line at x = 5 m
time_limit: 60.0
start: {x: 0.0, y: 0.0, phi: 0.0}
goal: [[5.0, -0.5], [5.0, 0.5]]
walls:
  - [[-0.5, 0.5], [10.0, 0.5]]
  - [[-0.5, -0.5], [10.0, -0.5]]
centreline: [[0.0, 0.0], [10.0, 0.0]]
"""
LOG_EPOCH_NS = 1_700_000_000_000_000_000  # receive-time origin of every synthetic log
LATENCY_NS = 150_000


@dataclass(frozen=True)
class SyntheticTrial:
    """One trial's story. Times are run time (s), speed in m/s."""

    operator: str
    condition: m.Condition
    speed: float = 1.0
    start_t: float = 0.0  # the run `start` event; the robot moves from here on
    duration: float = 7.0  # s of truth messages
    stop_x: float | None = None  # the robot halts here (before GOAL_X: did not finish)
    collisions: tuple[tuple[float, float], ...] = ()  # [t0, t1): the body touches a wall
    topple_at: float | None = None  # toppled from here; |a| = 4 m/s² for the 50 ms before
    slips: tuple[tuple[float, float], ...] = ()  # [t0, t1): the object slides
    reversals: int = 0  # sign reversals of the forward stick command
    stick: float = 0.8  # forward deflection of both sticks (signed by the reversals)
    deadman: bool = True  # held throughout, or released throughout
    robot: str = "r1"
    seed: int = 0
    dense: bool = False  # also motor, encoders, clock at 1 kHz, as a real log has
    junk: int = 0  # undecodable payloads on the truth channel (the reader counts, skips them)
    truth_dt: float = 0.005
    config: Config = field(default_factory=Config)

    @property
    def run_id(self) -> str:
        return f"op{self.operator}-{self.condition}-s{self.seed}"

    def x(self, t: float) -> float:
        x = self.speed * max(0.0, t - self.start_t)
        return x if self.stop_x is None else min(x, self.stop_x)

    @property
    def control_time(self) -> float | None:
        """Run start to the goal crossing, or None when the robot stops short."""
        if self.stop_x is not None and self.stop_x < GOAL_X:
            return None
        t = GOAL_X / self.speed
        return t if self.start_t + t <= self.duration else None


def _within(t: float, spans: tuple[tuple[float, float], ...]) -> bool:
    return any(t0 <= t < t1 for t0, t1 in spans)


def _grid(duration: float, dt: float) -> Iterator[tuple[int, float]]:
    for i in range(round(duration / dt) + 1):
        yield i, i * dt


def _messages(s: SyntheticTrial) -> list[tuple[float, str, m.Message]]:
    out: list[tuple[float, str, m.Message]] = []
    for i, t in _grid(s.duration, s.truth_dt):
        moving = t > s.start_t and (s.stop_x is None or s.x(t) < s.stop_x)
        spike = s.topple_at is not None and s.topple_at - 0.05 <= t < s.topple_at
        touching = _within(t, s.collisions)
        accel = 4.0 if spike else (0.5 if moving else 0.0)  # cruising: under g cot δ
        truth = m.TruthState(
            seq=i, t=t, x=s.x(t), y=0.0, phi=0.0, v=s.speed if moving else 0.0, omega=0.0,
            accel=accel, lat_accel=0.0,
            tilt=0.3 if s.topple_at is not None and t >= s.topple_at else 0.0,
            slide=0.01 if _within(t, s.slips) else 0.0,
            toppled=s.topple_at is not None and t >= s.topple_at,
            contact=touching, clearance=-0.002 if touching else CLEAR,
            peak_accel=accel, min_clearance=-0.002 if touching else CLEAR,
            sliding=_within(t, s.slips),
        )  # fmt: skip
        out.append((t, "truth", truth))
    blocks = s.reversals + 1
    for i, t in _grid(s.duration, 0.01):
        block = min(int(t / s.duration * blocks), blocks - 1)
        sign = 1.0 if block % 2 == 0 else -1.0
        # a wobble inside the ±0.2 dead band between blocks must not count as a reversal
        val = 0.1 * sign if i % 50 == 25 else s.stick * sign
        stick = m.StickInput(seq=i, t=t, left=val, right=val, deadman=s.deadman, source="script")
        out.append((t, "stick", stick))
        u = val * s.config.reference.stick_force
        wheel = s.speed / s.config.robot.wheel_radius
        ref = m.ReferenceState(
            seq=i, t=t, u_l=u, u_r=u, v=s.speed, omega=0.0, v_dot=0.0, omega_dot=0.0,
            mass=s.config.robot.mass0, steer=0.0, brake=0.0, wheel_l=wheel, wheel_r=wheel,
            avoidance=False, tumble_limit=False, condition=s.condition,
        )  # fmt: skip
        out.append((t, "reference", ref))
    if s.dense:
        for i, t in _grid(s.duration, 0.001):
            out.append((t, "motor", m.MotorCommand(seq=i, t=t, torque_l=0.1, torque_r=0.1)))
            out.append((t, "encoders", m.EncoderReading(seq=i, t=t, count_l=i, count_r=i)))
            out.append((t, "clock", m.ClockTick(seq=i, t=t, tick=i, dt=0.001)))
    out.append((s.start_t, "run", _run(s, 0, s.start_t, "start")))
    out.append((s.duration, "run", _run(s, 1, s.duration, "end")))
    out.sort(key=lambda item: item[0])
    return out


def _run(s: SyntheticTrial, seq: int, t: float, kind: str) -> m.RunEvent:
    extra: dict[str, Any] = {}
    if kind == "start":
        extra = {
            "course_text": STRAIGHT_COURSE,
            "config_json": s.config.model_dump_json(),
            "software": "0.1.0",
        }
    return m.RunEvent(
        seq=seq, t=t, run_id=s.run_id, operator=s.operator, condition=s.condition,
        course="straight", seed=s.seed, kind=kind, **extra,  # type: ignore[arg-type]
    )  # fmt: skip


def write_trial(path: Path, s: SyntheticTrial, *, metadata: bool = True) -> Path:
    """Write the trial's log to `path` exactly as the recorder would; returns `path`."""
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="mrc 0.1.0")
        channels: dict[str, int] = {}
        received: dict[str, int] = {}
        for t, name, msg in _messages(s):
            k = key(name, s.robot)
            if k not in channels:
                model = type(msg)
                sid = w.register_schema(
                    name=model.__name__,
                    encoding="jsonschema",
                    data=json.dumps(model_schema(model)).encode(),
                )
                channels[k] = w.register_channel(topic=k, message_encoding="json", schema_id=sid)
            pub = round(t * 1e9)
            w.add_message(
                channel_id=channels[k],
                log_time=LOG_EPOCH_NS + pub + LATENCY_NS,
                publish_time=pub,
                sequence=msg.seq % 2**32,
                data=encode(msg),
            )
            received[k] = received.get(k, 0) + 1
        for j in range(s.junk):
            w.add_message(channels[key("truth", s.robot)], LOG_EPOCH_NS, b'{"seq": -1}', 0, j)
        tf = w.register_channel(topic="/foxglove/tf", message_encoding="json", schema_id=0)
        w.add_message(channel_id=tf, log_time=LOG_EPOCH_NS, publish_time=0, data=b"{}")
        if metadata:
            w.add_metadata(
                "mrc.run",
                {
                    "run_id": s.run_id,
                    "operator": s.operator,
                    "condition": s.condition,
                    "course": "straight",
                    "seed": str(s.seed),
                    "robot": s.robot,
                    "software": "0.1.0",
                    "config": s.config.model_dump_json(),
                    "start_t": repr(s.start_t),
                },
            )
            w.add_attachment(
                log_time=LOG_EPOCH_NS,
                create_time=LOG_EPOCH_NS,
                name="course.yaml",
                media_type="application/yaml",
                data=STRAIGHT_COURSE.encode(),
            )
        w.add_metadata(
            "mrc.recorder",
            {
                "received": json.dumps(received),
                "gaps": json.dumps(dict.fromkeys(received, 0)),
                "rejected": "{}",
                "dropped": "{}",
                "closed": "clean",
            },
        )
        w.finish()
    return path


def truncate(src: Path, dst: Path, fraction: float = 0.6) -> Path:
    """A copy of `src` cut at `fraction` of its bytes, as a killed recorder would leave it."""
    data = src.read_bytes()
    dst.write_bytes(data[: math.floor(len(data) * fraction)])
    return dst


# Ten operators' a1/a2/a3 trials with the paper's Table 2 pattern (×: collision / tumble).
# operator -> condition -> (speed m/s, collision, tumble)
PAPER_PATTERN: dict[str, dict[m.Condition, tuple[float, bool, bool]]] = {
    "1": {"a1": (1.00, True, True), "a2": (1.80, False, True), "a3": (1.70, False, False)},
    "2": {"a1": (1.10, False, True), "a2": (1.90, False, False), "a3": (1.80, False, False)},
    "3": {"a1": (0.90, True, True), "a2": (1.60, False, True), "a3": (1.60, False, False)},
}


def study(tmp: Path, pattern: dict[str, dict[m.Condition, tuple[float, bool, bool]]]) -> list[Path]:
    """Write one log per operator × condition of `pattern` into `tmp`; returns the paths."""
    paths = []
    for op, conds in pattern.items():
        for cond, (speed, collision, tumble) in conds.items():
            s = SyntheticTrial(
                operator=op,
                condition=cond,
                speed=speed,
                duration=GOAL_X / speed + 0.5,
                collisions=((1.0, 1.2),) if collision else (),
                topple_at=2.0 if tumble else None,
            )
            paths.append(write_trial(tmp / f"{s.run_id}.mcap", s))
    return paths
