"""The recorder's mcap message path writes the same file, byte for byte, as the library's."""

from __future__ import annotations

import io

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from services.recorder.fast_mcap import FastWriter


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
    w.finish()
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
    messages = _messages()[:50]
    assert _file(FastWriter, messages, chunked=False) == _file(Writer, messages, chunked=False)
