"""Foxglove views: messages validate against the foxglove JSON schemas; poses ≤ 50 Hz."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from schemas import messages as m
from schemas.codec import encode
from schemas.config import Config
from schemas.course import course_path, load_course
from services.recorder import foxglove as fx
from services.recorder.routing import Routing, RoutingOptions

SCENE = jsonschema.Draft202012Validator(fx.SCENE_UPDATE_SCHEMA)
TF = jsonschema.Draft202012Validator(fx.FRAME_TRANSFORM_SCHEMA)


def test_schemas_are_valid_json_schema() -> None:
    for s in (fx.SCENE_UPDATE_SCHEMA, fx.FRAME_TRANSFORM_SCHEMA):
        jsonschema.Draft202012Validator.check_schema(s)
    assert fx.SCENE_UPDATE_SCHEMA["title"] == "foxglove.SceneUpdate"
    assert fx.FRAME_TRANSFORM_SCHEMA["title"] == "foxglove.FrameTransform"
    entity = fx.SCENE_UPDATE_SCHEMA["properties"]["entities"]["items"]
    # Foxglove's SceneEntity requires every primitive list, even empty.
    assert entity["required"] == [
        "timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata",
        "arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models",
    ]  # fmt: skip


def test_course_scene_validates_and_draws_every_wall() -> None:
    course = load_course("obstacles")
    msg = fx.course_scene(course, 1_500_000_000_123)
    SCENE.validate(msg)
    (entity,) = msg["entities"]
    assert entity["timestamp"] == {"sec": 1500, "nsec": 123}
    lines = entity["lines"]
    assert len(lines) == len(course.walls) + len(course.obstacles) + 1
    assert [ln["type"] for ln in lines[: len(course.walls)]] == [fx.LINE_STRIP] * len(course.walls)
    goal = lines[-1]
    assert goal["type"] == fx.LINE_LIST
    assert [(p["x"], p["y"]) for p in goal["points"]] == [tuple(p) for p in course.goal]


@pytest.mark.parametrize("phi", [0.0, 0.7, -2.5, math.pi])
def test_robot_scene_and_transform(phi: float) -> None:
    scene = fx.robot_scene(1.0, -2.0, phi, 0.11, 5)
    SCENE.validate(scene)
    (cyl,) = scene["entities"][0]["cylinders"]
    assert cyl["size"]["x"] == pytest.approx(0.22)
    tf = fx.frame_transform(1.0, -2.0, phi, 5)
    TF.validate(tf)
    q = tf["rotation"]
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", "robot")
    assert math.hypot(q["z"], q["w"]) == pytest.approx(1.0)
    assert 2.0 * math.atan2(q["z"], q["w"]) == pytest.approx(
        math.atan2(math.sin(phi), math.cos(phi))
    )


def test_throttle_both_clocks() -> None:
    th = fx.PoseThrottle()
    ms = 1_000_000
    assert th.due(0, 0)
    assert not th.due(10 * ms, 100 * ms)  # log time too soon
    assert not th.due(100 * ms, 10 * ms)  # run time too soon (lockstep, faster than real)
    assert th.due(20 * ms, 20 * ms)


def test_recorded_trial_views_validate_and_stay_under_50_hz(tmp_path: Path) -> None:
    r = Routing(RoutingOptions(out=tmp_path))
    start = m.RunEvent(
        seq=0, t=0.0, run_id="fx", operator="1", condition="a3", course="corridor", seed=0,
        kind="start", course_text=course_path("corridor").read_text(),
        config_json=Config().model_dump_json(),
    )  # fmt: skip
    r.handle(0, "mrc/r1/run", encode(start))
    n = 400  # 2 s of truth at 200 Hz, delivered in real time
    for i in range(n):
        t = i * 0.005
        msg = m.TruthState(
            seq=i, t=t, x=0.5 * t, y=0.0, phi=0.0, v=0.5, omega=0.0, accel=0.0,
            lat_accel=0.0, tilt=0.0, slide=0.0, toppled=False, contact=False, clearance=0.2,
        )  # fmt: skip
        r.handle(round(t * 1e9), "mrc/r1/truth", encode(msg))
    r.close_all()
    with open(tmp_path / "fx.mcap", "rb") as f:
        reader = make_reader(f)
        got: dict[str, list[tuple[int, dict[str, object]]]] = {}
        validators: dict[bytes, jsonschema.Draft202012Validator] = {}
        for schema, ch, rec in reader.iter_messages(topics=[fx.SCENE_TOPIC, fx.TF_TOPIC]):
            assert schema is not None
            assert ch.message_encoding == "json"
            assert schema.encoding == "jsonschema"
            if schema.data not in validators:
                validators[schema.data] = jsonschema.Draft202012Validator(json.loads(schema.data))
            validators[schema.data].validate(json.loads(rec.data))
            assert schema.name == (
                fx.SCENE_SCHEMA_NAME if ch.topic == fx.SCENE_TOPIC else fx.TF_SCHEMA_NAME
            )
            got.setdefault(ch.topic, []).append((rec.log_time, json.loads(rec.data)))
    scene, tf = got[fx.SCENE_TOPIC], got[fx.TF_TOPIC]
    assert scene[0][1]["entities"][0]["id"] == "course"  # type: ignore[index]
    poses = scene[1:]
    assert len(poses) == len(tf) == n // 4  # every 20 ms of 2 s
    times = [t for t, _ in tf]
    assert min(b - a for a, b in itertools.pairwise(times)) >= fx.MIN_PERIOD_NS
    last = tf[-1][1]["translation"]
    assert last["x"] == pytest.approx(0.5 * (n - 4) * 0.005)  # type: ignore[index]
