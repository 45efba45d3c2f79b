"""Reading a cut-off log up to its last complete chunk; `recover` keeps exactly that."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from mcap.reader import make_reader

from schemas import messages as m
from schemas.codec import encode
from schemas.course import course_path
from schemas.errors import LogError
from services.recorder.recover import default_out, recover
from services.recorder.writer import LogWriter

PER_CHUNK = 100
CHUNKS = 5


def start() -> m.RunEvent:
    return m.RunEvent(
        seq=0, t=0.0, run_id="k", operator="1", condition="a1", course="corridor", seed=0,
        kind="start", course_text=course_path("corridor").read_text(),
    )  # fmt: skip


def write_log(path: Path, finish: bool) -> list[int]:
    """A log of CHUNKS flushed chunks of PER_CHUNK stick messages; the end offset of each."""
    w = LogWriter(path)
    w.start_run(start(), "r1", 0)
    cid = w.channel("mrc/r1/stick", m.StickInput)
    ends = []
    for s in range(CHUNKS * PER_CHUNK):
        w.message(cid, 1000 + s, encode(m.StickInput(seq=s, t=s * 0.01, left=0, right=0)), 0, s)
        if (s + 1) % PER_CHUNK == 0:
            w.flush()
            ends.append(w.size)
    if finish:
        w.close("end")
    return ends


def cut(src: Path, dst: Path, n: int) -> Path:
    dst.write_bytes(src.read_bytes()[:n])
    return dst


@pytest.fixture
def log(tmp_path: Path) -> tuple[Path, list[int]]:
    p = tmp_path / "full.mcap"
    return p, write_log(p, finish=True)


@pytest.mark.parametrize("chunks_kept", range(CHUNKS - 1))  # cut inside the next chunk
@pytest.mark.parametrize("extra", [0, 1, 9, 25, 200])
def test_recover_keeps_every_complete_chunk(
    tmp_path: Path, log: tuple[Path, list[int]], chunks_kept: int, extra: int
) -> None:
    full, ends = log
    killed = cut(full, tmp_path / "killed.mcap", ends[chunks_kept] + extra)
    before = hashlib.sha256(killed.read_bytes()).hexdigest()
    r = recover(killed)
    assert hashlib.sha256(killed.read_bytes()).hexdigest() == before  # input untouched
    assert r.out == tmp_path / "killed.recovered.mcap"
    assert r.messages == (chunks_kept + 1) * PER_CHUNK
    assert r.lost_bytes == extra
    assert not r.clean_source
    with open(r.out, "rb") as f:
        reader = make_reader(f)
        msgs = list(reader.iter_messages())
        metas = [md.name for md in reader.iter_metadata()]
        atts = [a.name for a in reader.iter_attachments()]
        header = reader.get_header()
    assert [msg.sequence for _s, _c, msg in msgs] == list(range(len(msgs)))
    assert {(ch.topic, s.name if s else None) for s, ch, _ in msgs} == {
        ("mrc/r1/stick", "StickInput")
    }
    assert header.library.startswith("mrc ")
    assert metas == ["mrc.run", "mrc.recover"]
    assert atts == ["course.yaml"]
    assert "lost" in r.summary()


def test_recover_of_a_complete_file_keeps_everything(
    tmp_path: Path, log: tuple[Path, list[int]]
) -> None:
    full, _ = log
    r = recover(full, tmp_path / "copy.mcap")
    assert r.clean_source
    assert r.messages == CHUNKS * PER_CHUNK
    assert r.metadata == ["mrc.run", "mrc.recorder"]
    assert "lost nothing" in r.summary()


def test_an_unfinished_writer_file_is_read_up_to_its_last_flush(tmp_path: Path) -> None:
    # The writer object is never finished: exactly what a SIGKILL leaves on disk.
    p = tmp_path / "open.mcap"
    write_log(p, finish=False)
    r = recover(p)
    assert r.messages == CHUNKS * PER_CHUNK
    assert r.lost_bytes == 0
    assert "stopped before finishing" in r.stopped


def test_refusals(tmp_path: Path, log: tuple[Path, list[int]]) -> None:
    full, _ = log
    with pytest.raises(LogError, match="must not be the input"):
        recover(full, full)
    taken = tmp_path / "taken.mcap"
    taken.write_bytes(b"x")
    with pytest.raises(LogError, match="exists already"):
        recover(full, taken)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"definitely not mcap")
    with pytest.raises(LogError, match=r"bad.mcap: not an MCAP file"):
        recover(bad)
    assert not default_out(bad).exists()
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogError, match="empty file"):
        recover(empty)
    with pytest.raises(LogError, match="cannot open"):
        recover(tmp_path / "missing.mcap")
