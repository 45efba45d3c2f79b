"""mcap's Writer with a message path that packs a Message record in one struct call.

The library's add_message builds a Message dataclass and writes it field by field (seven
struct calls and three seeks per message), and each chunk's message index takes two struct
calls per message: together two thirds of the recorder's time per message. This does the
same bookkeeping (statistics, chunk times, message index) and writes the same bytes;
tests/unit/test_fast_mcap.py checks files byte for byte against the library's path. It
reaches into the Writer's private state, so it is used only with the mcap versions in TESTED
(tests/integration/test_mcap_versions.py checks the oldest); any other takes the library's path.
"""

from __future__ import annotations

import logging
import struct
from typing import Any

import mcap
from mcap.records import MessageIndex
from mcap.writer import Writer

_MESSAGE = 0x05  # mcap Opcode.MESSAGE
_INDEX = 0x07  # mcap Opcode.MESSAGE_INDEX
_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish
_FIELDS = 2 + 4 + 8 + 8  # channel id, sequence, log time, publish time

# The mcap releases whose Writer internals this path was checked against, byte for byte. The
# oldest must be pyproject's lower bound (tests/unit/test_fast_mcap.py checks that).
TESTED = frozenset({"1.5.0", "1.6.0"})

log = logging.getLogger("mrc.recorder")


def mcap_version() -> str:
    """The version of the mcap package imported (its own `__version__`, not the metadata of
    whichever distribution is installed: a shadowing copy on sys.path would differ)."""
    return str(getattr(mcap, "__version__", "unknown"))


class _Index(MessageIndex):
    """A chunk's message index written in one struct call (the library: two per message)."""

    def write(self, stream: Any) -> None:
        n = len(self.records)
        flat = [v for pair in self.records for v in pair]
        body = struct.pack(f"<HI{2 * n}Q", self.channel_id, 16 * n, *flat)
        stream.write(struct.pack("<BQ", _INDEX, len(body)) + body)


def _knows(w: Writer) -> bool:
    """Whether `w` has the private state this path updates (mcap 1.x's chunked Writer)."""
    names = ("_Writer__chunk_builder", "_Writer__statistics", "_Writer__chunk_size")
    if not all(hasattr(w, n) for n in names):
        return False
    cb: Any = getattr(w, "_Writer__chunk_builder")  # noqa: B009  (private, untyped)
    return cb is not None and all(
        hasattr(cb, n)
        for n in ("message_indices", "record_writer", "num_messages", "message_start_time")
    )


class FastWriter(Writer):
    """A chunked mcap Writer whose add_message is the library's, repacked."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        v = mcap_version()
        if v not in TESTED:
            self._fast = False
            why = f"mcap {v} is not among the tested {', '.join(sorted(TESTED))}"
        else:
            self._fast = _knows(self)
            why = f"mcap {v}" if self._fast else f"mcap {v}, unchunked or unexpected internals"
        log.debug("mcap message path: %s (%s)", "fast" if self._fast else "library's", why)

    @property
    def fast(self) -> bool:
        """Whether add_message takes this module's path (else the library's)."""
        return self._fast

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        if not self._fast:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        w: Any = self  # the library's private state, untyped
        st = w._Writer__statistics
        if st.message_count == 0 or log_time < st.message_start_time:
            st.message_start_time = log_time
        st.message_end_time = max(st.message_end_time, log_time)
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        cb = w._Writer__chunk_builder
        if cb.num_messages == 0 or log_time < cb.message_start_time:
            cb.message_start_time = log_time
        cb.message_end_time = max(cb.message_end_time, log_time)
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = _Index(channel_id=channel_id, records=[])
        buf = cb.record_writer._buffer
        index.records.append((log_time, buf.tell()))
        cb.num_messages += 1
        size = _FIELDS + len(data)
        buf.write(_HEAD.pack(_MESSAGE, size, channel_id, sequence, log_time, publish_time))
        buf.write(data)
        if buf.tell() > w._Writer__chunk_size:
            w._Writer__finalize_chunk()
