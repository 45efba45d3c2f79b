"""`log_info`: counts, times and rates per channel, run metadata, gaps from the recorder's
record or recomputed from seq, and how the file ended."""

from __future__ import annotations

from pathlib import Path

import pytest

from schemas import messages as m
from schemas.codec import encode
from schemas.course import course_path
from schemas.errors import LogError
from services.recorder.info import format_info, info_json, log_info
from services.recorder.routing import Routing, RoutingOptions

MS = 1_000_000


def record(tmp_path: Path, seqs: list[int]) -> Routing:
    r = Routing(RoutingOptions(out=tmp_path))
    start = m.RunEvent(
        seq=0, t=0.0, run_id="i1", operator="4", condition="a2", course="corridor", seed=3,
        kind="start", course_text=course_path("corridor").read_text(),
    )  # fmt: skip
    r.handle(0, "mrc/r1/run", encode(start))
    for i, s in enumerate(seqs):  # 100 Hz in log time
        r.handle(10 * MS * i, "mrc/r1/stick", encode(m.StickInput(seq=s, t=0.0, left=0, right=0)))
    return r


def test_clean_trial_file(tmp_path: Path) -> None:
    r = record(tmp_path, [0, 1, 2, 5, 6])
    r.close_all()
    info = log_info(tmp_path / "i1.mcap")
    assert info.clean
    assert info.end == "clean"
    assert info.library.startswith("mrc ")
    assert info.run is not None
    assert (info.run["run_id"], info.run["operator"], info.run["seed"]) == ("i1", "4", "3")
    ch = {c.topic: c for c in info.channels}
    stick = ch["mrc/r1/stick"]
    assert (stick.schema, stick.count, stick.first_ns, stick.last_ns) == (
        "StickInput", 5, 0, 40 * MS,
    )  # fmt: skip
    assert stick.rate == pytest.approx(100.0)
    assert info.gaps == {"mrc/r1/stick": 2}
    assert info.gaps_source == "recorder"
    assert info.attachments[0][:2] == ("course.yaml", "application/yaml")
    text = format_info(info)
    assert "from the recorder's mrc.recorder record" in text
    assert "run_id=i1" in text
    js = info_json(info)
    assert [c["topic"] for c in js["channels"]][-2:] == ["mrc/r1/run", "mrc/r1/stick"]
    assert js["gaps"] == {"mrc/r1/stick": 2}


def test_killed_file_gaps_recomputed_and_said_so(tmp_path: Path) -> None:
    r = record(tmp_path, [0, 1, 2, 5, 6, 7, 10])
    r.tick(force_flush=True)  # on disk, never closed: as a SIGKILL leaves it
    info = log_info(tmp_path / "i1.mcap")
    assert not info.clean
    assert info.end.startswith("not finished")
    assert info.gaps == {"mrc/r1/stick": 4}
    assert info.gaps_source == "sequence"
    assert "recomputed from sequence numbers" in format_info(info)
    r.close_all()


def test_bad_files_name_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "junk.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n garbage")
    with pytest.raises(LogError, match=r"junk.mcap: not an MCAP file"):
        log_info(bad)
    with pytest.raises(LogError, match=r"nothing.mcap: cannot open"):
        log_info(tmp_path / "nothing.mcap")
