"""What a log holds: header, channels with counts and rates, run metadata, gaps, and whether
the writer finished it (`mrc log info`)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema

from services.recorder.gaps import SeqTracker
from services.recorder.recover import RECOVER_METADATA, Record, Scan, scan
from services.recorder.writer import RECORDER_METADATA, RUN_METADATA


@dataclass
class ChannelInfo:
    """One channel: topic, schema name, message count, first / last log time (ns), rate (Hz)."""

    topic: str
    schema: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None

    @property
    def rate(self) -> float | None:
        if self.count < 2 or self.first_ns is None or self.last_ns is None:
            return None
        span = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span if span > 0 else None


@dataclass
class LogInfo:
    """Everything `mrc log info` reports about one file."""

    path: Path
    size: int
    profile: str
    library: str
    clean: bool
    end: str  # how the file ends, in words
    lost_bytes: int
    channels: list[ChannelInfo]
    run: dict[str, str] | None
    recorder: dict[str, str] | None
    gaps: dict[str, int]
    gaps_source: str  # "recorder" (its mrc.recorder record) or "sequence" (recomputed)
    attachments: list[tuple[str, str, int]] = field(default_factory=list)
    metadata: list[str] = field(default_factory=list)

    @property
    def messages(self) -> int:
        return sum(c.count for c in self.channels)

    @property
    def start_ns(self) -> int | None:
        firsts = [c.first_ns for c in self.channels if c.first_ns is not None]
        return min(firsts) if firsts else None

    @property
    def end_ns(self) -> int | None:
        lasts = [c.last_ns for c in self.channels if c.last_ns is not None]
        return max(lasts) if lasts else None

    @property
    def duration(self) -> float:
        s, e = self.start_ns, self.end_ns
        return (e - s) / 1e9 if s is not None and e is not None else 0.0


def log_info(path: Path) -> LogInfo:
    """Read `path` front to back (works on a file whose writer was killed).

    Raises LogError naming the file when it is not a readable MCAP file.
    """
    st = Scan(path)
    got = _Records()
    for rec in scan(path, st):
        got.add(rec)
    header = got.header
    recorder = got.metadata.get(RECORDER_METADATA)
    gaps, source = _gaps(recorder, got.seqs)
    return LogInfo(
        path=path,
        size=st.size,
        profile=header.profile if header else "",
        library=header.library if header else "",
        clean=st.clean and recorder is not None,
        end=_ending(st, recorder, got.metadata.get(RECOVER_METADATA)),
        lost_bytes=st.lost_bytes,
        channels=sorted(got.channels.values(), key=lambda c: c.topic),
        run=got.metadata.get(RUN_METADATA),
        recorder=recorder,
        gaps=gaps,
        gaps_source=source,
        attachments=got.attachments,
        metadata=got.names,
    )


class _Records:
    """What the records of a log add up to, as they are read front to back."""

    def __init__(self) -> None:
        self.header: Header | None = None
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, ChannelInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.names: list[str] = []
        self.attachments: list[tuple[str, str, int]] = []
        self.seqs = SeqTracker()

    def add(self, rec: Record) -> None:
        if isinstance(rec, Message):
            self._message(rec)
        elif isinstance(rec, Channel):
            self.channels[rec.id] = ChannelInfo(rec.topic, self.schemas.get(rec.schema_id, ""))
        elif isinstance(rec, Schema):
            self.schemas[rec.id] = rec.name
        elif isinstance(rec, Metadata):
            self.metadata[rec.name] = dict(rec.metadata)
            self.names.append(rec.name)
        elif isinstance(rec, Attachment):
            self.attachments.append((rec.name, rec.media_type, len(rec.data)))
        elif isinstance(rec, Header):
            self.header = rec

    def _message(self, rec: Message) -> None:
        c = self.channels.get(rec.channel_id)
        if c is None:
            return
        c.count += 1
        t = rec.log_time
        if c.first_ns is None or t < c.first_ns:
            c.first_ns = t
        if c.last_ns is None or t > c.last_ns:
            c.last_ns = t
        if not c.topic.startswith("/"):
            self.seqs.observe(c.topic, rec.sequence)


def _gaps(recorder: dict[str, str] | None, seqs: SeqTracker) -> tuple[dict[str, int], str]:
    """Missing messages per topic and where the figure comes from: the recorder's own record,
    else the sequence numbers seen in the file."""
    if recorder is not None and "gaps" in recorder:
        return {k: int(v) for k, v in json.loads(recorder["gaps"]).items()}, "recorder"
    return {k: v for k, v in seqs.gaps.items() if v}, "sequence"


def _ending(st: Scan, recorder: dict[str, str] | None, recovered: dict[str, str] | None) -> str:
    """How the file ends, in words."""
    if st.clean and recorder is not None and recorder.get("closed") == "clean":
        return "clean"
    if st.clean and recovered is not None:
        return (
            f"recovered by `mrc log recover` from {recovered.get('source', '?')} "
            f"({recovered.get('stopped', '')})"
        )
    if st.clean:
        return "complete MCAP file, but no mrc.recorder record (not closed by the recorder)"
    return f"not finished: {st.stopped}"


def _ns(t: int | None) -> str:
    return "-" if t is None else f"{t / 1e9:.6f}"


def format_info(info: LogInfo) -> str:
    """The human-readable report."""
    lines = [
        f"file:      {info.path} ({info.size} bytes)",
        f"library:   {info.library or '-'}   profile: {info.profile or '(none)'}",
        f"ended:     {info.end}",
        f"messages:  {info.messages} on {len(info.channels)} channels, "
        f"{info.duration:.3f} s ({_ns(info.start_ns)} to {_ns(info.end_ns)} s since the epoch)",
    ]
    if info.run:
        run = info.run
        lines.append(
            "run:       "
            + ", ".join(
                f"{k}={run.get(k, '')}"
                for k in (
                    "run_id",
                    "operator",
                    "condition",
                    "course",
                    "seed",
                    "robot",
                    "software",
                    "start_t",
                )
            )
        )
    else:
        lines.append("run:       (no mrc.run record: not a trial file)")
    lines.append("channels:")
    width = max((len(c.topic) for c in info.channels), default=5)
    for c in info.channels:
        rate = f"{c.rate:9.1f} Hz" if c.rate is not None else "        - Hz"
        lines.append(
            f"  {c.topic:<{width}}  {c.schema:<24} {c.count:>9}  {rate}  "
            f"{_ns(c.first_ns)} .. {_ns(c.last_ns)}"
        )
    where = (
        "from the recorder's mrc.recorder record"
        if info.gaps_source == "recorder"
        else "recomputed from sequence numbers (the file has no mrc.recorder record)"
    )
    total = sum(info.gaps.values())
    gap_list = ", ".join(f"{k}: {v}" for k, v in sorted(info.gaps.items())) or "none"
    lines.append(f"gaps:      {total} missing ({where}): {gap_list}")
    if info.recorder:
        for k in ("rejected", "dropped"):
            counts = json.loads(info.recorder.get(k, "{}") or "{}")
            lines.append(f"{k + ':':<10} {sum(counts.values())} {json.dumps(counts)}")
    if info.attachments:
        lines.append(
            "attachments: "
            + ", ".join(f"{n} ({mt}, {size} bytes)" for n, mt, size in info.attachments)
        )
    lines.append(f"metadata:  {', '.join(info.metadata) or 'none'}")
    return "\n".join(lines)


def info_json(info: LogInfo) -> dict[str, Any]:
    """A JSON-ready view of LogInfo."""
    return {
        "path": str(info.path),
        "size": info.size,
        "profile": info.profile,
        "library": info.library,
        "clean": info.clean,
        "end": info.end,
        "lost_bytes": info.lost_bytes,
        "messages": info.messages,
        "duration": info.duration,
        "start_ns": info.start_ns,
        "end_ns": info.end_ns,
        "channels": [{**asdict(c), "rate": c.rate} for c in info.channels],
        "run": info.run,
        "recorder": info.recorder,
        "gaps": info.gaps,
        "gaps_source": info.gaps_source,
        "attachments": [{"name": n, "media_type": mt, "size": s} for n, mt, s in info.attachments],
        "metadata": info.metadata,
    }
