"""report: messages/s of `mrc report`'s loader (services.analysis.table.load_study: read,
decode, metrics, Table 2) over a study's logs, against iterating the same messages (the
topics the report reads) of the same files with the mcap library alone, in the same run."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from mcap.reader import SeekingReader

from schemas.errors import LogError, UnknownTopicError
from schemas.topics import parse_key
from services.analysis.table import collect_logs, load_study
from services.analysis.trial import WANTED
from services.bench.stats import Spread, spread


@dataclass(frozen=True)
class ReportResult:
    logs: str
    files: int
    messages: int  # messages on the topics the report reads
    all_messages: int  # every message in the files
    repeats: int
    report_msgs_per_s: Spread
    raw_msgs_per_s: Spread  # mcap iteration of the same topics, no decoding
    raw_all_msgs_per_s: Spread  # mcap iteration of every message
    fraction: Spread  # report / raw, per repeat
    target: str = "at least 70% of raw iteration"


def _wanted(topic: str) -> bool:
    try:
        return parse_key(topic)[1].name in WANTED
    except UnknownTopicError:
        return False


def iterate(files: Sequence[Path], only_wanted: bool) -> int:
    """Messages read from `files` with the mcap library alone (the report's topics, or all)."""
    n = 0
    for path in files:
        with path.open("rb") as f:
            reader = SeekingReader(f)
            topics = None
            if only_wanted:
                summary = reader.get_summary()
                if summary is None:
                    raise LogError(str(path), "no summary section")
                topics = [c.topic for c in summary.channels.values() if _wanted(c.topic)]
            for _ in reader.iter_messages(topics=topics, log_time_order=False):
                n += 1
    return n


def run_report(logs: Path, repeats: int = 3) -> ReportResult:
    # The trial logs only (the study's rolling file is no trial): those the report reads.
    files = [Path(r.file) for r in load_study(collect_logs([logs]), skip_bad=True).rows]
    wanted = iterate(files, True)
    every = iterate(files, False)
    rep, raw, raw_all = [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        load_study(files)
        t1 = time.perf_counter()
        iterate(files, True)
        t2 = time.perf_counter()
        iterate(files, False)
        t3 = time.perf_counter()
        rep.append(wanted / (t1 - t0))
        raw.append(wanted / (t2 - t1))
        raw_all.append(every / (t3 - t2))
    return ReportResult(
        logs=str(logs),
        files=len(files),
        messages=wanted,
        all_messages=every,
        repeats=repeats,
        report_msgs_per_s=spread(rep),
        raw_msgs_per_s=spread(raw),
        raw_all_msgs_per_s=spread(raw_all),
        fraction=spread([a / b for a, b in zip(rep, raw, strict=True)]),
    )
