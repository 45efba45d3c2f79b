"""recorder: the highest message rate `mrc record` records for a whole window (10 s by
default) with every message in the file and no seq gap, against a bare Zenoh subscriber
(services.bench.peers count) on the same publisher and router in the same run.

The publisher (services.bench.peers flood, bare Zenoh, congestion control BLOCK) puts
StickInput payloads on `mrc/bench/stick` at a target rate; a rate passes when
- the publisher kept at least 95% of it (BLOCK: a subscriber that cannot keep up slows it),
- the subscriber got every message with no gap in `seq` (the recorder: the file's channel
  count and its own gap count, read back with services.recorder.info), and
- it finished within max(1.5 s, 10% of the window) after the publisher stopped (bare: its
  last message; recorder: the last growth of its file, which it flushes every 0.5 s).
Rates rise until one fails.

Beside the rates, the cost of one message in the recorder's own thread, in process: the
whole of `Routing.handle` (validation against the key's model, seq bookkeeping, the MCAP
record) and the validation alone, per message over a batch of stick payloads.
"""

from __future__ import annotations

import dataclasses
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from schemas.codec import decode_as, encode
from schemas.messages import StickInput
from schemas.topics import key
from services.bench.procs import BenchError, Proc, Procs, last_json, procs, wait_for
from services.bench.stats import Spread, spread
from services.recorder.info import log_info
from services.recorder.routing import Routing, RoutingOptions

ROBOT = "bench"
_PEAK = re.compile(r"writer took at most (\d+) message")
RATES = (10_000, 20_000, 50_000, 70_000, 100_000, 150_000, 200_000, 300_000)


@dataclass(frozen=True)
class Flood:
    proc: Proc  # still running: stop it once the subscriber has settled
    sent: int
    seconds: float


@dataclass(frozen=True)
class RateTrial:
    subscriber: str  # "bare" | "recorder"
    rate: float  # target msg/s
    sent: int
    achieved: float  # msg/s the publisher kept
    received: int
    gaps: int
    drain: float  # s from the publisher's end to the subscriber's last message
    ok: bool
    queue_peak: int | None = None  # recorder: most messages its writer took from the bus at once


@dataclass(frozen=True)
class RecorderResult:
    seconds: float
    repeats: int
    bare_max_rate: Spread  # msg/s, highest passing rate per repeat
    recorder_max_rate: Spread
    fraction: Spread  # recorder / bare, per repeat
    handle_us: Spread  # µs per message through Routing.handle, in process
    validate_us: Spread  # µs per message of the schema validation alone
    trials: list[RateTrial] = field(default_factory=list)
    target: str = "at least 50% of the bare subscriber and at least 50,000 msg/s"


def _flood(ps: Procs, ep: str, k: str, rate: float, seconds: float, tag: str) -> Flood:
    fl = ps.peer(f"flood-{tag}", "flood", ep, k, str(rate), str(seconds))
    fl.wait_text(lambda s: '"sent"' in s or '"error"' in s, seconds * 20 + 60, "publisher end")
    figures = last_json(fl)
    if "error" in figures:
        raise BenchError(f"publisher: {figures['error']}")
    return Flood(fl, int(figures["sent"]), float(figures["seconds"]))


def _bare(ps: Procs, ep: str, rate: float, seconds: float, tag: str) -> RateTrial:
    k = key("stick", ROBOT)
    cnt = ps.peer(f"count-{tag}", "count", ep, k)
    cnt.wait_text(lambda s: "ready" in s, 30.0, "subscriber ready")
    fl = _flood(ps, ep, k, rate, seconds, tag)
    sent, took = fl.sent, fl.seconds
    t_end = time.monotonic()
    last = {"n": -1, "at": time.monotonic()}

    def settled() -> bool:
        n = int(last_json(cnt)["received"]) if "{" in cnt.text() else 0
        if n != last["n"]:
            last["n"], last["at"] = n, time.monotonic()
        return n >= sent or time.monotonic() - last["at"] > 2.0

    wait_for(settled, seconds * 10 + 60, "the bare subscriber to settle", [cnt])
    drain = last["at"] - t_end
    fl.proc.stop()
    cnt.stop()
    fig = last_json(cnt)
    received, gaps = int(fig["received"]), int(fig["gaps"])
    return _verdict("bare", rate, sent, took, received, gaps, drain, seconds)


def _recorder(ps: Procs, ep: str, rate: float, seconds: float, tag: str) -> RateTrial:
    out = ps.workdir / f"rec-{tag}"
    rec = ps.mrc(f"record-{tag}", "record", "--out", str(out), "-e", ep)
    rec.wait_text(lambda s: "recording" in s, 30.0, "recorder ready")
    k = key("stick", ROBOT)
    fl = _flood(ps, ep, k, rate, seconds, tag)
    sent, took = fl.sent, fl.seconds
    t_end = time.monotonic()
    grown = {"size": -1, "at": t_end}

    def idle() -> bool:
        # The recorder flushes every 0.5 s or 10,000 messages: a file that has not grown
        # for 1.5 s holds everything that reached it; only then is SIGINT safe.
        size = sum(f.stat().st_size for f in out.glob("*.mcap"))
        if size != grown["size"]:
            grown["size"], grown["at"] = size, time.monotonic()
        return time.monotonic() - grown["at"] > 1.5

    wait_for(idle, seconds * 10 + 60, "the recorder to go idle", [rec], poll=0.05)
    drain = max(0.0, grown["at"] - t_end)
    fl.proc.stop()
    rec.stop(timeout=seconds * 10 + 60)
    received = gaps = 0
    for f in sorted(out.glob("*.mcap")):
        info = log_info(f)
        received += sum(c.count for c in info.channels if c.topic == k)
        gaps += sum(n for t, n in info.gaps.items() if t == k)
    m = _PEAK.search(rec.text())
    t = _verdict("recorder", rate, sent, took, received, gaps, drain, seconds)
    return dataclasses.replace(t, queue_peak=int(m.group(1)) if m else None)


def _verdict(
    who: str,
    rate: float,
    sent: int,
    took: float,
    received: int,
    gaps: int,
    drain: float,
    seconds: float,
) -> RateTrial:
    achieved = sent / took if took > 0 else 0.0
    ok = (
        achieved >= 0.95 * rate
        and received == sent
        and gaps == 0
        and drain <= max(1.5, 0.1 * seconds)
    )
    return RateTrial(who, rate, sent, achieved, received, gaps, drain, ok)


def per_message(workdir: Path, n: int = 100_000, repeats: int = 3) -> tuple[Spread, Spread]:
    """µs per message of Routing.handle and of validation alone, over `n` stick payloads."""
    k = key("stick", ROBOT)
    payloads = [
        encode(StickInput(seq=i, t=i * 0.001, left=0.25, right=-0.5, source="bench"))
        for i in range(n)
    ]
    handle, validate = [], []
    for r in range(repeats):
        routing = Routing(RoutingOptions(out=workdir / f"handle-{r + 1}"))
        t0 = time.perf_counter()
        for i, p in enumerate(payloads):
            routing.handle(i, k, p)
        t1 = time.perf_counter()
        routing.close_all()
        if routing.totals.rejected or routing.totals.received.get("stick") != n:
            raise BenchError(f"Routing.handle: {routing.totals} for {n} valid payloads")
        t2 = time.perf_counter()
        for p in payloads:
            decode_as(StickInput, p, k)
        t3 = time.perf_counter()
        handle.append((t1 - t0) / n * 1e6)
        validate.append((t3 - t2) / n * 1e6)
    return spread(handle), spread(validate)


def run_recorder(
    workdir: Path, seconds: float = 10.0, repeats: int = 1, rates: Sequence[float] = RATES
) -> RecorderResult:
    trials: list[RateTrial] = []
    best: dict[str, list[float]] = {"bare": [], "recorder": []}
    with procs(workdir) as ps:
        ep = ps.router()
        for r in range(repeats):
            for who, fn in (("bare", _bare), ("recorder", _recorder)):
                top = 0.0
                for rate in rates:
                    t = fn(ps, ep, rate, seconds, f"{who}-{r + 1}-{int(rate)}")
                    trials.append(t)
                    if not t.ok:
                        break
                    top = rate
                best[who].append(top)
    frac = [
        rec / bare if bare > 0 else float("nan")
        for rec, bare in zip(best["recorder"], best["bare"], strict=True)
    ]
    handle_us, validate_us = per_message(workdir, repeats=max(3, repeats))
    return RecorderResult(
        seconds=seconds,
        repeats=repeats,
        bare_max_rate=spread(best["bare"]),
        recorder_max_rate=spread(best["recorder"]),
        fraction=spread(frac),
        handle_us=handle_us,
        validate_us=validate_us,
        trials=trials,
    )
