"""Faults with real processes in real time: the controller killed and restarted, the router
killed and restarted, the recorder killed, the stick reader stalled. Each test drives a robot
straight down the short course and injects its fault mid-trial."""

from __future__ import annotations

import itertools
import json
import math
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from schemas.config import Config
from schemas.course import load_course_text
from schemas.messages import EncoderReading, MotorCommand
from services.controller.core import ControllerBatch
from services.ports import free_port
from services.simulator.core import SimulatorBatch
from tests.support.faults import Truths, check_alive, latest_truth, mrc_cli, router_on
from tests.support.procs import Proc, mrc, wait_until
from tests.support.trials import (
    SHORT_COURSE,
    Collector,
    collecting,
    start_realtime,
    stop_all,
    wait_alive,
    write_course,
    write_straight_script,
)

STICK = 0.5  # both sticks: a straight run toward 2·0.5·8 N / C_v = 0.8 m/s


def brake_decel(cfg: Config) -> float:
    """The watchdog brake's deceleration: 2 wheels · brake torque / R_w on the real mass."""
    return 2 * cfg.plant.brake_torque / cfg.robot.wheel_radius / cfg.plant_mass


@contextmanager
def stack(
    endpoint: str, robot: str, directory: Path, record: Path | None = None, safety: bool = False
) -> Iterator[tuple[dict[str, Proc], Collector]]:
    """Simulator, controller (a3) and a scripted stick in real time, optionally the recorder
    and the safety monitor, and a collector on the robot's keys."""
    course, script = write_course(directory), write_straight_script(directory, STICK, 600.0)
    with collecting(endpoint, robot) as col:
        procs: dict[str, Proc] = {}
        try:
            if record is not None:
                procs["recorder"] = mrc(
                    "record", "--out", str(record), "--flush-interval", "0.1", "-e", endpoint,
                    name="recorder",
                )  # fmt: skip
                procs["recorder"].wait_line(lambda s: s.startswith("recording"), 30.0)
            if safety:
                procs["safety"] = mrc("safety", "--robot", robot, "-e", endpoint, name="safety")
            procs.update(start_realtime(endpoint, robot, course, script))
            yield procs, col
        finally:
            stop_all(procs)


def moving(procs: dict[str, Proc], col: Collector, v: float) -> bool:
    check_alive(procs)
    tr = latest_truth(col)
    return tr is not None and tr.v > v


# --- 1. the controller killed and restarted -------------------------------------------------


def test_fresh_controller_takes_over_a_moving_robot_without_a_jolt(cfg: Config) -> None:
    """In process: a3 driving at 0.5 sticks, the controller replaced by a fresh
    ControllerBatch after 30 ms of watchdog braking. The new one starts from the measured
    speeds, so the plant's acceleration stays under g cot δ (a reference starting at rest
    would brake at the torque limit, ~15 m/s²)."""
    course = load_course_text(SHORT_COURSE, "short", cfg.robot.body_radius)
    dt = cfg.timing.control_period
    sim = SimulatorBatch(cfg, course, [[1, 2, 3]])
    ctl = ControllerBatch(cfg, ["a3"])
    sticks, ranges = np.full((1, 2), STICK), np.full((1, 4 * cfg.reference.m), np.nan)
    torque, brake = np.zeros((1, 2)), np.zeros(1, dtype=np.bool_)
    switch, gap = 1000, 30  # ticks
    accel = []
    for k in range(switch + gap + 600):
        if k > 0:
            sim.physics(torque, brake, dt)
            accel.append(float(sim.truth().accel[0]))
        counts = sim.encoders()
        if sim.ir_due():
            ranges = sim.ir()
        if switch <= k < switch + gap:
            brake[:] = True  # no controller: the driver's watchdog brake
            continue
        if k == switch + gap:
            brake[:] = False
            ctl = ControllerBatch(cfg, ["a3"])
            # The node may step before the robot's first encoders: not a reading.
            ctl.step(sticks, ranges, np.zeros((1, 2), np.int64), dt, valid=np.array([False]))
        torque = ctl.step(sticks, ranges, counts, dt).torque
    a = np.abs(np.array(accel))
    v_before = 0.8 * 2 * STICK * cfg.reference.stick_force / cfg.reference.c_v
    assert sim.truth().v[0] > v_before * 0.8  # it drove on
    after = a[switch + gap : switch + gap + 500]
    assert after.max() < cfg.object.tip_accel, f"peak |a| {after.max():.2f} m/s² after restart"
    assert not bool(sim.truth().toppled[0])


def watchdog_ticks(cfg: Config, col: Collector) -> tuple[float, float, float, float]:
    """Stamps (s, the simulator's clock) of four of its ticks after the killed controller's
    last command: the one before that command reached it, the one it arrived by, the last
    one before the driver's watchdog braked, and the one it braked at.

    An encoder reading carries the torque applied over its tick: the last command's torques
    from the tick it arrived by, the brake's from the tick the watchdog fired."""
    snap = col.snapshot()
    motor = [r.msg for r in snap if isinstance(r.msg, MotorCommand)]
    readings = [r.msg for r in snap if isinstance(r.msg, EncoderReading)]
    last = motor[-1]  # the killed controller's; it answers the reading stamped `last.t`
    lim = cfg.plant.motor_torque_limit
    want = (min(max(last.torque_l, -lim), lim), min(max(last.torque_r, -lim), lim))
    after = [m for m in readings if m.t >= last.t]
    got = next((i for i, m in enumerate(after) if i > 0 and (m.torque_l, m.torque_r) == want), 0)
    assert got, f"the simulator never applied the last command {last}"
    brake = -cfg.plant.brake_torque
    fired = next(
        (i for i, m in enumerate(after) if i > got and m.torque_l == m.torque_r == brake), 0
    )
    assert fired, f"no watchdog brake in the readings after {after[got]}"
    return after[got - 1].t, after[got].t, after[fired - 1].t, after[fired].t


@pytest.mark.slow
def test_controller_killed_then_restarted_brakes_at_once_and_resumes_smoothly(
    cfg: Config, endpoint: str, tmp_path: Path
) -> None:
    robot = "fault-ctl"
    with stack(endpoint, robot, tmp_path) as (procs, col):
        wait_until(lambda: moving(procs, col, 0.4), 30.0, "the robot moving at 0.4 m/s", 0.02)
        n_motor = col.count("motor")
        killed_at = time.monotonic()
        procs["controller"].kill()

        def at_rest() -> bool:
            check_alive({"simulator": procs["simulator"]})
            tr = Truths.of(col).since(killed_at)
            return bool(tr) and abs(tr[-1].v) < 0.005

        wait_until(at_rest, 5.0, "the robot braked to rest", 0.02)
        tr = Truths.of(col)
        kill_t = tr.sim_time(killed_at)
        braking = tr.since(killed_at)
        decel = brake_decel(cfg)
        # The watchdog brake: from its onset to rest every sample decelerates at the brake's
        # closed form (2·0.2 N m / R_w / m, plus a little friction), and nothing else does.
        moving_part = [m for m in braking if m.v > 0.01]
        band = [-1.1 * decel - 0.2 <= m.accel <= -0.9 * decel for m in moving_part]
        start = len(band)
        while start > 0 and band[start - 1]:
            start -= 1
        assert start < len(band), f"no watchdog braking seen: {moving_part[:5]}"
        onset = moving_part[start]
        onset_s = onset.t - kill_t
        full = moving_part[start:]
        # The driver's watchdog, on the simulator's own ticks (however far apart a loaded
        # machine puts them): it brakes at the first tick more than `watchdog` after the last
        # command arrived, not before.
        before, arrived, unbraked, braked = watchdog_ticks(cfg, col)
        skew = 0.001  # s: a tick's stamp is read after its physics step
        assert braked - before > cfg.plant.watchdog - skew, (before, braked)
        assert unbraked - arrived <= cfg.plant.watchdog + skew, (arrived, unbraked)
        waited = braked - arrived
        assert onset.v > 0.2, "the robot had slowed down before the watchdog braked"
        assert len(full) * cfg.timing.truth_period > 0.8 * onset.v / decel

        restarted_at = time.monotonic()
        procs["controller"] = mrc("controller", "--realtime", "--robot", robot, "-e", endpoint)

        def new_motor() -> list[tuple[float, MotorCommand]]:
            k = f"mrc/{robot}/motor"
            rec = [r for r in col.snapshot() if r.key == k and r.at > restarted_at]
            return [(r.at, r.msg) for r in rec if isinstance(r.msg, MotorCommand)]

        wait_until(lambda: check_alive(procs) and len(new_motor()) > 0, 30.0, "new motor commands")
        first_at = new_motor()[0][0]
        wait_until(lambda: moving(procs, col, 0.3), 10.0, "the robot moving again", 0.02)
        tr = Truths.of(col)
        # The 0.3 s of the simulator's clock from the first truth that came after the first
        # new command: under load its clock falls behind the wall clock, so a mapping from
        # the whole run's least latency would put the window ahead of what it has sent.
        t_first = next(m.t for at, m in tr.samples if at >= first_at)
        resumed = [m for _, m in tr.samples if t_first <= m.t <= t_first + 0.3]
        peak = max(abs(m.accel) for m in resumed)
        print(
            f"\nbrake onset {onset_s * 1000:.1f} ms after SIGKILL, the watchdog's brake "
            f"{waited * 1000:.1f} ms after the last command reached the simulator; braking at "
            f"{-np.mean([m.accel for m in full]):.2f} m/s² (closed form {decel:.2f}); "
            f"restart to first motor {first_at - restarted_at:.2f} s; peak |a| in the 0.3 s "
            f"after restart {peak:.2f} m/s² (g cot δ {cfg.object.tip_accel:.2f}); "
            f"motor commands before the kill {n_motor}"
        )
        series = [(round(m.t - t_first, 3), round(m.accel, 2)) for m in resumed]
        assert peak < 1.1 * cfg.object.tip_accel, f"(t after first command, a): {series}"
        # a3: the object never toppled, through the kill, the brake and the restart.
        everything = [m for _, m in tr.samples]
        assert not any(m.toppled for m in everything), (
            f"toppled at t = {next(m.t for m in everything if m.toppled):.3f} s "
            f"(kill at {kill_t:.3f} s)"
        )


# --- 2. the router killed and restarted -----------------------------------------------------


def _file_seq_gaps(path: Path) -> tuple[dict[str, int], dict[str, float]]:
    """Missing messages per topic recomputed from the file's own sequence numbers, and the
    last log time (s) per topic."""
    seqs: dict[str, list[int]] = {}
    last: dict[str, float] = {}
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            seqs.setdefault(channel.topic, []).append(message.sequence)
            last[channel.topic] = max(last.get(channel.topic, 0.0), message.log_time / 1e9)
    gaps = {}
    for topic, s in seqs.items():
        missing = sum(b - a - 1 for a, b in itertools.pairwise(s) if b > a + 1)
        if missing:
            gaps[topic] = missing
    return gaps, last


def _recorder_metadata(path: Path) -> dict[str, str]:
    with path.open("rb") as f:
        for rec in make_reader(f).iter_metadata():
            if rec.name == "mrc.recorder":
                return dict(rec.metadata)
    raise AssertionError(f"{path}: no mrc.recorder metadata")


@pytest.mark.slow
def test_router_killed_and_restarted_every_service_reconnects_and_gaps_are_counted(
    tmp_path: Path,
) -> None:
    robot = "fault-router"
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = router_on(port)
    logs = tmp_path / "logs"
    try:
        with stack(endpoint, robot, tmp_path, record=logs, safety=True) as (procs, col):
            services = ("simulator", "controller", "stick", "safety")
            wait_alive(col.bus, robot, services, 30.0)
            wait_until(lambda: moving(procs, col, 0.3), 30.0, "the robot moving", 0.02)
            router.kill()
            down_at = time.monotonic()
            # Half a second without a router (the outage itself, not a wait for something to
            # happen): nobody exits meanwhile.
            wait_until(
                lambda: check_alive(procs) and time.monotonic() > down_at + 0.5,
                2.0,
                "half a second of outage",
            )
            router = router_on(port)
            up_at = time.monotonic()

            def flowing_again() -> bool:
                check_alive(procs)
                k = {f"mrc/{robot}/{n}" for n in ("truth", "motor", "stick", "encoders")}
                seen = {r.key for r in col.snapshot() if r.at > up_at}
                return k <= seen

            wait_until(flowing_again, 20.0, "every topic flowing through the new router", 0.05)
            back_at = time.monotonic()
            wait_alive(col.bus, robot, services, 10.0)  # tokens redeclared by themselves
            wait_until(lambda: moving(procs, col, 0.3), 10.0, "the robot driving again", 0.02)
            check_alive(procs)
            for name in ("stick", "controller", "simulator", "safety"):
                procs.pop(name).stop(10.0)
            rec = procs.pop("recorder")
            assert rec.stop(30.0) == 0, rec.lines("err")[-10:]
    finally:
        router.stop()
        router.kill()
    files = sorted(logs.glob("*.mcap"))
    assert len(files) == 1, files
    meta = _recorder_metadata(files[0])
    gaps = {k: v for k, v in json.loads(meta["gaps"]).items() if k.startswith(f"mrc/{robot}/")}
    recomputed, last = _file_seq_gaps(files[0])
    recomputed = {k: v for k, v in recomputed.items() if k.startswith(f"mrc/{robot}/")}
    info = mrc_cli("log", "info", str(files[0]))
    assert info.returncode == 0, info.stderr
    gap_line = next(line for line in info.stdout.splitlines() if line.startswith("gaps:"))
    print(
        f"\nrouter down {up_at - down_at:.2f} s; traffic back {back_at - up_at:.2f} s after "
        f"the new router; recorder gaps {gaps}\n{gap_line}"
    )
    # The outage lost messages on every topic published on a clock of its own, and the
    # recorder counted exactly the jumps its own file shows. (Motor commands answer encoder
    # readings: while the readings cannot reach the controller it sends none, so its topic
    # may have no gap at all.)
    for name in ("truth", "encoders", "stick"):
        assert gaps.get(f"mrc/{robot}/{name}", 0) > 0, gaps
    assert gaps == recomputed
    assert f"{sum(json.loads(meta['gaps']).values())} missing" in gap_line
    # It went on recording after the restart.
    assert last[f"mrc/{robot}/truth"] > time.time() - (time.monotonic() - back_at) - 1.0


# --- 3. the recorder killed -----------------------------------------------------------------


def _complete_chunk_messages(path: Path) -> int:
    """Messages in the complete chunks (and outside chunks) of a file cut short, read
    front to back with mcap's stream reader."""
    n = 0
    with path.open("rb") as f:
        records = StreamReader(f, emit_chunks=True, validate_crcs=True).records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                break
            except (McapError, EOFError, ValueError, Exception):  # the cut
                break
            if isinstance(rec, Chunk):
                n += sum(isinstance(r, Message) for r in breakup_chunk(rec, validate_crc=True))
            elif isinstance(rec, Message):
                n += 1
    return n


@pytest.mark.slow
def test_recorder_killed_the_trial_goes_on_and_the_file_recovers(
    endpoint: str, tmp_path: Path
) -> None:
    robot = "fault-rec"
    logs = tmp_path / "logs"
    with stack(endpoint, robot, tmp_path, record=logs) as (procs, col):
        wait_until(lambda: moving(procs, col, 0.3), 30.0, "the robot moving", 0.02)
        n0 = col.count("truth")
        wait_until(lambda: col.count("truth") > n0 + 200, 10.0, "a second of truth")
        wall_kill = time.time()
        procs.pop("recorder").kill()
        n1 = col.count("truth")
        # The trial goes on: truth keeps coming, every other service runs.
        wait_until(
            lambda: check_alive(procs) and col.count("truth") > n1 + 200, 10.0, "truth after"
        )
        assert moving(procs, col, 0.3)
    files = sorted(logs.glob("*.mcap"))
    assert len(files) == 1, files
    src = files[0]
    out = tmp_path / "recovered.mcap"
    r = mrc_cli("log", "recover", str(src), "-o", str(out), "--json")
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    assert not got["clean_source"]
    # Every message of every complete chunk is kept.
    assert got["messages"] == _complete_chunk_messages(src) > 0
    info = mrc_cli("log", "info", str(out), "--json")
    assert info.returncode == 0, info.stderr
    _, last = _file_seq_gaps(out)
    kept_to = last[f"mrc/{robot}/truth"]
    # Flushed every 0.1 s: what is lost is the last moments before the kill.
    lost_s = wall_kill - kept_to
    print(
        f"\nrecovered {got['messages']} messages in {got['chunks']} chunks, "
        f"{got['lost_bytes']} bytes lost; truth kept to {lost_s * 1000:.0f} ms before the kill"
    )
    assert lost_s < 1.0


# --- 4. the stick reader stalls -------------------------------------------------------------


@pytest.mark.slow
def test_stalled_stick_reader_releases_the_sticks_and_the_robot_comes_to_rest(
    cfg: Config, endpoint: str, tmp_path: Path
) -> None:
    robot = "fault-stick"
    with stack(endpoint, robot, tmp_path) as (procs, col):
        wait_until(lambda: moving(procs, col, 0.5), 30.0, "the robot moving at 0.5 m/s", 0.02)
        stick = procs["stick"]
        stopped_at = time.monotonic()
        stick.signal(signal.SIGSTOP)
        try:
            v0 = latest_truth(col)
            assert v0 is not None
            # Released after the 0.25 s timeout, the reference decays with C_v/M0 (no
            # walls in sight): from v0 to 5 mm/s in M0/C_v·ln(v0/0.005) s.
            decay = cfg.robot.mass0 / cfg.reference.c_v * math.log(v0.v / 0.005)
            deadline = cfg.timing.stick_timeout + decay + 1.0

            def at_rest() -> bool:
                check_alive(procs)
                tr = Truths.of(col).since(stopped_at)
                return bool(tr) and abs(tr[-1].v) < 0.005

            # A loaded machine runs the simulator slower than the wall clock: its deadline is
            # in simulated time, so the wait for it is longer.
            wait_until(at_rest, 3 * deadline + 5.0, "the robot at rest")
            tr = Truths.of(col)
            after = tr.since(stopped_at)
            rest = next(m for m in after if abs(m.v) < 0.005)
            took = rest.t - tr.sim_time(stopped_at)
            simulated = (rest.seq - after[0].seq) * cfg.timing.truth_period
            print(
                f"\nstick stalled at {v0.v:.2f} m/s: at rest {took:.2f} s later "
                f"({simulated:.2f} s simulated; timeout {cfg.timing.stick_timeout} s + decay "
                f"{decay:.2f} s)"
            )
            # Held for the timeout, then let go: the reference's own decay, not a jolt. The
            # timeout runs on the wall clock (load makes it only longer), the decay in
            # simulated time (truth every 5 ticks of 1 ms, however late the ticks come).
            assert cfg.timing.stick_timeout + 0.8 * decay <= took
            assert simulated <= deadline
            assert not any(m.toppled for m in after)
        finally:
            stick.signal(signal.SIGCONT)
        # Resumed, it reconnects by itself and drives again.
        wait_until(lambda: moving(procs, col, 0.2), 15.0, "the robot moving after SIGCONT", 0.02)
