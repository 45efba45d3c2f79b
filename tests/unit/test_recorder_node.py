"""The recorder service on the in-memory bus: the writer thread takes what the bus holds and
writes it, a full bus queue drops the oldest (missing by seq), teardown closes every file."""

from __future__ import annotations

import json
import time
from pathlib import Path

from mcap.reader import make_reader

from schemas import messages as m
from schemas.codec import encode
from services.bus import MemoryBus
from services.recorder.node import Recorder, RecorderSettings
from services.runner import Node, NodeSettings


def stick(seq: int) -> bytes:
    return encode(m.StickInput(seq=seq, t=seq * 0.01, left=0.0, right=0.0))


def test_service_records_everything_and_closes_on_teardown(tmp_path: Path) -> None:
    bus = MemoryBus()
    node = Node(NodeSettings(name="recorder"), bus)
    files: list[tuple[str, str]] = []
    rec = Recorder(RecorderSettings(out=tmp_path), lambda k, p, d: files.append((k, p.name)))
    rec.setup(node)
    node.token()
    assert bus.tokens == {"mrc/r1/alive/recorder": 1}
    for s in range(500):
        bus.put("mrc/r1/stick", stick(s))
    bus.put("mrc/r2/motor", encode(m.MotorCommand(seq=0, t=0.0, torque_l=0.0, torque_r=0.0)))
    rec.step(node)
    rec.teardown(node)
    node.close()
    (path,) = tmp_path.iterdir()
    assert [k for k, _ in files] == ["opened", "closed"]
    with open(path, "rb") as f:
        reader = make_reader(f)
        seqs = [msg.sequence for _s, ch, msg in reader.iter_messages(topics=["mrc/r1/stick"])]
        meta = {md.name: md.metadata for md in reader.iter_metadata()}
    assert seqs == list(range(500))
    assert json.loads(meta["mrc.recorder"]["received"]) == {"mrc/r1/stick": 500, "mrc/r2/motor": 1}
    assert node.counters.received == {"stick": 500, "motor": 1}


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
    rec.teardown(node)
    (path,) = tmp_path.iterdir()
    with open(path, "rb") as f:
        reader = make_reader(f)
        seqs = [msg.sequence for _s, _c, msg in reader.iter_messages()]
        meta = {md.name: md.metadata for md in reader.iter_metadata()}
    assert seqs == [0, 3, 4, 5]
    assert json.loads(meta["mrc.recorder"]["gaps"]) == {"mrc/r1/stick": 2}
