"""Load one trial log (MCAP, docs/log-format.md) into messages and arrays."""

from __future__ import annotations

import itertools
import json
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, cast, get_args

import numpy as np
import numpy.typing as npt
import zstandard
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.summary import Summary

from schemas import messages as m
from schemas.codec import decode_as
from schemas.config import Config, config_from_data
from schemas.course import Course, load_course_text
from schemas.errors import DecodeError, LogError, MrcError, UnknownTopicError
from schemas.topics import parse_key

MAGIC = b"\x89MCAP0\r\n"
RUN_METADATA = "mrc.run"
RECORDER_METADATA = "mrc.recorder"
COURSE_ATTACHMENT = "course.yaml"
WANTED = ("truth", "stick", "run", "reference", "safety")  # topic names read; others skipped
# What the mcap reader raises on damaged bytes (found by flipping bytes of a good log).
CORRUPT = (
    McapError, struct.error, zstandard.ZstdError, EOFError, ValueError, KeyError, IndexError,
    OverflowError,
)  # fmt: skip
RUN_FIELDS = ("run_id", "operator", "condition", "course", "seed", "robot", "config")


@dataclass(frozen=True)
class RunInfo:
    """The `mrc.run` metadata of a trial log."""

    run_id: str
    operator: str
    condition: m.Condition
    course: str
    seed: int
    robot: str
    software: str
    start_t: float | None  # s, run time of the start event as the recorder saw it
    practice: bool = False  # a practice trial: logged, left out of Table 2 and Fig. 10

    @property
    def kind(self) -> str:
        """'people' for a person's trial (operator participant:ID), else 'synthetic'."""
        return "people" if self.operator.startswith("participant:") else "synthetic"


@dataclass(frozen=True)
class Trial:
    """One trial: its run, configuration, course and the decoded messages, each in t order."""

    path: Path
    info: RunInfo
    config: Config
    course: Course
    truth: tuple[m.TruthState, ...]
    stick: tuple[m.StickInput, ...]
    reference: tuple[m.ReferenceState, ...]
    run_events: tuple[m.RunEvent, ...]
    safety: tuple[m.SafetyEvent, ...]
    undecodable: Mapping[str, int] = field(default_factory=dict)  # topic name -> count skipped
    recorder: Mapping[str, str] = field(default_factory=dict)  # `mrc.recorder`, if written

    @property
    def start_t(self) -> float:
        """Run time (s) of the run's start: the `start` event, else the metadata's start_t."""
        for ev in self.run_events:
            if ev.kind == "start":
                return ev.t
        if self.info.start_t is not None:
            return self.info.start_t
        raise LogError(str(self.path), "no run start: no `start` event and no mrc.run start_t")


def column(msgs: Sequence[m.Message], name: str) -> npt.NDArray[np.float64]:
    """Field `name` of each message as a float array (None -> nan, bool -> 0/1)."""
    return np.fromiter(
        (np.nan if (v := getattr(msg, name)) is None else float(v) for msg in msgs),
        dtype=np.float64,
        count=len(msgs),
    )


def load_trial(path: str | Path) -> Trial:
    """Read a trial log. Raises LogError naming the file for anything unusable."""
    p = Path(path)
    where = str(p)
    try:
        with p.open("rb") as f:
            _check_magic(f, where)
            return _read(p, SeekingReader(f))
    except OSError as exc:
        raise LogError(where, f"cannot read: {exc.strerror or exc}") from exc
    except LogError:
        raise
    except MrcError as exc:
        raise LogError(where, str(exc)) from exc
    except CORRUPT as exc:
        raise LogError(where, f"corrupt MCAP: {type(exc).__name__}: {exc}") from exc


def _check_magic(f: IO[bytes], where: str) -> None:
    head = f.read(len(MAGIC))
    if head != MAGIC:
        raise LogError(where, "not an MCAP file (bad magic)")
    f.seek(-len(MAGIC), 2)
    if f.read(len(MAGIC)) != MAGIC:
        raise LogError(
            where, "truncated: no footer (the recorder did not close it; try `mrc log recover`)"
        )
    f.seek(0)


def _read(path: Path, reader: SeekingReader) -> Trial:
    where = str(path)
    meta = _metadata(reader)
    if RUN_METADATA not in meta:
        raise LogError(where, f"no `{RUN_METADATA}` metadata: not a trial log")
    run = meta[RUN_METADATA]
    info = _run_info(run, where)
    config = _config(run["config"], where)
    course_text = _course_text(reader)
    if course_text is None:
        raise LogError(where, f"no `{COURSE_ATTACHMENT}` attachment")
    course = load_course_text(course_text, COURSE_ATTACHMENT, config.robot.body_radius)

    summary = reader.get_summary()
    if summary is None:
        raise LogError(where, "no summary section (try `mrc log recover`)")
    got, bad = _decode_wanted(reader, summary, _wanted_channels(summary, info.robot))
    return Trial(
        path=path,
        info=info,
        config=config,
        course=course,
        truth=cast(tuple[m.TruthState, ...], _in_t_order(got["truth"])),
        stick=cast(tuple[m.StickInput, ...], _in_t_order(got["stick"])),
        reference=cast(tuple[m.ReferenceState, ...], _in_t_order(got["reference"])),
        run_events=cast(tuple[m.RunEvent, ...], _in_t_order(got["run"])),
        safety=cast(tuple[m.SafetyEvent, ...], _in_t_order(got["safety"])),
        undecodable=bad,
        recorder=meta.get(RECORDER_METADATA, {}),
    )


def _metadata(reader: SeekingReader) -> dict[str, dict[str, str]]:
    """The log's metadata records by name (the first of each name)."""
    meta: dict[str, dict[str, str]] = {}
    for rec in reader.iter_metadata():
        meta.setdefault(rec.name, dict(rec.metadata))
    return meta


def _course_text(reader: SeekingReader) -> str | None:
    """The text of the first course attachment, or None when the log has none."""
    for att in reader.iter_attachments():
        if att.name == COURSE_ATTACHMENT:
            return att.data.decode("utf-8", errors="replace")
    return None


def _wanted_channels(summary: Summary, robot: str) -> dict[int, tuple[str, type[m.Message]]]:
    """Channel id → (topic name, model) for the robot's JSON channels of the WANTED topics."""
    channels: dict[int, tuple[str, type[m.Message]]] = {}
    for ch in summary.channels.values():
        if ch.topic.startswith("/") or ch.message_encoding != "json":
            continue
        try:
            key_robot, top = parse_key(ch.topic)
        except UnknownTopicError:
            continue
        if key_robot == robot and top.name in WANTED:
            channels[ch.id] = (top.name, top.model)
    return channels


def _decode_wanted(
    reader: SeekingReader,
    summary: Summary,
    channels: Mapping[int, tuple[str, type[m.Message]]],
) -> tuple[dict[str, list[m.Message]], dict[str, int]]:
    """The messages of `channels` by topic name, in file order, and how many did not decode."""
    got: dict[str, list[m.Message]] = {name: [] for name in WANTED}
    bad: dict[str, int] = {}
    topics = {summary.channels[cid].topic for cid in channels}
    if not topics:
        return got, bad
    for _, ch, msg in reader.iter_messages(topics=topics, log_time_order=False):
        name, model = channels[ch.id]
        try:
            got[name].append(decode_as(model, msg.data, ch.topic))
        except DecodeError:
            bad[name] = bad.get(name, 0) + 1
    return got, bad


def _in_t_order(msgs: list[m.Message]) -> tuple[m.Message, ...]:
    # Receive order is nearly always t order; sort (stably) only when it is not.
    if all(a.t <= b.t for a, b in itertools.pairwise(msgs)):
        return tuple(msgs)
    return tuple(sorted(msgs, key=lambda msg: msg.t))


def _run_info(run: Mapping[str, str], where: str) -> RunInfo:
    missing = [k for k in RUN_FIELDS if k not in run]
    if missing:
        raise LogError(where, f"{RUN_METADATA} metadata lacks {', '.join(missing)}")
    condition = run["condition"]
    if condition not in get_args(m.Condition):
        raise LogError(where, f"{RUN_METADATA} condition '{condition}' is not one of a1-a4")
    try:
        seed = int(run["seed"])
        start_t = float(run["start_t"]) if run.get("start_t") else None
    except ValueError as exc:
        raise LogError(where, f"{RUN_METADATA}: {exc}") from exc
    return RunInfo(
        run_id=run["run_id"],
        operator=run["operator"],
        condition=cast(m.Condition, condition),
        course=run["course"],
        seed=seed,
        robot=run["robot"],
        software=run.get("software", ""),
        start_t=start_t,
        practice=run.get("practice", "false") == "true",
    )


def _config(text: str, where: str) -> Config:
    try:
        data: Any = json.loads(text)
    except json.JSONDecodeError as exc:
        raise LogError(where, f"{RUN_METADATA} config is not JSON: {exc}") from exc
    return config_from_data(data, f"{RUN_METADATA} config")
