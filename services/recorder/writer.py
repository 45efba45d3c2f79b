"""One MCAP log file in the mrc format (docs/log-format.md): lazy schemas and
channels per key, run metadata, the course attachment, the recorder's closing record."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import IO, Any

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType

from schemas import messages as m
from schemas.errors import LogError
from schemas.export import model_schema
from services.recorder.fast_mcap import FastWriter

log = logging.getLogger("mrc.recorder")

PROFILE = ""
RUN_METADATA = "mrc.run"
RECORDER_METADATA = "mrc.recorder"
COURSE_ATTACHMENT = "course.yaml"
COURSE_MEDIA_TYPE = "application/yaml"
CHUNK_SIZE = 1024 * 1024  # bytes of uncompressed records per chunk (mcap's default)
U32 = 1 << 32


def software_version() -> str:
    """The installed mrc package version."""
    try:
        return version("mrc")
    except PackageNotFoundError:
        return "0+unknown"


LIBRARY = f"mrc {software_version()}"


class ChannelConflictError(LogError):
    """A key already registered in a file with another message type."""


@dataclass
class FileStats:
    """Per-key counts of one file, written as its `mrc.recorder` record at close."""

    received: dict[str, int] = field(default_factory=dict)
    gaps: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)

    def metadata(self, closed: str = "clean", **extra: str) -> dict[str, str]:
        return {
            "received": json.dumps(self.received, sort_keys=True),
            "gaps": json.dumps({k: v for k, v in self.gaps.items() if v}, sort_keys=True),
            "rejected": json.dumps(self.rejected, sort_keys=True),
            "dropped": json.dumps(self.dropped, sort_keys=True),
            "closed": closed,
            **extra,
        }

    def total(self, which: dict[str, int]) -> int:
        return sum(which.values())


def run_metadata(run: m.RunEvent, robot: str) -> dict[str, str]:
    """The `mrc.run` record of a `start` event (all values strings)."""
    return {
        "run_id": run.run_id,
        "operator": run.operator,
        "condition": run.condition,
        "course": run.course,
        "seed": str(run.seed),
        "robot": robot,
        "software": run.software,
        "config": run.config_json,
        "start_t": repr(run.t),
        "practice": "true" if run.practice else "false",
    }


class LogWriter:
    """An MCAP file being written: start on construction, `close()` finishes it.

    The file is created exclusively (never overwrites). `flush()` ends the open chunk and
    hands everything to the OS, which bounds what a killed process loses.
    """

    def __init__(self, path: Path, library: str = LIBRARY, chunk_size: int = CHUNK_SIZE) -> None:
        self.path = path
        try:
            self._file: IO[bytes] = open(path, "xb")  # noqa: SIM115  (closed in close())
        except OSError as exc:
            raise LogError(str(path), f"cannot create: {exc.strerror or exc}") from exc
        self._mcap = FastWriter(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._mcap.start(profile=PROFILE, library=library)
        self._schemas: dict[str, int] = {}  # schema name -> id
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, schema name)
        self.stats = FileStats()
        self.messages = 0
        self.unflushed = 0
        self.closed = False

    # -- schemas and channels

    def _schema(self, name: str, data: bytes) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._mcap.register_schema(name, SchemaEncoding.JSONSchema, data)
            self._schemas[name] = sid
        return sid

    def json_channel(self, topic: str, schema_name: str, schema_data: bytes) -> int:
        """The channel of `topic` (JSON messages, `schema_name`), registered on first use.

        Raises ChannelConflictError if `topic` already carries another schema in this file.
        """
        found = self._channels.get(topic)
        if found is not None:
            cid, have = found
            if have != schema_name:
                raise ChannelConflictError(
                    str(self.path), f"topic {topic} carries {have}, refused {schema_name}"
                )
            return cid
        sid = self._schema(schema_name, schema_data)
        cid = self._mcap.register_channel(topic, MessageEncoding.JSON, sid)
        self._channels[topic] = (cid, schema_name)
        return cid

    def channel(self, key: str, model: type[m.Message]) -> int:
        """The channel of key expression `key` carrying `model` (its JSON Schema)."""
        found = self._channels.get(key)
        if found is not None and found[1] == model.__name__:
            return found[0]
        return self.json_channel(key, model.__name__, json.dumps(model_schema(model)).encode())

    # -- records

    def message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int
    ) -> None:
        """Add one message (times in ns; `sequence` is taken mod 2³²)."""
        self._mcap.add_message(channel_id, log_time, data, publish_time, sequence % U32)
        self.messages += 1
        self.unflushed += 1

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._mcap.add_metadata(name, data)

    def attachment(self, name: str, media_type: str, data: bytes, log_time: int) -> None:
        self._mcap.add_attachment(log_time, log_time, name, media_type, data)

    def start_run(self, run: m.RunEvent, robot: str, log_time: int) -> None:
        """`mrc.run` metadata and the `course.yaml` attachment from a `start` event."""
        self.metadata(RUN_METADATA, run_metadata(run, robot))
        if run.course_text:
            self.attachment(
                COURSE_ATTACHMENT, COURSE_MEDIA_TYPE, run.course_text.encode(), log_time
            )

    # -- lifecycle

    def flush(self) -> None:
        """End the open chunk and write everything to the OS (no fsync)."""
        if not self.closed:
            self._mcap.flush()  # type: ignore[no-untyped-call]
            self.unflushed = 0

    @property
    def size(self) -> int:
        """Bytes handed to the file so far (excluding the open chunk)."""
        return self._file.tell()

    def close(self, reason: str = "", extra: dict[str, Any] | None = None) -> None:
        """Write `mrc.recorder` (closed = clean) and the summary; close the file."""
        if self.closed:
            return
        more = {"close_reason": reason} if reason else {}
        if extra:
            more.update({k: str(v) for k, v in extra.items()})
        try:
            self.metadata(RECORDER_METADATA, self.stats.metadata("clean", **more))
            self._mcap.finish()  # type: ignore[no-untyped-call]
        finally:
            self.closed = True
            self._file.close()
