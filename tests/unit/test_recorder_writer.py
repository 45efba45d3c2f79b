"""The log writer against the format document: every field read back with mcap's reader."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader
from mcap.records import Message as McapMessage
from mcap.records import Schema

from schemas import messages as m
from schemas.codec import encode
from schemas.config import Config
from schemas.course import course_path, load_course_text
from schemas.errors import LogError
from schemas.export import model_schema
from services.recorder.writer import (
    LIBRARY,
    ChannelConflictError,
    LogWriter,
    software_version,
)
from tests.support.samples import SAMPLES

COURSE_TEXT = course_path("corridor").read_text()
CONFIG_JSON = Config().model_dump_json()


def start_event(run_id: str = "op3-a2") -> m.RunEvent:
    return m.RunEvent(
        seq=0,
        t=0.25,
        run_id=run_id,
        operator="3",
        condition="a2",
        course="corridor",
        seed=7,
        kind="start",
        course_text=COURSE_TEXT,
        config_json=CONFIG_JSON,
        software="mrc 0.1.0",
    )


def test_round_trip_every_field(tmp_path: Path) -> None:
    path = tmp_path / "op3-a2.mcap"
    w = LogWriter(path)
    run = start_event()
    w.start_run(run, "r1", 1_000)
    written: list[tuple[str, m.Message, int]] = []
    for i, (name, msg) in enumerate(SAMPLES.items()):
        key = f"mrc/r1/{name}" if name != "done" else "mrc/r1/done/controller"
        cid = w.channel(key, type(msg))
        log_ns = 2_000 + i
        w.message(cid, log_ns, encode(msg), round(msg.t * 1e9), msg.seq)
        written.append((key, msg, log_ns))
    # seq is stored mod 2³²
    big = m.StickInput(seq=(1 << 32) + 5, t=1.5, left=0.0, right=0.0)
    w.message(w.channel("mrc/r1/stick", m.StickInput), 9_000, encode(big), 1_500_000_000, big.seq)
    w.stats.received["mrc/r1/stick"] = 2
    w.stats.gaps["mrc/r1/stick"] = 3
    w.close("end")

    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        assert header.library == LIBRARY == f"mrc {software_version()}"
        assert header.profile == ""
        summary = reader.get_summary()
        assert summary is not None
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        got = list(reader.iter_messages(log_time_order=False))
        metas = {md.name: md.metadata for md in reader.iter_metadata()}
        atts = list(reader.iter_attachments())

    by_topic: dict[str, list[tuple[Schema, McapMessage]]] = {}
    for sch, channel, rec in got:
        assert channel.message_encoding == "json"
        assert sch is not None
        assert sch.encoding == "jsonschema"
        by_topic.setdefault(channel.topic, []).append((sch, rec))
    for key, sent, log_ns in written:
        schema, rec = by_topic[key][0]
        model = type(sent)
        assert schema.name == model.__name__
        assert schema.data == json.dumps(model_schema(model)).encode()
        js = json.loads(schema.data)
        jsonschema.Draft202012Validator.check_schema(js)
        jsonschema.validate(json.loads(rec.data), js)
        assert rec.data == encode(sent)
        assert rec.log_time == log_ns
        assert rec.publish_time == round(sent.t * 1e9)
        assert rec.sequence == sent.seq
    stick_recs = [r for _, r in by_topic["mrc/r1/stick"]]
    assert stick_recs[-1].sequence == 5

    run_md = metas["mrc.run"]
    assert run_md == {
        "run_id": "op3-a2",
        "operator": "3",
        "condition": "a2",
        "course": "corridor",
        "seed": "7",
        "robot": "r1",
        "software": "mrc 0.1.0",
        "config": CONFIG_JSON,
        "start_t": "0.25",
        "practice": "false",
    }
    assert Config.model_validate_json(run_md["config"]) == Config()
    (att,) = atts
    assert (att.name, att.media_type) == ("course.yaml", "application/yaml")
    assert load_course_text(att.data.decode(), "attachment").name == "corridor"

    rec_md = metas["mrc.recorder"]
    assert rec_md["closed"] == "clean"
    assert json.loads(rec_md["received"]) == {"mrc/r1/stick": 2}
    assert json.loads(rec_md["gaps"]) == {"mrc/r1/stick": 3}
    assert json.loads(rec_md["rejected"]) == {}
    assert json.loads(rec_md["dropped"]) == {}
    assert all(isinstance(v, str) for md in metas.values() for v in md.values())


def test_schema_registered_once_per_model_channel_once_per_key(tmp_path: Path) -> None:
    w = LogWriter(tmp_path / "a.mcap")
    a = w.channel("mrc/r1/stick", m.StickInput)
    b = w.channel("mrc/r2/stick", m.StickInput)
    assert a != b
    assert w.channel("mrc/r1/stick", m.StickInput) == a
    w.close()
    with open(tmp_path / "a.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert len(summary.schemas) == 1
    assert sorted(c.topic for c in summary.channels.values()) == ["mrc/r1/stick", "mrc/r2/stick"]


def test_a_key_cannot_change_type(tmp_path: Path) -> None:
    w = LogWriter(tmp_path / "a.mcap")
    w.channel("mrc/r1/stick", m.StickInput)
    with pytest.raises(ChannelConflictError, match=r"mrc/r1/stick carries StickInput"):
        w.channel("mrc/r1/stick", m.MotorCommand)
    w.close()


def test_never_overwrites(tmp_path: Path) -> None:
    (tmp_path / "x.mcap").write_bytes(b"precious")
    with pytest.raises(LogError, match=r"x\.mcap: cannot create"):
        LogWriter(tmp_path / "x.mcap")
    assert (tmp_path / "x.mcap").read_bytes() == b"precious"
