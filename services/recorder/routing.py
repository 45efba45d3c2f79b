"""Which file each message goes to: a robot's trial file between its run `start` and `end`,
else the rolling file; plus the per-message work (validation against the key's model, gaps)."""

from __future__ import annotations

import json
import logging
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from schemas import messages as m
from schemas.codec import decode_as
from schemas.config import config_from_data
from schemas.course import Course, load_course_text
from schemas.errors import DecodeError, LogError, MrcError, UnknownTopicError
from schemas.topics import parse_key
from services.recorder import foxglove as fx
from services.recorder.defaults import DEFAULT_MAX_BYTES, DEFAULT_MAX_SECONDS, MIB
from services.recorder.gaps import SeqEvent, SeqTracker
from services.recorder.writer import LogWriter

log = logging.getLogger("mrc.recorder")

DEFAULT_BODY_RADIUS = 0.11  # m, used when a start event's config cannot be read
LOG_FIRST = 10  # log each kind of trouble this many times per key, then every 1000th

U64_NS = 2**64 - 1  # MCAP times are unsigned 64-bit ns
ROLLING_PREFIX = "rec-"  # file names of messages outside any trial


@dataclass(frozen=True)
class KeyInfo:
    """What the recorder needs about a key: robot, topic name and the model its payloads
    must validate against."""

    robot: str
    name: str
    model: type[m.Message]


# The recorder's own announcements describe its files; recording them would have every file
# announce itself into another (a rolling file for each trial's close).
NOT_RECORDED = frozenset({"recording"})


def key_info(key: str) -> KeyInfo | None:
    """KeyInfo of a key to record, None for anything else (liveliness, unknown, the
    recorder's own announcements)."""
    try:
        robot, topic = parse_key(key)
    except UnknownTopicError:
        return None
    if topic.name in NOT_RECORDED:
        return None
    return KeyInfo(robot, topic.name, topic.model)


def publish_ns(t: float) -> int:
    """MCAP publish time of a message's run time `t` (s): 0 before the run, capped at the
    largest time MCAP can hold."""
    if t <= 0.0:
        return 0
    return min(round(t * 1e9), U64_NS) if t < 1.8e10 else U64_NS


def safe_stem(run_id: str) -> str:
    """A file name stem from a run id: anything but letters, digits, `.`, `_`, `-` becomes `_`."""
    stem = re.sub(r"[^A-Za-z0-9._-]", "_", run_id)
    return stem if stem and not stem.startswith(".") else f"run{stem}"


def unused_path(directory: Path, stem: str) -> Path:
    """`directory/stem.mcap`, or `stem-2.mcap`, `stem-3.mcap`... if taken (never overwrite)."""
    p = directory / f"{stem}.mcap"
    n = 2
    while p.exists():
        p = directory / f"{stem}-{n}.mcap"
        n += 1
    return p


@dataclass(frozen=True)
class RoutingOptions:
    """out: directory of the files; max_bytes / max_seconds: when a rolling file is split;
    flush_interval (s) / flush_messages: how often open files are flushed to the OS."""

    out: Path
    max_bytes: int = DEFAULT_MAX_BYTES
    max_seconds: float = DEFAULT_MAX_SECONDS
    flush_interval: float = 0.5
    flush_messages: int = 10_000
    chunk_size: int = MIB


@dataclass(frozen=True)
class FileEvent:
    """A file opened or closed: `run_id` and `robot` of its trial ("" for a rolling file)."""

    kind: str  # "opened" | "closed"
    path: Path
    detail: str
    run_id: str = ""
    robot: str = ""


FileCallback = Callable[[FileEvent], None]


@dataclass
class _Trial:
    run_id: str
    robot: str
    writer: LogWriter
    course: Course | None
    radius: float
    throttle: fx.PoseThrottle = field(default_factory=fx.PoseThrottle)
    fox_seq: int = 0


@dataclass
class _Rolling:
    writer: LogWriter
    opened: float  # monotonic s


@dataclass
class Totals:
    """Totals over every file, per topic name (for the service's counters and summary)."""

    received: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    gaps: int = 0
    restarts: int = 0
    dropped: int = 0
    ignored: int = 0
    files: int = 0


_SCENE_SCHEMA = fx.schema_bytes(fx.SCENE_UPDATE_SCHEMA)
_TF_SCHEMA = fx.schema_bytes(fx.FRAME_TRANSFORM_SCHEMA)


class Routing:
    """Writes each received message into the right file. Single-threaded: the recorder's
    writer thread calls `handle`, `note_dropped`, `tick` and `close_all`."""

    def __init__(
        self,
        opts: RoutingOptions,
        on_file: FileCallback | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.opts = opts
        self.on_file = on_file
        self.clock = clock
        self.seqs = SeqTracker()
        self.totals = Totals()
        self._keys: dict[str, KeyInfo | None] = {}
        self._trials: dict[str, _Trial] = {}
        self._rolling: _Rolling | None = None
        self._rolling_n = 0
        self._since_flush = 0
        self._last_flush = clock()
        self._trouble: dict[tuple[str, str], int] = {}
        try:
            opts.out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise LogError(str(opts.out), f"cannot create the log directory: {exc}") from exc

    # -- per message

    def _info(self, key: str) -> KeyInfo | None:
        try:
            return self._keys[key]
        except KeyError:
            info = self._keys[key] = key_info(key)
            return info

    def handle(self, log_ns: int, key: str, payload: bytes) -> None:
        """Validate, route and write one message received at `log_ns` (ns since the epoch).
        A payload that is not valid against its key's model is counted as received and
        rejected, with the field at fault, in the file it would have gone to."""
        info = self._info(key)
        if info is None:
            self.totals.ignored += 1
            return
        try:
            try:
                msg = decode_as(info.model, payload, key)
            except DecodeError as exc:
                w = self._writer_for(info.robot)
                self._count(w, key, info)
                self._reject(w, key, info, str(exc))
                return
            if isinstance(msg, m.RunEvent):
                self._run(log_ns, key, info, payload, msg)
            else:
                trial = self._trials.get(info.robot)
                self._write(trial, log_ns, key, info, payload, msg)
        except (MrcError, OSError) as exc:
            self._complain(key, "write", f"{key}: not recorded: {exc}")

    def _writer_for(self, robot: str) -> LogWriter:
        trial = self._trials.get(robot)
        return trial.writer if trial else self._rolling_writer()

    def _count(self, w: LogWriter, key: str, info: KeyInfo) -> None:
        st, tot = w.stats, self.totals
        st.received[key] = st.received.get(key, 0) + 1
        tot.received[info.name] = tot.received.get(info.name, 0) + 1

    def _write(
        self,
        trial: _Trial | None,
        log_ns: int,
        key: str,
        info: KeyInfo,
        payload: bytes,
        msg: m.Message,
    ) -> None:
        w = trial.writer if trial else self._rolling_writer()
        self._count(w, key, info)
        st, tot = w.stats, self.totals
        seq = msg.seq
        event, missing = self.seqs.observe(key, seq)
        if missing:
            st.gaps[key] = st.gaps.get(key, 0) + missing
            tot.gaps += missing
            self._complain(key, "gap", f"{key}: {missing} message(s) missing before seq {seq}")
        elif event is SeqEvent.RESTART:
            tot.restarts += 1
            log.info("%s: seq back to 0: the publisher restarted", key)
        elif event is SeqEvent.BACKWARDS:
            self._complain(key, "backwards", f"{key}: seq {seq} repeats or goes back")
        pub_ns = publish_ns(msg.t)
        w.message(w.channel(key, info.model), log_ns, payload, pub_ns, seq)
        self._since_flush += 1
        if (
            trial is not None
            and isinstance(msg, m.TruthState)
            and trial.throttle.due(log_ns, pub_ns)
        ):
            self._pose(trial, log_ns, pub_ns, msg)

    def _reject(self, w: LogWriter, key: str, info: KeyInfo, why: str) -> None:
        w.stats.rejected[key] = w.stats.rejected.get(key, 0) + 1
        self.totals.rejected[info.name] = self.totals.rejected.get(info.name, 0) + 1
        self._complain(key, "reject", f"{key}: rejected: {why}")

    def _complain(self, key: str, kind: str, text: str) -> None:
        n = self._trouble[(key, kind)] = self._trouble.get((key, kind), 0) + 1
        if n <= LOG_FIRST or n % 1000 == 0:
            log.warning("%s (#%d of its kind)", text, n)

    # -- trials

    def _run(self, log_ns: int, key: str, info: KeyInfo, payload: bytes, run: m.RunEvent) -> None:
        trial = self._trials.get(info.robot)
        if run.kind == "start":
            if trial is not None:
                self._close_trial(trial, f"superseded by run {run.run_id}")
            trial = self._open_trial(run, info.robot, log_ns)
        elif run.kind == "end" and trial is not None and trial.run_id != run.run_id:
            log.warning(
                "%s: end of run %s while run %s is open; kept open", key, run.run_id, trial.run_id
            )
        self._write(trial, log_ns, key, info, payload, run)
        if run.kind == "end" and trial is not None and trial.run_id == run.run_id:
            self._close_trial(trial, "end")

    def _open_trial(self, run: m.RunEvent, robot: str, log_ns: int) -> _Trial:
        path = unused_path(self.opts.out, safe_stem(run.run_id))
        w = LogWriter(path, chunk_size=self.opts.chunk_size)
        w.start_run(run, robot, log_ns)
        radius = _body_radius(run.config_json)
        course: Course | None = None
        if run.course_text:
            try:
                course = load_course_text(run.course_text, f"run {run.run_id} course_text", radius)
            except MrcError as exc:
                log.warning("no Foxglove scene for run %s: %s", run.run_id, exc)
        trial = _Trial(run.run_id, robot, w, course, radius)
        self._trials[robot] = trial
        if course is not None:
            cid = w.json_channel(fx.SCENE_TOPIC, fx.SCENE_SCHEMA_NAME, _SCENE_SCHEMA)
            data = json.dumps(fx.course_scene(course, log_ns)).encode()
            w.message(cid, log_ns, data, publish_ns(run.t), trial.fox_seq)
            trial.fox_seq += 1
        w.flush()  # the run record and attachment reach the disk at once
        self._opened(w, f"trial {run.run_id}, robot {robot}", run.run_id, robot)
        return trial

    def _pose(self, trial: _Trial, log_ns: int, pub_ns: int, truth: m.TruthState) -> None:
        x, y, phi = truth.x, truth.y, truth.phi
        w = trial.writer
        scene = w.json_channel(fx.SCENE_TOPIC, fx.SCENE_SCHEMA_NAME, _SCENE_SCHEMA)
        tf = w.json_channel(fx.TF_TOPIC, fx.TF_SCHEMA_NAME, _TF_SCHEMA)
        body = fx.robot_scene(x, y, phi, trial.radius, log_ns)
        w.message(scene, log_ns, json.dumps(body).encode(), pub_ns, trial.fox_seq)
        tr = fx.frame_transform(x, y, phi, log_ns)
        w.message(tf, log_ns, json.dumps(tr).encode(), pub_ns, trial.fox_seq)
        trial.fox_seq += 1

    def _close_trial(self, trial: _Trial, reason: str) -> None:
        del self._trials[trial.robot]
        self._close(trial.writer, reason, trial.run_id, trial.robot)

    # -- rolling files

    def _rolling_writer(self) -> LogWriter:
        if self._rolling is None:
            self._rolling_n += 1
            stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
            path = unused_path(self.opts.out, f"{ROLLING_PREFIX}{stamp}-{self._rolling_n}")
            w = LogWriter(path, chunk_size=self.opts.chunk_size)
            self._rolling = _Rolling(w, self.clock())
            self._opened(w, "rolling")
        return self._rolling.writer

    # -- housekeeping

    def note_dropped(self, key: str, n: int) -> None:
        """`n` messages on `key` that the recorder's queue had to drop."""
        self.totals.dropped += n
        info = self._info(key)
        if info is None:
            return
        w = self._writer_for(info.robot)
        w.stats.dropped[key] = w.stats.dropped.get(key, 0) + n
        self._complain(key, "dropped", f"{key}: the recorder dropped {n} message(s)")

    def open_writers(self) -> list[LogWriter]:
        ws = [t.writer for t in self._trials.values()]
        if self._rolling is not None:
            ws.append(self._rolling.writer)
        return ws

    def tick(self, force_flush: bool = False) -> None:
        """Flush when due (every flush_interval s or flush_messages messages); split the
        rolling file when it reached max_bytes or max_seconds."""
        now = self.clock()
        if (
            force_flush
            or self._since_flush >= self.opts.flush_messages
            or now - self._last_flush >= self.opts.flush_interval
        ):
            for w in self.open_writers():
                if w.unflushed:
                    w.flush()
            self._since_flush = 0
            self._last_flush = now
        r = self._rolling
        if r is not None and (
            r.writer.size >= self.opts.max_bytes or now - r.opened >= self.opts.max_seconds
        ):
            self._rolling = None
            self._close(r.writer, "split")

    def close_all(self, reason: str = "shutdown") -> None:
        """Close every open file cleanly."""
        for trial in list(self._trials.values()):
            self._close_trial(trial, reason)
        if self._rolling is not None:
            r, self._rolling = self._rolling, None
            self._close(r.writer, reason)

    def _opened(self, w: LogWriter, detail: str, run_id: str = "", robot: str = "") -> None:
        self.totals.files += 1
        log.debug("opened %s (%s)", w.path, detail)
        if self.on_file is not None:
            self.on_file(FileEvent("opened", w.path, detail, run_id, robot))

    def _close(self, w: LogWriter, reason: str, run_id: str = "", robot: str = "") -> None:
        st = w.stats
        w.close(reason)
        detail = (
            f"{w.messages} messages, {st.total(st.gaps)} missing, "
            f"{st.total(st.rejected)} rejected, {st.total(st.dropped)} dropped; {reason}"
        )
        if self.on_file is not None:
            self.on_file(FileEvent("closed", w.path, detail, run_id, robot))


def _body_radius(config_json: str) -> float:
    if not config_json:
        return DEFAULT_BODY_RADIUS
    try:
        return config_from_data(json.loads(config_json), "run config_json").robot.body_radius
    except (ValueError, MrcError):
        return DEFAULT_BODY_RADIUS
