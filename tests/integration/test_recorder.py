"""`mrc record` as a real process behind a real router: trial files, SIGKILL then
`mrc log recover`, `mrc replay` into a second recorder, and throughput without gaps."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.reader import NonSeekingReader, make_reader

from schemas import messages as m
from schemas.codec import encode
from schemas.config import Config
from schemas.course import course_path, load_course_text
from services.bus import BusSettings, ZenohBus, open_bus
from tests.support.procs import Proc, mrc, wait_until

pytestmark = pytest.mark.slow


@pytest.fixture
def bus(router: tuple[Proc, str]) -> Iterator[ZenohBus]:
    b = open_bus(BusSettings(connect=(router[1],)))
    try:
        yield b
    finally:
        b.close()


def start_recorder(bus: ZenohBus, endpoint: str, out: Path, *extra: str) -> Proc:
    """`mrc record`, returned once the router routes to it (its token is visible here)."""
    rec = mrc("record", "--out", str(out), "-e", endpoint, *extra, name="record")
    rec.wait_line(lambda s: s.startswith("recording"), 30.0)
    seen = threading.Event()

    def on_alive(key: str, up: bool) -> None:
        if up:
            seen.set()

    h = bus.watch_alive("mrc/r1/alive/recorder", on_alive)
    try:
        wait_until(seen.is_set, 20.0, "the recorder's liveliness token")
    finally:
        h.close()
    return rec


def run_event(run_id: str, kind: str, seq: int, t: float) -> bytes:
    return encode(
        m.RunEvent(
            seq=seq, t=t, run_id=run_id, operator="op03", condition="a2", course="corridor",
            seed=11, kind=kind,  # type: ignore[arg-type]
            course_text=course_path("corridor").read_text() if kind == "start" else "",
            config_json=Config().model_dump_json() if kind == "start" else "",
            software="mrc test",
        )
    )  # fmt: skip


def truth(seq: int) -> bytes:
    t = seq * 0.005
    return encode(
        m.TruthState(
            seq=seq, t=t, x=0.3 * t, y=0.0, phi=0.0, v=0.3, omega=0.0, accel=0.0,
            lat_accel=0.0, tilt=0.0, slide=0.0, toppled=False, contact=False, clearance=0.2,
        )
    )  # fmt: skip


def stick(seq: int) -> bytes:
    return encode(m.StickInput(seq=seq, t=seq * 0.01, left=0.5, right=0.5))


def publish_trial(bus: ZenohBus, run_id: str, n_truth: int, n_stick: int) -> None:
    run_pub = bus.publisher("mrc/r1/run")
    tp, sp = bus.publisher("mrc/r1/truth"), bus.publisher("mrc/r1/stick")
    run_pub.put(run_event(run_id, "start", 0, 0.0))
    for i in range(max(n_truth, n_stick)):
        if i < n_truth:
            tp.put(truth(i))
        if i < n_stick:
            sp.put(stick(i))
    run_pub.put(run_event(run_id, "end", 1, n_truth * 0.005))


def topic_counts(path: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        for _s, ch, _msg in make_reader(f).iter_messages():
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
    return counts


def test_trial_lands_in_its_file_with_metadata_and_course(
    router: tuple[Proc, str], bus: ZenohBus, tmp_path: Path
) -> None:
    out = tmp_path / "logs"
    rec = start_recorder(bus, router[1], out)
    try:
        publish_trial(bus, "op03-a2", 400, 200)
        rec.wait_line(lambda s: s.startswith("closed") and "op03-a2.mcap" in s, 30.0)
    finally:
        code = rec.stop()
    assert code == 0
    path = out / "op03-a2.mcap"
    assert any(s.startswith(f"opened {path}") for s in rec.lines())
    counts = topic_counts(path)
    assert counts["mrc/r1/truth"] == 400
    assert counts["mrc/r1/stick"] == 200
    assert counts["mrc/r1/run"] == 2
    assert counts["/foxglove/tf"] >= 1
    with open(path, "rb") as f:
        reader = make_reader(f)
        meta = {md.name: md.metadata for md in reader.iter_metadata()}
        (att,) = list(reader.iter_attachments())
    assert meta["mrc.run"]["run_id"] == "op03-a2"
    assert meta["mrc.run"]["operator"] == "op03"
    assert meta["mrc.run"]["seed"] == "11"
    assert meta["mrc.run"]["software"] == "mrc test"
    assert Config.model_validate_json(meta["mrc.run"]["config"]) == Config()
    assert load_course_text(att.data.decode(), "attachment").name == "corridor"
    assert meta["mrc.recorder"]["closed"] == "clean"
    assert json.loads(meta["mrc.recorder"]["gaps"]) == {}
    # nothing outside the trial: no rolling file was needed
    assert sorted(p.name for p in out.iterdir()) == ["op03-a2.mcap"]


def test_sigkill_then_recover_keeps_every_complete_chunk(
    router: tuple[Proc, str], bus: ZenohBus, tmp_path: Path
) -> None:
    out = tmp_path / "logs"
    rec = start_recorder(bus, router[1], out, "--flush-interval", "0.2")
    path = out / "killed.mcap"
    sent = [0]
    stop = threading.Event()
    rate = 2000.0  # msg/s

    def publish() -> None:
        bus.put("mrc/r1/run", run_event("killed", "start", 0, 0.0))
        pub = bus.publisher("mrc/r1/truth")
        t0 = time.monotonic()
        while not stop.is_set():
            pub.put(truth(sent[0]))
            sent[0] += 1
            delay = t0 + sent[0] / rate - time.monotonic()
            if delay > 0:
                stop.wait(delay)

    th = threading.Thread(target=publish, daemon=True)
    th.start()
    try:
        # several flushes have reached the disk
        wait_until(lambda: path.exists() and path.stat().st_size > 20_000, 30.0, "flushed chunks")
        os.killpg(rec.popen.pid, signal.SIGKILL)
        rec.popen.wait(10)
        at_kill = sent[0]
    finally:
        stop.set()
        th.join(10)
        rec.kill()
    assert rec.popen.returncode == -signal.SIGKILL

    before = path.read_bytes()
    # An independent reader: mcap's own non-seeking reader, up to where it raises.
    independent = 0
    with open(path, "rb") as f:
        try:
            for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
                independent += 1
        except Exception:  # the cut-off end is expected to raise
            pass
    fix = mrc("log", "recover", str(path), name="recover")
    assert fix.popen.wait(60) == 0, fix.lines("err")
    assert path.read_bytes() == before  # the input is never modified
    out_path = out / "killed.recovered.mcap"
    counts = topic_counts(out_path)
    with open(out_path, "rb") as f:
        reader = make_reader(f)
        seqs = [msg.sequence for _s, _c, msg in reader.iter_messages(topics=["mrc/r1/truth"])]
        meta = {md.name for md in reader.iter_metadata()}
        atts = [a.name for a in reader.iter_attachments()]
    kept = sum(counts.values())
    assert kept == independent  # every message in a complete chunk, nothing more
    assert seqs == list(range(len(seqs)))  # a prefix of what was sent, with no hole
    assert meta >= {"mrc.run", "mrc.recover"}
    assert atts == ["course.yaml"]
    lost = at_kill - len(seqs)
    # at most one flush interval of messages (plus scheduling slack) is lost
    assert 0 <= lost <= rate * 0.2 * 3, (lost, at_kill)
    summary = "\n".join(fix.lines())
    assert "kept" in summary
    assert "lost" in summary
    print(f"SIGKILL at {at_kill} sent: kept {len(seqs)}, lost {lost} ({lost / rate:.3f} s)")


def test_replay_republishes_what_was_recorded(
    router: tuple[Proc, str], bus: ZenohBus, tmp_path: Path
) -> None:
    first, second = tmp_path / "a", tmp_path / "b"
    rec = start_recorder(bus, router[1], first)
    try:
        publish_trial(bus, "rp1", 300, 150)
        rec.wait_line(lambda s: s.startswith("closed") and "rp1.mcap" in s, 30.0)
    finally:
        assert rec.stop() == 0
    original = topic_counts(first / "rp1.mcap")

    rec2 = start_recorder(bus, router[1], second)
    try:
        rp = mrc("replay", str(first / "rp1.mcap"), "--rate", "0", "--robot", "r9",
                 "-e", router[1], name="replay")  # fmt: skip
        assert rp.popen.wait(60) == 0, rp.lines("err")
        rec2.wait_line(lambda s: s.startswith("closed") and "rp1.mcap" in s, 30.0)
    finally:
        assert rec2.stop() == 0
    assert any("replayed 452 messages" in s for s in rp.lines())
    replayed = topic_counts(second / "rp1.mcap")
    for name in ("run", "truth", "stick"):
        assert replayed[f"mrc/r9/{name}"] == original[f"mrc/r1/{name}"]
    with open(second / "rp1.mcap", "rb") as f:
        meta = {md.name: md.metadata for md in make_reader(f).iter_metadata()}
    assert meta["mrc.run"]["robot"] == "r9"
    assert json.loads(meta["mrc.recorder"]["gaps"]) == {}


def test_throughput_without_gaps(router: tuple[Proc, str], bus: ZenohBus, tmp_path: Path) -> None:
    out = tmp_path / "logs"
    rec = start_recorder(bus, router[1], out)
    n = 50_000
    payloads = [truth(i) for i in range(n)]
    pub = bus.publisher("mrc/r1/truth")
    t0 = time.perf_counter()
    for p in payloads:
        pub.put(p)
    sent_s = time.perf_counter() - t0
    # Same session, so delivered after every truth: once its trial opens, all have arrived.
    bus.put("mrc/r1/run", run_event("marker", "start", 0, 0.0))
    rec.wait_line(lambda s: s.startswith("opened") and "marker.mcap" in s, 60.0)
    assert rec.stop(60) == 0
    (path,) = [p for p in out.iterdir() if p.name.startswith("rec-")]
    with open(path, "rb") as f:
        reader = make_reader(f)
        times = [msg.log_time for _s, _c, msg in reader.iter_messages()]
        meta = {md.name: md.metadata for md in reader.iter_metadata()}
    assert len(times) == n
    assert json.loads(meta["mrc.recorder"]["gaps"]) == {}
    assert json.loads(meta["mrc.recorder"]["dropped"]) == {}
    # The marker's trial was still open at SIGINT: closed cleanly all the same.
    with open(out / "marker.mcap", "rb") as f:
        closed = {md.name: md.metadata for md in make_reader(f).iter_metadata()}
    assert closed["mrc.recorder"]["closed"] == "clean"
    assert closed["mrc.recorder"]["close_reason"] == "shutdown"
    span = (max(times) - min(times)) / 1e9
    print(f"published {n / sent_s:,.0f} msg/s; recorded {n / span:,.0f} msg/s, no gap")
