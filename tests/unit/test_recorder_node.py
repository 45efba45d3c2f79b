"""The recorder service on the in-memory bus: the writer thread takes what the bus holds and
writes it, a full bus queue drops the oldest (missing by seq), stopping closes every file,
and each file opened or closed is announced on `recording`."""

from __future__ import annotations

import json
import time
from pathlib import Path

from mcap.reader import make_reader

from schemas import messages as m
from schemas.codec import encode
from services.bus import MemoryBus, Queued
from services.recorder.node import Recorder, RecorderSettings
from services.recorder.routing import ROLLING_PREFIX
from services.runner import Node, NodeSettings, StopFlag
from tests.support.samples import run_event


def stopped() -> StopFlag:
    stop = StopFlag()
    stop.set()
    return stop


def stick(seq: int) -> bytes:
    return encode(m.StickInput(seq=seq, t=seq * 0.01, left=0.0, right=0.0))


def test_service_records_everything_and_closes_on_teardown(tmp_path: Path) -> None:
    bus = MemoryBus()
    node = Node(NodeSettings(name="recorder"), bus)
    files: list[tuple[str, str]] = []
    rec = Recorder(RecorderSettings(out=tmp_path), lambda e: files.append((e.kind, e.path.name)))
    heard = Queued()
    bus.subscribe("mrc/*/recording", heard)
    rec.setup(node)
    node.token()
    assert bus.tokens == {"mrc/r1/alive/recorder": 1}
    for s in range(500):
        bus.put("mrc/r1/stick", stick(s))
    bus.put("mrc/r2/motor", encode(m.MotorCommand(seq=0, t=0.0, torque_l=0.0, torque_r=0.0)))
    bus.put("mrc/r1/run", encode(run_event("T1", "start")))
    bus.put("mrc/r1/stick", stick(500))
    bus.put("mrc/r1/run", encode(run_event("T1", "end", seq=1)))
    rec.run(node, stopped())  # what the bus holds is written before the files close
    node.close()
    rolling, trial = sorted(tmp_path.iterdir(), key=lambda p: p.name.startswith("T1"))
    assert rolling.name.startswith(ROLLING_PREFIX)
    assert trial.name == "T1.mcap"
    assert [k for k, _ in files] == ["opened", "opened", "closed", "closed"]
    announced = heard.drain()
    said = [m.RecordingEvent.model_validate_json(p) for _, p in announced]
    assert [k for k, _ in announced] == [
        "mrc/r1/recording"
    ] * 4  # the trial's robot, and the recorder's own
    assert [(e.kind, e.run_id, e.path) for e in said] == [
        ("opened", "", str(rolling.resolve())),
        ("opened", "T1", str(trial.resolve())),
        ("closed", "T1", str(trial.resolve())),
        ("closed", "", str(rolling.resolve())),
    ]
    assert [e.seq for e in said] == [0, 1, 2, 3]
    with open(trial, "rb") as f:
        sticks = [
            msg.sequence
            for _s, ch, msg in make_reader(f).iter_messages()
            if ch.topic == "mrc/r1/stick"
        ]
    assert sticks == [500]
    path = rolling
    with open(path, "rb") as f:
        reader = make_reader(f)
        seqs = [msg.sequence for _s, ch, msg in reader.iter_messages(topics=["mrc/r1/stick"])]
        meta = {md.name: md.metadata for md in reader.iter_metadata()}
    assert seqs == list(range(500))
    received = json.loads(meta["mrc.recorder"]["received"])
    assert received == {"mrc/r1/stick": 500, "mrc/r2/motor": 1}  # not its own announcements
    assert node.counters.received == {"stick": 501, "motor": 1, "run": 2}


def test_a_full_bus_queue_drops_the_oldest_and_the_file_shows_them_missing(
    tmp_path: Path,
) -> None:
    bus = MemoryBus()
    node = Node(NodeSettings(name="recorder"), bus)
    rec = Recorder(RecorderSettings(out=tmp_path, queue_max=3))
    rec.setup(node)
    bus.put("mrc/r1/stick", stick(0))
    deadline = time.monotonic() + 10.0
    while not any(tmp_path.iterdir()):  # seq 0 taken: its file is open
        assert time.monotonic() < deadline, "the writer took nothing in 10 s"
        time.sleep(0.005)
    with bus._lock:  # the writer cannot drain meanwhile: the queue holds the newest 3
        for s in range(1, 6):
            bus.put("mrc/r1/stick", stick(s))
    rec.run(node, stopped())
    (path,) = tmp_path.iterdir()
    with open(path, "rb") as f:
        reader = make_reader(f)
        seqs = [msg.sequence for _s, _c, msg in reader.iter_messages(topics=["mrc/r1/stick"])]
        meta = {md.name: md.metadata for md in reader.iter_metadata()}
    assert seqs == [0, 3, 4, 5]
    assert json.loads(meta["mrc.recorder"]["gaps"]) == {"mrc/r1/stick": 2}
