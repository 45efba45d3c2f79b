"""The recorder's mcap message path writes the same file, byte for byte, as the library's."""

from __future__ import annotations

import io
import logging
import re
import tomllib
from pathlib import Path

import mcap
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from packaging.version import Version

from services.recorder.fast_mcap import TESTED, FastWriter, mcap_version

REPO = Path(__file__).resolve().parents[2]


def oldest_allowed() -> str:
    """The lower bound of pyproject's mcap dependency."""
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    spec = next(d for d in deps if re.match(r"mcap\b", d))
    found = re.search(r">=\s*([\w.]+)", spec)
    assert found, f"pyproject's {spec!r} has no lower bound"
    return found.group(1)


def _file(
    cls: type[Writer], messages: list[tuple[int, int, bytes, int, int]], chunked: bool = True
) -> bytes:
    out = io.BytesIO()
    w = cls(out, chunk_size=4096, compression=CompressionType.ZSTD, use_chunking=chunked)
    w.start(profile="mrc", library="test")
    sid = w.register_schema("S", "jsonschema", b"{}")
    a = w.register_channel("mrc/r1/stick", "json", sid)
    b = w.register_channel("mrc/r1/motor", "json", sid)
    for ch, log, data, pub, seq in messages:
        w.add_message([a, b][ch], log, data, pub, seq)
    w.add_metadata("m", {"k": "v"})
    w.finish()  # type: ignore[no-untyped-call]
    return out.getvalue()


def _messages() -> list[tuple[int, int, bytes, int, int]]:
    rng = np.random.default_rng(7)
    messages = []
    for i in range(3000):  # many chunks of 4 KiB
        log = 1_000_000 + i * 1000 + int(rng.integers(-5000, 5000))  # out of order at times
        data = b'{"seq":%d,"t":%f}' % (i, i / 1000) + b"x" * int(rng.integers(0, 200))
        messages.append((int(rng.integers(0, 2)), log, data, log - 7, i % 2**32))
    return messages


def test_same_bytes_as_the_library_across_chunks_channels_and_unordered_times() -> None:
    # Else this would compare the library with itself.
    assert FastWriter(io.BytesIO()).fast, (
        f"installed mcap {mcap_version()} is not in fast_mcap.TESTED: check it here, then add it"
    )
    messages = _messages()
    fast = _file(FastWriter, messages)
    assert fast == _file(Writer, messages)
    reader = make_reader(io.BytesIO(fast))
    got = [(m.log_time, m.sequence) for _s, _c, m in reader.iter_messages(log_time_order=False)]
    assert got == [(log, seq) for _ch, log, _d, _p, seq in messages]
    summary = reader.get_summary()
    assert summary is not None
    assert summary.statistics is not None
    assert summary.statistics.message_count == 3000
    assert summary.statistics.message_start_time == min(m[1] for m in messages)


def test_an_unchunked_writer_takes_the_library_path() -> None:
    assert not FastWriter(io.BytesIO(), use_chunking=False).fast
    messages = _messages()[:50]
    assert _file(FastWriter, messages, chunked=False) == _file(Writer, messages, chunked=False)


def test_an_untested_mcap_version_takes_the_library_path_and_writes_a_readable_file(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(mcap, "__version__", "1.99.0")
    caplog.set_level(logging.DEBUG, logger="mrc.recorder")
    assert not FastWriter(io.BytesIO()).fast
    assert "library's (mcap 1.99.0 is not among the tested" in caplog.text
    messages = _messages()[:500]
    data = _file(FastWriter, messages)
    assert data == _file(Writer, messages)
    reader = make_reader(io.BytesIO(data))
    got = [(m.log_time, m.data) for _s, _c, m in reader.iter_messages(log_time_order=False)]
    assert got == [(log, d) for _ch, log, d, _p, _seq in messages]


def test_the_oldest_mcap_pyproject_allows_is_the_oldest_tested() -> None:
    # tests/integration/test_mcap_versions.py runs the byte comparison on that version.
    low = Version(oldest_allowed())
    assert low == min(Version(v) for v in TESTED), (
        f"pyproject allows mcap>={low}, fast_mcap.TESTED starts at {min(TESTED, key=Version)}"
    )
