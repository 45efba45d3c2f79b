"""latency: stick message -> motor command through the router and `mrc controller`, against a
bare Zenoh ping-pong of the same payload through the same router, in the same run.

What is measurable from outside: the bench process publishes `stick` and subscribes `motor`,
so both timestamps come from one clock. Before each sample the controller is reset (a `run`
start event: fresh reference model and servo, stick cleared) and fed constant encoders, so
its torque is exactly 0; full sticks give a non-zero feed-forward torque in the very first
period that applies them. A sample is publish(stick) -> arrival of the first motor command
with non-zero torque: two hops through the router (bench -> controller -> bench), the wait
for the controller's next 1 ms period (0-1 ms, 0.5 ms on average), decoding, the model and
encoding. The baseline is the same two hops with nothing between them: ping -> a bare echo
process -> pong, of the stick message's bytes, sample by sample interleaved with the stick.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from schemas.codec import encode
from schemas.config import load_config
from schemas.course import course_path
from schemas.messages import EncoderReading, StickInput
from schemas.topics import key
from services.bench.peers import release, session
from services.bench.procs import BenchError, Proc, procs, wait_for
from services.bench.stats import Spread, percentile, spread
from services.trial import TrialSpec, software_version

PING = "bench/ping"
PONG = "bench/pong"
ROBOT = "bench"
WARMUP = 20


@dataclass(frozen=True)
class LatencyResult:
    samples: int  # per repeat, after warm-up
    repeats: int
    payload_bytes: int
    stick_motor_p50_ms: Spread
    stick_motor_p99_ms: Spread
    zenoh_rtt_p50_ms: Spread
    zenoh_rtt_p99_ms: Spread
    p99_ratio: Spread  # stick->motor p99 / bare round-trip p99, per repeat
    target: str = "p99 within 2× of the bare Zenoh figure"


class _Probe:
    """The bench side: motor and pong arrivals, timestamped first thing in the callback."""

    def __init__(self, s: zenoh.Session, robot: str) -> None:
        self._lock = threading.Lock()
        self.zeros = 0  # zero-torque motor commands since the last reset
        self.armed = False
        self.motor_at = 0
        self.pong_at = 0
        self.motor_hit = threading.Event()
        self.pong_hit = threading.Event()
        self._subs = [
            s.declare_subscriber(key("motor", robot), self._on_motor),
            s.declare_subscriber(PONG, self._on_pong),
        ]

    def _on_motor(self, sample: zenoh.Sample) -> None:
        now = time.perf_counter_ns()
        msg = json.loads(sample.payload.to_bytes())
        moved = msg["torque_l"] != 0.0 or msg["torque_r"] != 0.0
        with self._lock:
            if self.armed and moved and not self.motor_hit.is_set():
                self.motor_at = now
                self.motor_hit.set()
            elif not moved:
                self.zeros += 1

    def _on_pong(self, sample: zenoh.Sample) -> None:
        self.pong_at = time.perf_counter_ns()
        self.pong_hit.set()

    def reset(self) -> None:
        with self._lock:
            self.zeros = 0
            self.armed = False
            self.motor_hit.clear()

    def zeroed(self) -> bool:
        """The controller answered its reset: three zero-torque commands since."""
        return self.zeros >= 3

    def arm(self) -> None:
        with self._lock:
            self.armed = True

    def close(self) -> None:
        release(*self._subs)


def run_latency(workdir: Path, samples: int = 300, repeats: int = 3) -> LatencyResult:
    cfg = load_config(None)
    text = course_path("corridor").read_text(encoding="utf-8")
    spec = TrialSpec("bench", ROBOT, "1", "a3", "corridor", text, 0, cfg.robot.body_radius)
    start = encode(spec.start_event(0, 0.0, cfg, software_version()))
    stick = encode(StickInput(seq=0, t=0.0, left=1.0, right=1.0, source="bench"))
    lat: list[list[float]] = []
    rtt: list[list[float]] = []
    with procs(workdir) as ps:
        ep = ps.router()
        ctl = ps.mrc("controller", "controller", "--robot", ROBOT, "-e", ep)
        echo = ps.peer("echo", "echo", ep, PING, PONG)
        echo.wait_text(lambda s: "ready" in s, 30.0, "echo ready")
        s = session(ep)
        probe = _Probe(s, ROBOT)
        pubs = _publishers(s)
        feeder = _EncoderFeed(pubs["encoders"])
        try:
            wait_for(probe.zeroed, 60.0, "motor commands from the controller", [ctl, echo])
            for _ in range(repeats):
                lat_r: list[float] = []
                rtt_r: list[float] = []
                for i in range(WARMUP + samples):
                    sample = _sample(probe, pubs, start, stick, ctl)
                    if i >= WARMUP:
                        lat_r.append(sample[0])
                        rtt_r.append(sample[1])
                lat.append(lat_r)
                rtt.append(rtt_r)
        finally:
            feeder.stop()
            probe.close()
            release(*pubs.values(), s)
    return _result(lat, rtt, samples, repeats, len(stick))


def _publishers(s: zenoh.Session) -> dict[str, zenoh.Publisher]:
    """The bench's publishers: run, encoders and stick of the robot, and the ping."""
    block = zenoh.CongestionControl.BLOCK
    return {
        n: s.declare_publisher(k, congestion_control=block)
        for n, k in (
            ("run", key("run", ROBOT)),
            ("encoders", key("encoders", ROBOT)),
            ("stick", key("stick", ROBOT)),
            ("ping", PING),
        )
    }


class _EncoderFeed:
    """A driver's readings at 1 kHz (the robot standing still): the controller steps on
    each new one, so a stick's effect shows in the motor command after the next."""

    def __init__(self, pub: zenoh.Publisher) -> None:
        self._pub = pub
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._feed, name="bench-encoders", daemon=True)
        self._thread.start()

    def _feed(self) -> None:
        n = 0
        next_at = time.perf_counter()
        while not self._stopping.is_set():
            self._pub.put(encode(EncoderReading(seq=n, t=n * 0.001, count_l=0, count_r=0)))
            n += 1
            next_at += 0.001
            delay = next_at - time.perf_counter()
            if delay > 0:
                time.sleep(delay)

    def stop(self) -> None:
        self._stopping.set()
        self._thread.join(5.0)


def _sample(
    probe: _Probe, pubs: dict[str, zenoh.Publisher], start: bytes, stick: bytes, ctl: Proc
) -> tuple[float, float]:
    """One sample, in ms: (stick -> first non-zero motor command, bare ping -> pong)."""
    probe.reset()
    pubs["run"].put(start)
    # Encoders until it answers: the controller's callbacks for different
    # keys may run out of order, and the reset clears its encoders.
    wait_for(probe.zeroed, 5.0, "the controller's reset", [ctl], poll=0.001)
    probe.arm()
    t0 = time.perf_counter_ns()
    pubs["stick"].put(stick)
    if not probe.motor_hit.wait(2.0):
        raise BenchError("no motor command answered a stick message in 2 s")
    t1 = time.perf_counter_ns()
    probe.pong_hit.clear()
    pubs["ping"].put(stick)
    if not probe.pong_hit.wait(2.0):
        raise BenchError("no pong from the echo peer in 2 s")
    return (probe.motor_at - t0) / 1e6, (probe.pong_at - t1) / 1e6


def _result(
    lat: list[list[float]], rtt: list[list[float]], samples: int, repeats: int, payload: int
) -> LatencyResult:
    p99 = [percentile(a, 99) for a in lat]
    b99 = [percentile(b, 99) for b in rtt]
    return LatencyResult(
        samples=samples,
        repeats=repeats,
        payload_bytes=payload,
        stick_motor_p50_ms=spread([percentile(a, 50) for a in lat]),
        stick_motor_p99_ms=spread(p99),
        zenoh_rtt_p50_ms=spread([percentile(b, 50) for b in rtt]),
        zenoh_rtt_p99_ms=spread(b99),
        p99_ratio=spread([a / b for a, b in zip(p99, b99, strict=True)]),
    )
