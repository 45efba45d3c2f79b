"""Routing: per-robot trial files between run start and end, rolling files otherwise,
full validation against each key's model, rejection of bad payloads, splits by size and age."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from schemas import messages as m
from schemas.codec import encode
from schemas.config import Config
from schemas.course import course_path
from services.recorder.routing import Routing, RoutingOptions, safe_stem
from tests.support.samples import SAMPLES, run_event
from tests.support.samples import truth as sample_truth

COURSE_TEXT = course_path("corridor").read_text()


def run(robot_run: str, kind: m.RunKind, seq: int = 0, t: float = 0.0) -> bytes:
    ev = run_event(robot_run, kind, seq, t)
    if kind == "start":
        ev = ev.model_copy(
            update={"course_text": COURSE_TEXT, "config_json": Config().model_dump_json()}
        )
    return encode(ev)


def stick(seq: int, t: float = 0.0) -> bytes:
    return encode(m.StickInput(seq=seq, t=t, left=0.1, right=0.2))


def truth(seq: int, t: float, x: float = 0.0) -> bytes:
    return encode(sample_truth(seq, t, x))


def read(path: Path) -> dict[str, Any]:
    """topic -> list of sequences, plus metadata by name."""
    out: dict[str, Any] = {"topics": {}, "meta": {}}
    with open(path, "rb") as f:
        r = make_reader(f)
        for _s, ch, msg in r.iter_messages():
            where = "fox" if ch.topic.startswith("/") else "topics"
            out.setdefault(where, {}).setdefault(ch.topic, []).append(msg.sequence)
        out["meta"] = {md.name: md.metadata for md in r.iter_metadata()}
    return out


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def events() -> list[tuple[str, str, str]]:
    return []


def routing(tmp_path: Path, events: list[tuple[str, str, str]], **kw: Any) -> Routing:
    return Routing(
        RoutingOptions(out=tmp_path, **kw),
        lambda e: events.append((e.kind, e.path.name, e.detail)),
    )


def test_split_per_run_start_and_per_robot(
    tmp_path: Path, events: list[tuple[str, str, str]]
) -> None:
    r = routing(tmp_path, events)
    ns = 1_000_000_000
    r.handle(ns, "mrc/r1/stick", stick(0))  # before any run: rolling
    r.handle(ns, "mrc/r1/run", run("A", "start"))
    r.handle(ns, "mrc/r1/stick", stick(1))
    r.handle(ns, "mrc/r2/stick", stick(0))  # r2 has no trial: rolling
    r.handle(ns, "mrc/r2/run", run("B", "start"))
    r.handle(ns, "mrc/r2/stick", stick(1))
    r.handle(ns, "mrc/r1/stick", stick(2))  # two trials open at once
    r.handle(ns, "mrc/r1/run", run("C", "start", seq=1))  # A superseded without an end
    r.handle(ns, "mrc/r1/stick", stick(3))
    r.handle(ns, "mrc/r2/run", run("B", "end", seq=1))
    r.handle(ns, "mrc/r2/stick", stick(2))  # after B's end: rolling again
    r.close_all()

    names = sorted(p.name for p in tmp_path.iterdir())
    rolling = [n for n in names if n.startswith("rec-")]
    assert sorted(set(names) - set(rolling)) == ["A.mcap", "B.mcap", "C.mcap"]
    assert len(rolling) == 1

    a, b, c = (read(tmp_path / f"{x}.mcap") for x in "ABC")
    assert a["topics"] == {"mrc/r1/run": [0], "mrc/r1/stick": [1, 2]}
    assert b["topics"] == {"mrc/r2/run": [0, 1], "mrc/r2/stick": [1]}
    assert c["topics"] == {"mrc/r1/run": [1], "mrc/r1/stick": [3]}
    roll = read(tmp_path / rolling[0])
    assert roll["topics"] == {"mrc/r1/stick": [0], "mrc/r2/stick": [0, 2]}
    assert "mrc.run" not in roll["meta"]
    assert a["meta"]["mrc.run"]["run_id"] == "A"
    assert a["meta"]["mrc.recorder"]["close_reason"] == "superseded by run C"
    assert b["meta"]["mrc.recorder"]["close_reason"] == "end"
    assert json.loads(b["meta"]["mrc.recorder"]["received"]) == {
        "mrc/r2/run": 2,
        "mrc/r2/stick": 1,
    }
    opened = [n for k, n, _ in events if k == "opened"]
    closed = [n for k, n, _ in events if k == "closed"]
    assert opened == [rolling[0], "A.mcap", "B.mcap", "C.mcap"]
    assert sorted(closed) == sorted(opened)
    # Foxglove views come with a trial's course (the content is checked in test_foxglove).
    assert "/foxglove/scene" in a["fox"]


def test_gaps_rejections_and_ignored_keys(
    tmp_path: Path, events: list[tuple[str, str, str]]
) -> None:
    r = routing(tmp_path, events)
    r.handle(1, "mrc/r1/run", run("G", "start"))
    for s in (0, 1, 4, 5):
        r.handle(2, "mrc/r1/stick", stick(s))
    r.handle(3, "mrc/r1/stick", b"not json")
    r.handle(3, "mrc/r1/stick", b'{"seq": -1, "t": 0.0, "left": 0, "right": 0}')
    r.handle(3, "mrc/r1/stick", encode(m.MotorCommand(seq=6, t=0.0, torque_l=0, torque_r=0)))
    r.handle(3, "mrc/r1/run", b'{"seq": 1, "t": 0.0, "kind": "start"}')  # invalid run event
    r.handle(3, "mrc/r1/bogus", b"{}")  # not in the registry: not a channel
    r.handle(3, "mrc/r1/recording", encode(SAMPLES["recording"]))  # the recorder's own word
    r.handle(4, "mrc/r1/stick", stick(0))  # publisher restart: not a gap
    r.handle(4, "mrc/r1/stick", stick(1))
    r.close_all()
    got = read(tmp_path / "G.mcap")
    assert got["topics"]["mrc/r1/stick"] == [0, 1, 4, 5, 0, 1]
    rec = got["meta"]["mrc.recorder"]
    assert json.loads(rec["gaps"]) == {"mrc/r1/stick": 2}
    assert json.loads(rec["rejected"]) == {"mrc/r1/stick": 3, "mrc/r1/run": 1}
    assert json.loads(rec["received"]) == {"mrc/r1/stick": 9, "mrc/r1/run": 2}
    assert "mrc/r1/bogus" not in got["topics"]
    assert "mrc/r1/recording" not in got["topics"]
    assert r.totals.ignored == 2
    assert r.totals.restarts == 1


def test_publish_time_and_log_time(tmp_path: Path, events: list[tuple[str, str, str]]) -> None:
    r = routing(tmp_path, events)
    r.handle(123_456_789, "mrc/r1/stick", stick(0, t=1.25))
    r.close_all()
    (path,) = tmp_path.iterdir()
    with open(path, "rb") as f:
        ((_s, _c, msg),) = list(make_reader(f).iter_messages())
    assert (msg.log_time, msg.publish_time, msg.sequence) == (123_456_789, 1_250_000_000, 0)
    assert msg.data == stick(0, t=1.25)


def test_same_run_id_twice_does_not_overwrite(
    tmp_path: Path, events: list[tuple[str, str, str]]
) -> None:
    r = routing(tmp_path, events)
    for i in range(2):
        r.handle(1, "mrc/r1/run", run("../R", "start", seq=2 * i))
        r.handle(2, "mrc/r1/run", run("../R", "end", seq=2 * i + 1))
    assert safe_stem("../R") == "run.._R"  # no path separators, no hidden file
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["run.._R-2.mcap", "run.._R.mcap"]


def test_rolling_split_by_bytes(tmp_path: Path, events: list[tuple[str, str, str]]) -> None:
    r = routing(tmp_path, events, max_bytes=20_000, flush_messages=100, chunk_size=4096)
    for s in range(3000):
        r.handle(s, "mrc/r1/stick", stick(s))
        r.tick()
    r.close_all()
    files = sorted(tmp_path.iterdir())
    assert len(files) >= 3
    seqs = [q for p in files for q in read(p)["topics"]["mrc/r1/stick"]]
    assert sorted(seqs) == list(range(3000))  # nothing lost at the splits
    assert all(p.stat().st_size < 20_000 + 30_000 for p in files)


def test_rolling_split_by_age(tmp_path: Path, events: list[tuple[str, str, str]]) -> None:
    clock = Clock()
    r = Routing(RoutingOptions(out=tmp_path, max_seconds=10.0), None, clock)
    r.handle(0, "mrc/r1/stick", stick(0))
    clock.now = 9.9
    r.tick()
    assert len(list(tmp_path.iterdir())) == 1
    clock.now = 10.0
    r.tick()  # closes the rolling file even with nothing new to write
    r.handle(1, "mrc/r1/stick", stick(1))
    r.close_all()
    assert len(list(tmp_path.iterdir())) == 2


def test_dropped_counts_go_to_the_robots_file(
    tmp_path: Path, events: list[tuple[str, str, str]]
) -> None:
    r = routing(tmp_path, events)
    r.handle(1, "mrc/r1/run", run("D", "start"))
    r.note_dropped("mrc/r1/truth", 7)
    r.close_all()
    rec = read(tmp_path / "D.mcap")["meta"]["mrc.recorder"]
    assert json.loads(rec["dropped"]) == {"mrc/r1/truth": 7}


BAD_STICKS = [
    # t overflows to infinity: not a finite number
    (b'{"seq":0,"t":1e999,"left":0.1,"right":0.2}', "t"),
    # the required fields hidden inside another object: not a StickInput
    (b'{"seq":0,"t":0.1,"junk":{"left":"x","right":[],"deadman":null}}', "left"),
    (b'{"seq":1,"t":0.1,"left":"0.1","right":0.2}', "left"),  # a string is not a number
    (b'{"seq":2,"t":0.1,"left":1.5,"right":0.2}', "left"),  # beyond full deflection
    (b'{"seq":3,"t":0.1,"left":0.1,"right":0.2,"extra":1}', "extra"),
    (b'{"seq":true,"t":0.1,"left":0.1,"right":0.2}', "seq"),
    (b'{"seq":-1,"t":0.1,"left":0.1,"right":0.2}', "seq"),
    (b'{"seq":1.5,"t":0.1,"left":0.1,"right":0.2}', "seq"),
    (b'{"seq":4,"t":NaN,"left":0.1,"right":0.2}', "t"),
    (b"[1, 2]", "<payload>"),
    (b"\xff\xfe", "<payload>"),
]


@pytest.mark.parametrize(("payload", "field"), BAD_STICKS)
def test_every_invalid_payload_is_rejected_with_topic_and_field(
    tmp_path: Path,
    events: list[tuple[str, str, str]],
    payload: bytes,
    field: str,
    caplog: pytest.LogCaptureFixture,
) -> None:
    """What the channel's schema refuses is counted as rejected, never written."""
    r = routing(tmp_path, events)
    r.handle(1, "mrc/r1/run", run("V", "start"))
    r.handle(2, "mrc/r1/stick", stick(0))
    r.handle(3, "mrc/r1/stick", payload)
    r.close_all()
    got = read(tmp_path / "V.mcap")
    assert got["topics"]["mrc/r1/stick"] == [0]
    rec = got["meta"]["mrc.recorder"]
    assert json.loads(rec["rejected"]) == {"mrc/r1/stick": 1}
    assert json.loads(rec["received"]) == {"mrc/r1/stick": 2, "mrc/r1/run": 1}
    assert r.totals.rejected == {"stick": 1}
    why = [rec.getMessage() for rec in caplog.records if "rejected" in rec.getMessage()]
    assert why, "the rejection was not logged"
    assert "mrc/r1/stick" in why[0]
    assert field in why[0]


@pytest.mark.parametrize(
    "payload",
    [
        b'{"seq":3,"t":0.5,"left":0.1,"right":0.2}',
        b'{ "seq" : 4 , "t" : 2.5 , "left": -1, "right": 1, "deadman": false}',
        b'{"t": 0.25, "seq": 9, "right": 0.0, "left": 0.0, "source": "pad"}',
        b'{"seq":12,"t":-2,"left":0,"right":0}',
        b'{"seq":4294967301,"t":1e300,"left":0,"right":0}',  # beyond MCAP's u32 and u64 ns
    ],
)
def test_every_valid_payload_is_written_as_received(
    tmp_path: Path, events: list[tuple[str, str, str]], payload: bytes
) -> None:
    """Whatever the schema accepts is written byte for byte, whatever its layout."""
    r = routing(tmp_path, events)
    r.handle(7, "mrc/r1/stick", payload)
    r.close_all()
    assert r.totals.rejected == {}
    (path,) = tmp_path.iterdir()
    with open(path, "rb") as f:
        ((_s, _c, msg),) = list(make_reader(f).iter_messages())
    assert msg.data == payload
    sent = m.StickInput.model_validate_json(payload)
    assert msg.sequence == sent.seq % 2**32
    ns = 0 if sent.t <= 0 else 2**64 - 1 if sent.t * 1e9 >= 2**64 else round(sent.t * 1e9)
    assert msg.publish_time == ns
