"""Load: a flood publisher at 10x the encoder rate on another robot's encoders while a robot
drives in real time. The controller (which serves only its own robot) must go on answering
its robot's readings without lagging behind them, and the recorder must lose nothing of the
driving robot, or count what it lost.

Nothing here is held to a fraction of a rate: on a busy two-core machine the simulator and
the controller fall well below 1 kHz with or without the flood. Their rates are printed;
absolute figures (periods, jitter, deadline misses) are `mrc bench loop`'s.
"""

from __future__ import annotations

import itertools
import json
import statistics
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from schemas.config import Config
from schemas.messages import EncoderReading, MotorCommand
from schemas.topics import key
from tests.support.faults import check_alive, latest_truth, service_summary
from tests.support.procs import RT_PRIORITY, Proc, mrc, start_router, wait_until
from tests.support.trials import Received, collecting, rates, start_realtime, write_course
from tests.support.trials import write_straight_script as script

pytestmark = pytest.mark.slow

ROUTER_BELOW = {"MRC_RT_PRIORITY": str(int(RT_PRIORITY) - 10)}

FLOOD_RATE = 10_000.0  # Hz: 10x the 1 kHz of a robot's encoders
FLOOD_S = 3.0
# A motor command answers a reading within this (arrival to arrival at one subscriber). A
# controller that queued its readings behind work it should not do (the flood) would fall
# further behind all through the flood: seconds by its end. A busy machine delays single
# answers by tens of ms, not their median.
LAG_MEDIAN = 0.05  # s
LAG_P90 = 0.25  # s
# The longest run of its robot's readings the controller may leave unanswered, in simulated
# time: ten times the motor driver's watchdog (a busy machine makes it skip, a few periods
# in a row; one that stopped stepping would skip all the rest).
SKIPPED = 0.5  # s


def _of(received: list[Received], k: str, t0: float, t1: float) -> list[Received]:
    return [r for r in received if r.key == k and t0 <= r.at < t1]


def test_flood_on_another_robots_key_controller_keeps_answering_and_recorder_counts_gaps(
    tmp_path: Path,
) -> None:
    robot, flood = "load", "flood"
    # The router below the robot's services: a SCHED_FIFO router forwarding a flood holds a
    # core from an equal-priority controller for seconds (FIFO does not share a core between
    # equals), and at normal priority a busy machine does the same (README).
    router, endpoint = start_router(env=ROUTER_BELOW)
    logs = tmp_path / "logs"
    procs: dict[str, Proc] = {}
    try:
        with collecting(endpoint, robot) as col:
            procs["recorder"] = mrc(
                "record", "--out", str(logs), "--flush-interval", "0.2", "-e", endpoint,
                name="recorder",
            )  # fmt: skip
            procs["recorder"].wait_line(lambda s: s.startswith("recording"), 30.0)
            course, stick = write_course(tmp_path), script(tmp_path, 0.3, 600.0)
            procs.update(start_realtime(endpoint, robot, course, stick))

            def driving() -> bool:
                check_alive(procs)
                tr = latest_truth(col)
                return tr is not None and tr.v > 0.2

            wait_until(driving, 30.0, "the robot driving", 0.02)
            quiet_from = time.monotonic()
            n = int(FLOOD_RATE * FLOOD_S)
            pub = Proc(
                [sys.executable, "-m", "tests.support.faults", "flood", endpoint,
                 key("encoders", flood), "--rate", str(FLOOD_RATE), "--count", str(n)],
                "flood",
            )  # fmt: skip
            pub.wait_line(lambda s: s.startswith("flooding"), 30.0)
            flood_from = time.monotonic()
            flood_from_ns = time.time_ns()
            assert pub.popen.wait(60.0) == 0, pub.lines("err")[-5:]
            flood_to = time.monotonic()
            flood_to_ns = time.time_ns()
            check_alive(procs)
            ctl = procs["controller"]
            for name in ("stick", "controller", "simulator"):
                p = procs.pop(name)
                assert p.stop(10.0) == 0, f"{name}: {p.lines('err')[-12:]}"
            ticks, misses = service_summary(ctl)
            rec = procs.pop("recorder")
            assert rec.stop(60.0) == 0, rec.lines("err")[-10:]
            col.flush(endpoint)
            received = col.snapshot()
    finally:
        for p in procs.values():
            p.kill()
        router.stop()
        router.kill()

    ours = {n: key(n, robot) for n in ("motor", "encoders")}
    quiet = rates(received, ours, quiet_from, flood_from)
    loaded = rates(received, ours, flood_from, flood_to)
    encoders = [r for r in received if r.key == ours["encoders"]]
    reading_at = {r.msg.t: r.at for r in encoders if isinstance(r.msg, EncoderReading)}
    in_flood = [
        r for r in _of(received, ours["motor"], flood_from, flood_to)
        if isinstance(r.msg, MotorCommand)
    ]  # fmt: skip
    by_time = [r.at - reading_at[r.msg.t] for r in in_flood if r.msg.t in reading_at]
    lags = sorted(by_time)
    motor_gap = max((b.at - a.at for a, b in itertools.pairwise(in_flood)), default=float("inf"))
    # Readings the controller let pass between two answers, as simulated time: neither this
    # subscriber's stalls nor the simulator's own count (those stop the readings too).
    tick = {r.msg.t: r.msg.seq for r in encoders}
    answered = [tick[r.msg.t] for r in in_flood if r.msg.t in tick]
    dt = Config().timing.control_period
    skipped = max((b - a for a, b in itertools.pairwise(answered)), default=10**9) * dt
    files = sorted(logs.glob("*.mcap"))
    assert len(files) == 1, files
    counts: dict[str, int] = {}
    flood_seqs: list[int] = []
    with files[0].open("rb") as f:
        reader = make_reader(f)
        meta = next(dict(m.metadata) for m in reader.iter_metadata() if m.name == "mrc.recorder")
        logged: dict[str, list[tuple[int, bytes]]] = {k: [] for k in ours.values()}
        for _, channel, message in reader.iter_messages(log_time_order=True):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic in logged:
                logged[channel.topic].append((message.log_time, message.data))
            elif channel.topic == key("encoders", flood):
                flood_seqs.append(EncoderReading.model_validate_json(message.data).seq)
    gaps = json.loads(meta["gaps"])
    dropped = json.loads(meta["dropped"])
    flood_key = key("encoders", flood)
    got = counts.get(flood_key, 0)
    span = flood_to - flood_from
    own = len(_of(received, ours["encoders"], flood_from, flood_to))
    assert lags, "no motor command answered a reading under the flood"
    median, p90 = statistics.median(lags), lags[int(0.9 * len(lags))]
    print(
        f"\nflood: {n} encoders of robot {flood} in {span:.2f} s ({n / span:.0f} Hz), "
        f"recorded {got}; encoders / motor {quiet['encoders']:.0f} / {quiet['motor']:.0f} Hz "
        f"before, {loaded['encoders']:.0f} / {loaded['motor']:.0f} Hz under the flood; "
        f"answer lag median {median * 1000:.1f} ms, p90 {p90 * 1000:.1f} ms, max "
        f"{lags[-1] * 1000:.1f} ms; longest motor silence {motor_gap * 1000:.0f} ms, longest "
        f"run of readings unanswered {skipped * 1000:.0f} ms simulated; controller ticks "
        f"{ticks}, deadline misses {misses} ({misses / max(ticks, 1):.1%}); recorder gaps "
        f"{gaps or 'none'}, dropped {dropped or 'none'}"
    )
    # The flood was one: many times the driving robot's own readings over the same time.
    assert n >= 3 * own, (n, own)
    # The controller went on stepping all through the flood, on its own robot's readings
    # only (each command carries the stamp of the reading it answers): the flood of another
    # robot's key is filtered before it reaches it.
    assert len(in_flood) >= 10 * span, (len(in_flood), span)  # at all: 1% of nominal
    # Whether it kept pace, from the recorder's file (a process of its own, which lost
    # nothing): this test's own subscriber, in the test process, starves on a loaded machine
    # and once saw seconds of silence the recorder did not.
    rec_tick = {
        EncoderReading.model_validate_json(d).t: EncoderReading.model_validate_json(d).seq
        for _, d in logged[ours["encoders"]]
    }
    rec_answered = [
        rec_tick[m.t]
        for at, d in logged[ours["motor"]]
        if flood_from_ns <= at <= flood_to_ns
        and (m := MotorCommand.model_validate_json(d)).t in rec_tick
    ]
    rec_skipped = max((b - a for a, b in itertools.pairwise(rec_answered)), default=10**9) * dt
    print(f"recorded: longest run of readings unanswered {rec_skipped * 1000:.0f} ms simulated")
    assert rec_skipped < SKIPPED, (rec_skipped, skipped)
    # (This subscriber, on the loaded machine, may itself miss a reading now and then.)
    seqs = [r.msg.seq for r in encoders]
    unseen = seqs[-1] - seqs[0] + 1 - len(seqs)
    assert sum(r.msg.t not in reading_at for r in in_flood) <= unseen, "answers to no reading"
    assert counts.get(key("motor", flood), 0) == 0
    # It steps on the newest set of readings, so when the busy machine makes it late it
    # skips, never lags: its answers stay close behind the readings, start to end.
    assert median < LAG_MEDIAN, median
    assert p90 < LAG_P90, p90
    last = by_time[-len(by_time) // 4 :]  # the last quarter of the flood
    assert statistics.median(last) < LAG_MEDIAN, statistics.median(last)
    # The recorder lost nothing of the driving robot without counting it: every hole in the
    # seq of the robot's messages in the file is one of its counted gaps or drops. (At
    # normal priority, on two cores that the real-time services and a router forwarding
    # 10 kHz keep busy, it can fall behind: it once lost 1.5 s of encoders, all counted.)
    # Of the flood, what it did not record it counted too.
    for k in ours.values():
        seqs = (
            sorted(EncoderReading.model_validate_json(d).seq for _, d in logged[k])
            if (k == ours["encoders"])
            else sorted(MotorCommand.model_validate_json(d).seq for _, d in logged[k])
        )
        holes = seqs[-1] - seqs[0] + 1 - len(seqs)
        counted = gaps.get(k, 0), dropped.get(k, 0)
        assert counted[0] <= holes <= counted[0] + counted[1], (k, holes, counted)
    own_losses = {k: v for k, v in {**gaps, **dropped}.items() if k.startswith(f"mrc/{robot}/")}
    print(f"recorder: the driving robot's losses (all counted): {own_losses or 'none'}")
    # The flood is numbered 0..n-1: between the first and the last it recorded, every
    # missing one is a counted gap or drop. Before the first and after the last nothing
    # shows a loss by seq (a recorder behind a loaded machine's flood is stopped with the
    # tail still on its way); those are printed.
    head, tail = min(flood_seqs), n - 1 - max(flood_seqs)
    print(f"flood: not recorded before the first {head}, after the last {tail}")
    assert got + gaps.get(flood_key, 0) + dropped.get(flood_key, 0) == n - head - tail
