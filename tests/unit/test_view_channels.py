"""`mrc view`'s mapping: the channels, schemas and Foxglove views of a recording, live; bad
payloads rejected and counted, never forwarded; the scene and transform capped at 50 Hz."""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from mcap.reader import make_reader

from schemas import messages as m
from schemas.codec import encode
from schemas.config import Config
from schemas.course import course_path, load_course
from schemas.topics import ALL_KEYS, TOPICS, key
from services.bus import MemoryBus
from services.recorder import foxglove as fx
from services.recorder.routing import Routing, RoutingOptions
from services.runner import Node, NodeSettings
from services.view.channels import (
    SCENE,
    TF,
    ChannelSpec,
    LiveView,
    Outgoing,
    key_channel,
    key_exprs,
    robot_channels,
)
from tests.support.samples import SAMPLES
from tests.support.samples import truth as sample_truth

MS = 1_000_000
T0 = 1_700_000_000 * 1_000_000_000  # a log time (ns since the epoch)
SCENE_V = jsonschema.Draft202012Validator(fx.SCENE_UPDATE_SCHEMA)
TF_V = jsonschema.Draft202012Validator(fx.FRAME_TRANSFORM_SCHEMA)


def sample_key(name: str, robot: str = "r1") -> str:
    parts = {"service": "controller"} if "{service}" in TOPICS[name].template else {}
    return key(name, robot, **parts)


def start(robot_run: str = "v1", course: str = "corridor", t: float = 0.0) -> m.RunEvent:
    return m.RunEvent(
        seq=0, t=t, run_id=robot_run, operator="1", condition="a3", course=course, seed=0,
        kind="start", course_text=course_path(course).read_text(),
        config_json=Config().model_dump_json(),
    )  # fmt: skip


def truths(n: int, period_ns: int, dt: float) -> list[tuple[int, bytes]]:
    """`n` truth messages `period_ns` apart in log time, `dt` s apart in run time."""
    return [(T0 + i * period_ns, encode(sample_truth(i, i * dt, 0.01 * i))) for i in range(n)]


def recorded(path: Path) -> tuple[dict[str, ChannelSpec], dict[str, list[tuple[int, bytes]]]]:
    """The channels of an MCAP file as specs (asserting JSON messages, JSON Schemas), and
    each channel's (log time, data)."""
    specs: dict[str, ChannelSpec] = {}
    msgs: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for schema, ch, rec in make_reader(f).iter_messages():
            assert schema is not None
            assert (ch.message_encoding, schema.encoding) == ("json", "jsonschema")
            specs[ch.topic] = ChannelSpec(ch.topic, schema.name, schema.data)
            msgs.setdefault(ch.topic, []).append((rec.log_time, rec.data))
    return specs, msgs


def by_channel(outs: list[Outgoing]) -> dict[str, list[tuple[int, bytes]]]:
    got: dict[str, list[tuple[int, bytes]]] = {}
    for o in outs:
        got.setdefault(o.channel.topic, []).append((o.log_ns, o.payload))
    return got


def record_every_topic(tmp_path: Path) -> tuple[list[tuple[str, bytes]], dict[str, ChannelSpec]]:
    """A recording of one sample of every topic (after a run start): what was fed, and
    the file's channels."""
    r = Routing(RoutingOptions(out=tmp_path))
    feed = [(sample_key("run"), encode(start()))]
    feed += [(sample_key(n), encode(msg)) for n, msg in SAMPLES.items() if n != "run"]
    for i, (k, payload) in enumerate(feed):
        r.handle(T0 + i * 100 * MS, k, payload)
    r.close_all()
    specs, _ = recorded(tmp_path / "v1.mcap")
    return feed, specs


def test_channels_and_schemas_are_the_recorders(tmp_path: Path) -> None:
    """Every key the recorder records is a channel of the same name, schema name and schema
    data; what it leaves out (its own announcements) is no channel either."""
    feed, specs = record_every_topic(tmp_path)

    assert specs.pop(SCENE.topic) == SCENE
    assert specs.pop(TF.topic) == TF
    for k, spec in specs.items():
        assert key_channel(k) == spec, k
    not_recorded = {k for k, _ in feed} - set(specs)
    assert not_recorded == {sample_key("recording")}
    assert all(key_channel(k) is None for k in not_recorded)
    assert key_channel("mrc/r1/bogus") is None
    assert key_channel("elsewhere") is None


def test_views_are_the_recorders_for_the_same_messages(tmp_path: Path) -> None:
    """The run start's course and every pose the recorder writes into a trial, at the same
    log times with the same payloads: 2 s of 200 Hz truth, 50 Hz in the views."""
    feed = [(T0, sample_key("run"), encode(start()))]
    feed += [(t, sample_key("truth"), p) for t, p in truths(400, 5 * MS, 0.005)]
    r = Routing(RoutingOptions(out=tmp_path))
    view = LiveView()
    outs: list[Outgoing] = []
    for t, k, payload in feed:
        r.handle(t, k, payload)
        v = view.handle(t, k, payload)
        assert (v.error, v.warning) == ("", "")
        outs += v.out
    r.close_all()
    _, want = recorded(tmp_path / "v1.mcap")
    got = by_channel(outs)
    assert got == want
    assert got[sample_key("truth")] == [(t, p) for t, _k, p in feed[1:]]  # forwarded as is
    assert len(got[TF.topic]) == 100
    first = json.loads(got[SCENE.topic][0][1])
    assert first["entities"][0]["id"] == "course"


@pytest.mark.parametrize(
    ("period_ns", "dt"),
    [(5 * MS, 0.005), (1 * MS, 0.005), (5 * MS, 0.001)],
    ids=["real-time", "lockstep-fast", "slow-clock"],
)
def test_scene_and_tf_at_most_50_hz_in_log_and_run_time(period_ns: int, dt: float) -> None:
    view = LiveView()
    outs: list[Outgoing] = []
    feed = truths(500, period_ns, dt)
    for t, payload in feed:
        outs += view.handle(t, sample_key("truth"), payload).out
    got = by_channel(outs)
    assert len(got[sample_key("truth")]) == len(feed)  # the topic itself is not capped
    scene, tf = got[SCENE.topic], got[TF.topic]
    assert [t for t, _ in scene] == [t for t, _ in tf]
    times = [t for t, _ in tf]
    assert min(b - a for a, b in itertools.pairwise(times)) >= fx.MIN_PERIOD_NS
    stamps = [json.loads(p)["timestamp"] for _, p in tf]  # of log time, as recorded
    assert stamps[0] == fx.stamp(T0)
    span_ns = min(period_ns, round(dt * 1e9)) * (len(feed) - 1)
    assert len(tf) == pytest.approx(span_ns / fx.MIN_PERIOD_NS, abs=1.5)
    for _, p in scene:
        SCENE_V.validate(json.loads(p))
    for _, p in tf:
        TF_V.validate(json.loads(p))


def test_invalid_payloads_are_rejected_with_the_field_and_never_forwarded() -> None:
    view = LiveView()
    bad_truth = json.dumps({**SAMPLES["truth"].model_dump(), "x": "far"}).encode()
    for payload in (b"{not json", bad_truth, encode(SAMPLES["stick"])):
        v = view.handle(T0, sample_key("truth"), payload)
        assert v.name == "truth"
        assert v.error
        assert v.out == ()
    assert "x" in view.handle(T0, sample_key("truth"), bad_truth).error
    # Not a robot topic: ignored, not rejected.
    for k in ("mrc/r1/bogus", sample_key("recording"), "other/thing"):
        assert view.handle(T0, k, b"{}").name == ""


def test_only_the_robots_asked_for() -> None:
    view = LiveView(robots=("a",))
    assert view.handle(T0, sample_key("truth", "b"), encode(SAMPLES["truth"])).name == ""
    v = view.handle(T0, sample_key("truth", "a"), encode(SAMPLES["truth"]))
    assert v.name == "truth"
    assert [o.channel.topic for o in v.out] == [sample_key("truth", "a"), SCENE.topic, TF.topic]


def test_a_second_robot_is_drawn_beside_the_first() -> None:
    """The first robot has the ids of a recording (`robot`, frame `robot`); another robot
    its own, so that both show in one scene."""
    view = LiveView()
    ids = {}
    for robot in ("r1", "r2"):
        v = view.handle(T0, sample_key("truth", robot), encode(SAMPLES["truth"]))
        scene = json.loads(v.out[1].payload)
        tf = json.loads(v.out[2].payload)
        ids[robot] = (scene["entities"][0]["id"], tf["child_frame_id"])
    assert ids == {"r1": ("robot", "robot"), "r2": ("robot/r2", "robot/r2")}
    v = view.handle(T0, sample_key("run", "r2"), encode(start("v2")))
    assert json.loads(v.out[-1].payload)["entities"][0]["id"] == "course/r2"


def test_courses_for_a_new_subscriber() -> None:
    """The --course until the first robot's run brings its own, which then replaces it."""
    assert LiveView().courses(T0) == []
    view = LiveView(course=load_course("obstacles"))
    (only,) = view.courses(T0)
    scene = json.loads(only.payload)
    SCENE_V.validate(scene)
    assert scene["entities"][0]["id"] == "course"
    assert scene == fx.course_scene(load_course("obstacles"), T0)

    v = view.handle(T0 + MS, sample_key("run"), encode(start("c1", "corridor")))
    assert [o.channel.topic for o in v.out] == [sample_key("run"), SCENE.topic]
    (only,) = view.courses(T0 + 2 * MS)
    assert json.loads(only.payload) == fx.course_scene(load_course("corridor"), T0 + 2 * MS)


def test_a_start_whose_course_cannot_be_read_is_forwarded_with_a_warning() -> None:
    view = LiveView()
    ev = start().model_copy(update={"course_text": "walls: [oops"})
    v = view.handle(T0, sample_key("run"), encode(ev))
    assert v.error == ""
    assert "no course drawn" in v.warning
    assert [o.channel.topic for o in v.out] == [sample_key("run")]


def test_a_named_robots_channels_are_the_recorders_before_any_message(tmp_path: Path) -> None:
    """What the view advertises at start for `--robot r1 --robot r2`: the very channels a
    recording of each has (name, schema name, schema), one per topic with only a robot in
    its key; per-service keys (done) come with their first message."""
    _, specs = record_every_topic(tmp_path)

    early = {c.topic: c for c in robot_channels(("r1",))}
    per_service = {k for k in specs if k.startswith("mrc/r1/done/")}
    assert per_service
    kept = {k: c for k, c in specs.items() if k.startswith("mrc/r1/") and k not in per_service}
    assert early == kept
    both = robot_channels(("r1", "r2"))
    assert len(both) == 2 * len(early)
    assert {c.topic.split("/")[1] for c in both} == {"r1", "r2"}
    assert robot_channels(()) == []


def test_key_exprs() -> None:
    assert key_exprs(()) == [ALL_KEYS]
    exprs = key_exprs(("a", "b"))
    assert len(exprs) == 2 * (len(TOPICS) - 1)
    assert TOPICS["truth"].wildcard("b") in exprs
    assert TOPICS["done"].wildcard("a") in exprs
    assert TOPICS["recording"].wildcard("a") not in exprs


def test_the_service_counts_rejections_and_keeps_going() -> None:
    """The I/O shell on an in-memory bus, its server on a free port: bad payloads counted
    as rejected per topic, good ones received and sent, nothing raised."""
    from services.view.node import ViewService, ViewSettings

    bus = MemoryBus()
    node = Node(NodeSettings(name="view"), bus)
    svc = ViewService(ViewSettings(port=0), load_course("corridor"))
    svc.setup(node)
    try:
        assert svc.url.startswith("ws://127.0.0.1:")
        assert not svc.url.endswith(":0")
        bus.put(sample_key("truth"), b"\xff garbage")
        bus.put(sample_key("stick"), encode(SAMPLES["truth"]))
        bus.put(sample_key("truth"), encode(SAMPLES["truth"]))
        bus.put("mrc/r1/bogus", b"{}")
        assert svc.pump(node) == 4
        c = node.counters
        assert c.rejected == {"truth": 1, "stick": 1}
        assert c.received == {"truth": 1}
        assert c.sent == {"truth": 1, SCENE.topic: 1, TF.topic: 1}
    finally:
        svc.close()
        node.close()
    svc.close()  # twice is fine


def _schema(spec: ChannelSpec) -> dict[str, Any]:
    out: dict[str, Any] = json.loads(spec.schema)
    return out


def test_schemas_are_json_schema_objects() -> None:
    """The app (and the SDK) take JSON Schemas of objects only."""
    for spec in (SCENE, TF, *(key_channel(sample_key(n)) for n in TOPICS if n != "recording")):
        assert spec is not None
        s = _schema(spec)
        jsonschema.Draft202012Validator.check_schema(s)
        assert s["type"] == "object"
