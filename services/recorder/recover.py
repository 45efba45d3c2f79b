"""Reading a log front to back without its index (so a killed writer's file can be read up
to its last complete chunk) and rebuilding such a file with `recover`."""

from __future__ import annotations

import json
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import EndOfFile, McapError
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from schemas.errors import LogError
from services.recorder.writer import CHUNK_SIZE

RECOVER_METADATA = "mrc.recover"
Record = Header | Schema | Channel | Message | Metadata | Attachment

try:  # zstandard's error type, when the package is there
    from zstandard import ZstdError
except ImportError:  # pragma: no cover
    ZstdError = ValueError  # type: ignore[misc, assignment]

_TRUNCATED = (EndOfFile, McapError, struct.error, ValueError, ZstdError, zlib.error, EOFError)


@dataclass
class Scan:
    """Where a front-to-back read of a log ended and what it met on the way."""

    path: Path
    size: int = 0
    good_bytes: int = 0  # end of the last complete record of the data section
    clean: bool = False  # reached DataEnd and the footer: the writer finished the file
    data_end: bool = False
    stopped: str = ""  # why reading stopped early ("" when clean)
    chunks: int = 0
    records: dict[str, int] = field(default_factory=dict)

    @property
    def lost_bytes(self) -> int:
        return max(self.size - self.good_bytes, 0) if not self.clean else 0


def scan(path: Path, scan_state: Scan | None = None) -> Iterator[Record]:
    """Yield the data-section records of `path` in file order: Header, Schema, Channel,
    Message, Metadata, Attachment (chunks opened, CRCs checked). Stops quietly at the first
    incomplete or damaged record; `scan_state` (if given) tells where and why.

    Raises LogError if the file cannot be opened or is not an MCAP file at all.
    """
    st = scan_state if scan_state is not None else Scan(path)
    try:
        f: IO[bytes] = open(path, "rb")  # noqa: SIM115  (closed in finally)
    except OSError as exc:
        raise LogError(str(path), f"cannot open: {exc.strerror or exc}") from exc
    try:
        st.size = os.fstat(f.fileno()).st_size
        if st.size == 0:
            raise LogError(str(path), "empty file, not an MCAP log")
        reader = StreamReader(f, emit_chunks=True, validate_crcs=False)
        yield from _data_records(reader.records, f, st, path)
        if not st.clean and not st.stopped:
            st.stopped = "no summary or footer: the writer did not finish the file"
    finally:
        f.close()


def _data_records(
    records: Iterator[McapRecord], f: IO[bytes], st: Scan, path: Path
) -> Iterator[Record]:
    """The data section's records of the stream `records` (read from `f`), chunks opened;
    the summary section only checked for the footer."""
    first = True
    while (rec := _next_record(records, f, st, path, first)) is not None:
        if first and not isinstance(rec, Header):
            raise LogError(str(path), "not an MCAP file: no header record")
        first = False
        if st.data_end:
            if isinstance(rec, Footer):
                st.clean = True
            continue  # the summary section repeats what the data section held
        if isinstance(rec, Chunk):
            inner = _open_chunk(rec, f, st)
            if inner is None:
                break
            for r in inner:
                _count(st, r)
                yield r  # type: ignore[misc]
            continue
        st.good_bytes = f.tell()
        if isinstance(rec, DataEnd):
            st.data_end = True
            continue
        if isinstance(rec, Header | Schema | Channel | Message | Metadata | Attachment):
            _count(st, rec)
            yield rec


def _next_record(
    records: Iterator[McapRecord], f: IO[bytes], st: Scan, path: Path, first: bool
) -> McapRecord | None:
    """The next record; None at the end, or at an incomplete or damaged one (`st.stopped`
    says why). LogError when not even the first record reads: not an MCAP file."""
    try:
        return next(records)
    except StopIteration:
        return None
    except _TRUNCATED as exc:
        if first:
            raise LogError(str(path), f"not an MCAP file: {exc}") from None
        st.stopped = _why(exc, f.tell(), st)
        return None


def _open_chunk(rec: Chunk, f: IO[bytes], st: Scan) -> list[McapRecord] | None:
    """The records of a chunk (CRC checked), counted in `st`; None if it is damaged."""
    try:
        inner = breakup_chunk(rec, validate_crc=True)
    except _TRUNCATED as exc:
        st.stopped = f"chunk {st.chunks + 1} is damaged: {exc}"
        return None
    st.chunks += 1
    st.good_bytes = f.tell()
    return inner


def _count(st: Scan, rec: McapRecord) -> None:
    name = type(rec).__name__
    st.records[name] = st.records.get(name, 0) + 1


def _why(exc: BaseException, at: int, st: Scan) -> str:
    if isinstance(exc, EndOfFile) and st.good_bytes >= st.size:
        return "ends after a complete record: the writer was stopped before finishing"
    what = f"{type(exc).__name__}: {exc}" if str(exc) else "cut off"
    return f"incomplete record after byte {st.good_bytes} ({what})"


@dataclass
class Recovered:
    """What `recover` kept and lost."""

    source: Path
    out: Path
    clean_source: bool
    messages: int
    channels: int
    schemas: int
    metadata: list[str]
    attachments: list[str]
    chunks: int
    lost_bytes: int
    stopped: str
    first_ns: int | None
    last_ns: int | None

    def summary(self) -> str:
        span = (
            f"{(self.last_ns - self.first_ns) / 1e9:.3f} s of log time"
            if self.first_ns is not None and self.last_ns is not None
            else "no messages"
        )
        kept = (
            f"kept {self.messages} messages ({span}) on {self.channels} channels, "
            f"{self.schemas} schemas, {self.chunks} chunks, metadata "
            f"[{', '.join(self.metadata) or 'none'}], attachments "
            f"[{', '.join(self.attachments) or 'none'}]"
        )
        if self.clean_source:
            lost = "lost nothing: the file was complete"
        else:
            lost = (
                f"lost {self.lost_bytes} unreadable trailing bytes and whatever the writer "
                f"held since its last flush ({self.stopped})"
            )
            if "mrc.recorder" not in self.metadata:
                lost += "; no mrc.recorder record (gaps must be recomputed from seq)"
        return f"{kept}\n{lost}\nwrote {self.out}"


def default_out(path: Path) -> Path:
    """`x.mcap` -> `x.recovered.mcap`."""
    return path.with_name(
        f"{path.stem}.recovered.mcap" if path.suffix else f"{path.name}.recovered.mcap"
    )


def recover(path: Path, out: Path | None = None, force: bool = False) -> Recovered:
    """Rebuild `path` into `out` (default: `default_out(path)`) from every record read up to
    its last complete chunk; the input is only read."""
    out = out or default_out(path)
    if out.resolve() == path.resolve():
        raise LogError(str(out), "the output must not be the input")
    if out.exists() and not force:
        raise LogError(str(out), "exists already (remove it, choose -o, or --force)")
    st = Scan(path)
    records = scan(path, st)
    try:
        header = next(records)
    except StopIteration:
        raise LogError(str(path), "no header record") from None
    assert isinstance(header, Header)
    tmp = out.with_name(out.name + ".part")
    schema_ids: dict[int, int] = {0: 0}
    channel_ids: dict[int, int] = {}
    meta: list[str] = []
    atts: list[str] = []
    n = 0
    first: int | None = None
    last: int | None = None
    try:
        with open(tmp, "wb") as f:
            w = Writer(f, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
            w.start(profile=header.profile, library=header.library)
            for rec in records:
                if isinstance(rec, Schema):
                    schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel):
                    channel_ids[rec.id] = w.register_channel(
                        rec.topic,
                        rec.message_encoding,
                        schema_ids.get(rec.schema_id, 0),
                        dict(rec.metadata),
                    )
                elif isinstance(rec, Message):
                    cid = channel_ids.get(rec.channel_id)
                    if cid is None:
                        continue  # its channel was in a lost part: nothing can decode it
                    w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                    n += 1
                    first = rec.log_time if first is None else min(first, rec.log_time)
                    last = rec.log_time if last is None else max(last, rec.log_time)
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, dict(rec.metadata))
                    meta.append(rec.name)
                elif isinstance(rec, Attachment):
                    w.add_attachment(
                        rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data
                    )
                    atts.append(rec.name)
            w.add_metadata(
                RECOVER_METADATA,
                {
                    "source": str(path),
                    "clean_source": json.dumps(st.clean),
                    "kept_messages": str(n),
                    "lost_bytes": str(st.lost_bytes),
                    "stopped": st.stopped,
                },
            )
            w.finish()  # type: ignore[no-untyped-call]
        tmp.replace(out)
    finally:
        if tmp.exists():
            tmp.unlink()
    return Recovered(
        source=path,
        out=out,
        clean_source=st.clean,
        messages=n,
        channels=len(channel_ids),
        schemas=len(schema_ids) - 1,
        metadata=meta,
        attachments=atts,
        chunks=st.chunks,
        lost_bytes=st.lost_bytes,
        stopped=st.stopped,
        first_ns=first,
        last_ns=last,
    )


def as_json(r: Recovered) -> dict[str, Any]:
    """A JSON-ready view of a Recovered."""
    return {
        "source": str(r.source),
        "out": str(r.out),
        "clean_source": r.clean_source,
        "messages": r.messages,
        "channels": r.channels,
        "schemas": r.schemas,
        "metadata": r.metadata,
        "attachments": r.attachments,
        "chunks": r.chunks,
        "lost_bytes": r.lost_bytes,
        "stopped": r.stopped,
    }
