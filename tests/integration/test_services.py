"""The services in real time, as processes through a router: they drive a robot down a short
course at their rates; a lost controller stops the robot; malformed stick input moves nothing;
bad arguments fail with errors that name them."""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mrc_cli import commands  # noqa: F401  (registers the commands)
from mrc_cli.app import app
from schemas.codec import encode
from schemas.config import Config
from schemas.messages import MotorCommand, ReferenceState, SafetyEvent, StickInput, TruthState
from schemas.topics import key
from tests.support.procs import Proc, mrc, wait_until
from tests.support.trials import (
    GOAL_X,
    Collector,
    Received,
    collecting,
    describe,
    rates,
    short_spec,
    start_realtime,
    stop_all,
    wait_alive,
    write_course,
    write_straight_script,
)

pytestmark = pytest.mark.slow

STICK = 0.5  # both sticks: 4 N each, a straight run at up to 0.8 m/s


@contextmanager
def realtime_stack(
    endpoint: str, robot: str, directory: Path, safety: bool = False
) -> Iterator[tuple[dict[str, Proc], Collector]]:
    """Simulator, controller and a scripted stick in real time (the safety monitor first,
    if asked), and a collector on the robot's keys."""
    course, script = write_course(directory), write_straight_script(directory, STICK, 60.0)
    with collecting(endpoint, robot) as col:
        procs: dict[str, Proc] = {}
        try:
            if safety:
                procs["safety"] = mrc("safety", "--robot", robot, "-e", endpoint, name="safety")
            procs.update(start_realtime(endpoint, robot, course, script))
            yield procs, col
        finally:
            stop_all(procs)


def truths(col: Collector) -> list[TruthState]:
    return [m for m in col.of("truth") if isinstance(m, TruthState)]


def latest_truth(col: Collector) -> TruthState | None:
    t = truths(col)
    return t[-1] if t else None


def moving_faster_than(col: Collector, v: float) -> bool:
    tr = latest_truth(col)
    return tr is not None and tr.v > v


def check_alive(procs: dict[str, Proc]) -> bool:
    """True while every process runs; fails the test, with their stderr, once one has exited."""
    if any(not p.alive() for p in procs.values()):
        raise AssertionError(f"a service exited:\n{describe(list(procs.values()))}")
    return True


NAMES = ("encoders", "motor", "truth", "stick", "reference", "odom", "ir")
NOMINAL = {
    "encoders": 1000.0,
    "motor": 1000.0,
    "truth": 200.0,
    "stick": 100.0,
    "reference": 100.0,
    "odom": 100.0,
    "ir": 1.0 / 0.0165,
}


@dataclass
class Drive:
    """A real-time run down the short course: what arrived, and the rates in a window."""

    received: list[Received]
    rates: dict[str, float]
    truth: list[TruthState]
    bad: list[tuple[str, str]]


@pytest.fixture(scope="module")
def drive(endpoint: str, tmp_path_factory: pytest.TempPathFactory) -> Drive:
    """Drive straight (both sticks 0.5) until the truth passes the goal line."""
    robot = "drive"
    d = tmp_path_factory.mktemp("drive")
    course, script = write_course(d), write_straight_script(d, STICK, 60.0)
    keys = {n: key(n, robot) for n in NAMES}
    with collecting(endpoint, robot) as col:
        procs = start_realtime(endpoint, robot, course, script)
        try:

            def all_flowing() -> bool:
                check_alive(procs)
                return all(col.count(n) > 0 for n in NAMES)

            wait_until(all_flowing, 30.0, "every topic of the robot", poll=0.05)
            w0 = time.monotonic() + 0.3  # let the first bursts pass
            window = 1.5  # s

            def past_goal() -> bool:
                check_alive(procs)
                tr = latest_truth(col)
                return tr is not None and tr.x > GOAL_X and time.monotonic() > w0 + window

            wait_until(past_goal, 20.0, f"truth x past the goal line x = {GOAL_X} m", poll=0.05)
        finally:
            stop_all(procs)
        received = col.snapshot()
        return Drive(received, rates(received, keys, w0, w0 + window), truths(col), col.bad)


def test_realtime_services_publish_at_their_rates(cfg: Config, drive: Drive) -> None:
    """Never faster than nominal, and each derived topic at its exact fraction of the clock
    it runs on. How close a loaded machine gets to 1 kHz itself is `mrc bench loop`'s."""
    # Load only slows a loop down: more than nominal would be a publishing bug.
    too_fast = {
        n: (round(drive.rates[n], 1), NOMINAL[n])
        for n in NAMES
        if not 0.0 < drive.rates[n] <= 1.2 * NOMINAL[n]
    }
    assert not too_fast, f"rates (measured, nominal) Hz silent or too fast: {too_fast}"
    assert not drive.bad
    of = {n: [r.msg for r in drive.received if r.key.endswith(f"/{n}")] for n in NAMES}
    # In order, each topic; a subscriber on a loaded machine may miss a message now and then
    # (counted here), and what it got must fit together all the same.
    missing, jumps = {}, {}
    for n, msgs in of.items():
        seqs = [m.seq for m in msgs]
        assert all(b > a for a, b in itertools.pairwise(seqs)), f"{n}: out of order"
        missing[n] = seqs[-1] - seqs[0] + 1 - len(seqs)
        jumps[n] = [(a, b) for a, b in itertools.pairwise(seqs) if b > a + 1][:5]
    # The simulator's tick k (1 ms of simulated time) sends encoders seq k; truth every 5th
    # tick with the same stamp; IR at the first tick at or after each 16.5 ms sample time.
    dt = cfg.timing.control_period
    tick = {m.t: m.seq for m in of["encoders"]}
    alone = [m for m in of["truth"] + of["ir"] if m.t not in tick]
    assert len(alone) <= missing["encoders"] + 2, alone[:3]  # the last may be in flight
    every = round(cfg.timing.truth_period / dt)
    assert all(tick[m.t] == every * m.seq for m in of["truth"] if m.t in tick)
    late = [tick[m.t] * dt - m.seq * cfg.sensors.period for m in of["ir"] if m.t in tick]
    assert all(-1e-9 <= x < dt + 1e-9 for x in late), [x for x in late if not 0 <= x < dt][:3]
    # The controller answers readings (a command carries its reading's stamp), and sends
    # reference and odometry every 10th step, stamped as that step's command.
    # (Only within the readings this subscriber saw: it starts and stops mid-stream, so a
    # command may answer a reading sent just before its first or after its last.)
    t_lo, t_hi = min(tick), max(tick)
    inside = [m for m in of["motor"] if t_lo <= m.t <= t_hi]
    assert sum(m.t not in tick for m in inside) <= missing["encoders"]
    step = {m.t: m.seq for m in of["motor"]}
    s_lo, s_hi = min(step), max(step)
    per = round(cfg.timing.reference_period / dt)
    for n in ("reference", "odom"):
        within = [m for m in of[n] if s_lo <= m.t <= s_hi]
        assert sum(m.t not in step for m in within) <= missing["motor"], n
        assert all(step[m.t] == per * m.seq for m in of[n] if m.t in step), n
    if any(missing.values()):
        print(f"\nmissed by the test's subscriber: {missing}; seq jumps {jumps}")
    # The stick reader runs on a clock of its own: once the script's sticks reached the
    # controller, it was never so late that they went stale (a stale stick is released: the
    # reference's stick forces would drop to 0).
    forces = [(r.u_l, r.u_r) for r in of["reference"] if isinstance(r, ReferenceState)]
    held = (STICK * cfg.reference.stick_force,) * 2
    assert held in forces
    assert set(forces[forces.index(held) :]) == {held}, set(forces)


def test_realtime_robot_reaches_the_goal_line_between_the_walls(drive: Drive) -> None:
    tr = drive.truth
    assert tr[-1].x > GOAL_X
    crossing = next(i for i, t in enumerate(tr) if t.x > GOAL_X)
    before = tr[: crossing + 1]
    assert max(abs(t.y) for t in before) < 0.1
    assert not any(t.contact for t in before)


def test_realtime_servo_tracks_smoothly(cfg: Config, drive: Drive) -> None:
    tr = drive.truth
    crossing = next(i for i, t in enumerate(tr) if t.x > GOAL_X)
    accel = sorted(abs(t.accel) for t in tr[: crossing + 1])
    # Sticks at 0.5 under a3: the reference accelerates at under 1 m/s² toward 2 u / C_v.
    v_ref = 2 * STICK * cfg.reference.stick_force / cfg.reference.c_v
    assert accel[len(accel) // 2] < 1.0, f"median |a| {accel[len(accel) // 2]:.2f} m/s²"
    assert max(t.v for t in tr[: crossing + 1]) < 1.25 * v_ref


def test_lost_controller_makes_the_monitor_estop_and_the_robot_brake_to_rest(
    cfg: Config, endpoint: str, tmp_path: Path
) -> None:
    robot = "lost-controller"
    with realtime_stack(endpoint, robot, tmp_path, safety=True) as (procs, col):
        lost_controller(cfg, robot, procs, col)


def estop_active(col: Collector) -> bool:
    """Is the monitor's last estop event a start? (It may e-stop while services come up.)"""
    ev = [m for m in col.of("safety") if isinstance(m, SafetyEvent) and m.kind == "estop"]
    return bool(ev) and ev[-1].phase == "start"


def lost_controller(cfg: Config, robot: str, procs: dict[str, Proc], col: Collector) -> None:
    wait_alive(col.bus, robot, ("safety", "simulator", "controller", "stick"), 30.0)

    def ready() -> bool:
        check_alive(procs)
        return moving_faster_than(col, 0.3) and not estop_active(col)

    # Kill once it moves: the servo holds it near the reference's speed, 2 u / C_v = 0.8 m/s
    # here (test_realtime_servo_tracks_smoothly), and the brake below starts from that.
    wait_until(ready, 30.0, "the robot moving at > 0.3 m/s, no e-stop", poll=0.02)
    n_events = len(col.of("safety"))
    killed_at = time.monotonic()
    procs["controller"].kill()
    v_ref = 2 * STICK * cfg.reference.stick_force / cfg.reference.c_v
    at_kill = latest_truth(col)
    assert at_kill is not None
    assert at_kill.v < 1.25 * v_ref, f"{at_kill.v:.2f} m/s at the kill"

    def events() -> list[SafetyEvent]:
        return [m for m in col.of("safety")[n_events:] if isinstance(m, SafetyEvent)]

    def estopped() -> bool:
        ev = events()
        lost = any(
            e.kind == "service_lost" and e.phase == "start" and "controller" in e.detail for e in ev
        )
        return lost and any(e.kind == "estop" and e.phase == "start" for e in ev)

    wait_until(estopped, 5.0, "service_lost and estop start on the safety topic")
    truth_key = key("truth", robot)

    def truth_since(t0: float) -> list[TruthState]:
        return [
            r.msg
            for r in col.snapshot()
            if r.key == truth_key and r.at > t0 and isinstance(r.msg, TruthState)
        ]

    # Watchdog (50 ms) and e-stop both brake: 2 x 0.2 N m / R_w on 5.4 kg, about 2.6 m/s²,
    # so from under 1 m/s (checked at the kill) in under half a second.
    braking_from = killed_at + cfg.plant.watchdog + 0.1

    def at_rest() -> bool:
        check_alive({"simulator": procs["simulator"]})
        after = truth_since(braking_from)
        return bool(after) and abs(after[-1].v) < 0.005

    wait_until(at_rest, 6.0, "the robot at rest")
    braking = truth_since(braking_from)
    # No jolt: the brake decelerates under g cot δ, so it cannot tip the object over.
    assert max(t.peak_accel for t in braking) < cfg.object.tip_accel
    # And it stays at rest (stopped, not just passing through zero).
    rest_from = time.monotonic()
    wait_until(lambda: len(truth_since(rest_from)) > 40, 5.0, "more truth at rest")
    assert max(abs(t.v) for t in truth_since(rest_from)) < 0.005
    assert not procs["controller"].alive()


BAD_STICKS = [
    b'{"seq": 0, "t": 1.0, "left": 1.5, "right": 0.0}',
    b'{"seq": 0, "t": 1.0, "left": -1.0000001, "right": 1.0}',
    b'{"seq": 0, "t": 1.0, "left": NaN, "right": 0.2}',
    b'{"seq": 0, "t": 1.0, "left": Infinity, "right": -Infinity}',
    b'{"seq": 0, "t": 1.0, "left": 1e400, "right": 0.0}',
    b'{"seq": 0, "t": 1.0, "left": "1", "right": 0.0}',
    b'{"seq": 0, "t": NaN, "left": 0.0, "right": 0.0}',
    b'{"seq": -1, "t": 1.0, "left": 0.0, "right": 0.0}',
    b'{"seq": 0, "t": 1.0, "left": 1.0, "right": 1.0, "deadman": "yes"}',
    b'{"left": 1.0, "right": 1.0}',
    b"null",
    b"[1.0, 1.0]",
    b"not json",
    b"\xff\xfe\x00",
]


def test_malformed_stick_payloads_never_reach_the_motors(
    cfg: Config, endpoint: str, tmp_path: Path
) -> None:
    robot = "malformed"
    with realtime_stack(endpoint, robot, tmp_path) as (procs, col):
        malformed_sticks(cfg, robot, procs, col)


def malformed_sticks(cfg: Config, robot: str, procs: dict[str, Proc], col: Collector) -> None:
    wait_until(
        lambda: check_alive(procs) and moving_faster_than(col, 0.2),
        30.0,
        "the robot moving",
        poll=0.05,
    )
    stick_key = key("stick", robot)
    rounds = 20
    for _ in range(rounds):
        for payload in BAD_STICKS:
            col.bus.put(stick_key, payload)
    n_motor = col.count("motor")
    ctl = procs["controller"]
    # The controller got them (it logs the first rejections) and kept controlling.
    ctl.wait_line(lambda s: "rejected message #10 " in s, 10.0, which="err")
    wait_until(
        lambda: check_alive(procs) and col.count("motor") > n_motor + 500,
        10.0,
        "500 more motor commands after the bad stick input",
    )
    assert ctl.alive()
    # Our own bad payloads come back to the collector undecodable; nothing else may.
    assert {k for k, _ in col.bad} == {stick_key}
    assert len(col.bad) == rounds * len(BAD_STICKS)
    motors = [m for m in col.of("motor") if isinstance(m, MotorCommand)]
    limit = min(cfg.servo.torque_limit, cfg.plant.motor_torque_limit)
    for m in motors:
        for tq in (m.torque_l, m.torque_r):
            assert math.isfinite(tq), m
            assert abs(tq) <= limit + 1e-12, m
    # No bad stick value was applied: the reference's stick forces stay the script's.
    refs = [m for m in col.of("reference") if isinstance(m, ReferenceState)]
    force = STICK * cfg.reference.stick_force
    late = refs[-50:]
    assert all(abs(r.u_l) <= cfg.reference.stick_force for r in refs)
    assert all((r.u_l, r.u_r) == (force, force) for r in late), late[-1]


def test_stick_source_run_in_real_time_waits_for_a_run_start(cfg: Config, endpoint: str) -> None:
    robot = "source-run"
    stick = mrc("stick", "--source", "run", "--realtime", "--robot", robot, "-e", endpoint)
    try:
        with collecting(endpoint, robot) as col:
            wait_alive(col.bus, robot, ("stick",), 20.0)
            # Before any run: it publishes released sticks (and must not give up).
            wait_until(lambda: col.count("stick") > 0, 10.0, "a released stick input")
            assert not any(m.deadman for m in col.of("stick") if isinstance(m, StickInput))
            start = short_spec(robot=robot).start_event(0, 0.0, cfg, "test")
            col.bus.put(key("run", robot), encode(start))
            # The operator watches the robot: a truth message at the start pose, now and then.
            seq = 0

            def driving() -> bool:
                nonlocal seq
                assert stick.alive(), describe([stick])
                truth = TruthState(
                    seq=seq,
                    t=0.0,
                    x=0.0,
                    y=0.0,
                    phi=0.0,
                    v=0.0,
                    omega=0.0,
                    accel=0.0,
                    lat_accel=0.0,
                    tilt=0.0,
                    slide=0.0,
                    toppled=False,
                    contact=False,
                    clearance=0.2,
                )
                seq += 1
                col.bus.put(key("truth", robot), encode(truth))
                sticks = [m for m in col.of("stick") if isinstance(m, StickInput)]
                return any(m.deadman and m.source == "operator:10" for m in sticks)

            wait_until(driving, 20.0, "operator 10's stick input", poll=0.05)
    finally:
        stick.stop()
        stick.kill()


# --- argument errors: name what is wrong, exit 1 --------------------------------------------


def test_bad_course_and_source_fail_naming_them(endpoint: str, tmp_path: Path) -> None:
    missing = tmp_path / "nowhere.yaml"
    sim = mrc("simulator", "--course", str(missing), "-e", endpoint, name="bad simulator")
    stk = mrc("stick", "--source", "joystick", "-e", endpoint, name="bad stick")
    script = mrc(
        "stick", "--source", f"script:{tmp_path / 'none.csv'}", "-e", endpoint, name="no script"
    )
    try:
        for p, what in ((sim, str(missing)), (stk, "joystick"), (script, "none.csv")):
            assert p.popen.wait(30) == 1, describe([p])
            line = p.wait_line(lambda s: s.startswith("error:"), 5.0, which="err")
            assert what in line, line
    finally:
        for p in (sim, stk, script):
            p.kill()


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["controller", "--condition", "a9"], "a9"),
        (["experiment", "--operators", "11"], "--operators"),
        (["experiment", "--operators", "1,x"], "'x'"),
        (["experiment", "--conditions", "a1,b2"], "'b2'"),
        (["experiment", "--course", "nowhere.yaml", "--operators", "1"], "nowhere.yaml"),
    ],
)
def test_cli_refuses_bad_arguments_before_starting(args: list[str], named: str) -> None:
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 1, result.output
    assert "error:" in result.output, result.output
    assert named in result.output, result.output
