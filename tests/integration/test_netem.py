"""Network impairment: the robot's services and the stick reader in their own network
namespaces, joined to the router's by veth, with 100 ms delay and 20 % loss on what the stick
reader sends. Driving straight at a wall, a3 and a2 never touch it; when the stick link dies
on the way, the robot comes to rest, and drives on once it is back."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from schemas.config import Config, load_config
from schemas.messages import TruthState
from services.bus import BusSettings, open_bus
from services.ports import free_port
from tests.support.faults import (
    WALL_X,
    Topology,
    Truths,
    check_alive,
    link_down,
    link_up,
    netns_unavailable,
    router_on,
    topology,
    write_dead_end,
)
from tests.support.procs import MRC, REAL_TIME_SERVICES, RT_PRIORITY, Proc, wait_until
from tests.support.trials import Collector, describe, write_straight_script

pytestmark = pytest.mark.slow

DELAY = 0.1  # s
LOSS = 0.2
STICK = 0.5  # toward 0.8 m/s: within what a3's tumble limit can stop in the IR range


def _truths(col: Collector) -> list[TruthState]:
    return [m for m in col.of("truth") if isinstance(m, TruthState)]


@contextmanager
def _robot(
    topo: Topology, port: int, robot: str, condition: str, course: Path, script: Path
) -> Iterator[dict[str, Proc]]:
    """Simulator and controller in the robot's namespace, the stick reader in its own."""
    procs: dict[str, Proc] = {}

    def run(ns: str, name: str, *args: str) -> None:
        ep = f"tcp/{topo.links[ns].outer}:{port}"
        argv = [MRC, *args, "--robot", robot, "--realtime", "-e", ep]
        env = {"MRC_RT_PRIORITY": RT_PRIORITY} if args[0] in REAL_TIME_SERVICES else None
        procs[name] = Proc(topo.exec(ns, argv), name, env)

    try:
        run("robot", "simulator", "simulator", "--course", str(course))
        run("robot", "controller", "controller", "--condition", condition)
        run("stick", "stick", "stick", "--source", f"script:{script}")
        yield procs
    finally:
        for p in procs.values():
            p.stop(5.0)
            p.kill()


def _at_the_wall(procs: dict[str, Proc], col: Collector) -> bool:
    check_alive(procs)
    tr = _truths(col)
    return len(tr) > 100 and tr[-1].x > 0.8 and all(abs(m.v) < 0.005 for m in tr[-100:])


def _no_contact(col: Collector, what: str, upright: bool = True) -> float:
    """Closest approach to a wall (m); fails if the body ever touched one (or, with
    `upright`, if the object toppled: a3 promises that, a2 does not)."""
    tr = _truths(col)
    hit = next((m for m in tr if m.contact), None)
    assert hit is None, (
        f"{what} touched a wall at t = {hit.t:.2f} s, x = {hit.x:.3f} m (top speed "
        f"{max(m.v for m in tr):.2f} m/s, peak |a| {max(m.peak_accel for m in tr):.1f} m/s²)"
    )
    assert not (upright and any(m.toppled for m in tr)), f"{what}: the object toppled"
    return min(m.clearance if m.min_clearance is None else m.min_clearance for m in tr)


def _rest_deadline(cfg: Config, v0: float) -> float:
    """Simulated time to rest: the stick timeout, the link's delay, then the released
    reference decays with C_v/M0 (no wall in sight) from v0 to 5 mm/s; plus 1.5 s for the
    servo's tracking lag (measured: 0.2 s over the closed form). In simulated time, a
    loaded machine, which runs the simulator slower than the wall clock, takes none of it."""
    decay = cfg.robot.mass0 / cfg.reference.c_v * math.log(v0 / 0.005)
    return cfg.timing.stick_timeout + DELAY + decay + 1.5


def test_impaired_stick_link_never_collides_and_a_dead_link_brings_the_robot_to_rest(
    tmp_path: Path,
) -> None:
    why = netns_unavailable()
    if why is not None:
        pytest.skip(f"network namespaces unavailable: {why}")
    cfg = load_config(None)
    course = write_dead_end(tmp_path)
    script = write_straight_script(tmp_path, STICK, 600.0)
    port = free_port()
    router = router_on(port, host="0.0.0.0")
    bus = open_bus(BusSettings(connect=(f"tcp/127.0.0.1:{port}",)))
    report = []
    try:
        with topology(subnet=77, delay=DELAY, loss=LOSS) as topo:
            report.append(f"impairment {topo.impairment}: {DELAY * 1000:.0f} ms, {LOSS:.0%} loss")
            # a3: the link dies on the way, the robot stops; back, it drives on to the wall.
            col = Collector(bus, "n3")
            col.start()
            with _robot(topo, port, "n3", "a3", course, script) as procs:

                def moving() -> bool:
                    check_alive(procs)
                    tr = _truths(col)
                    return bool(tr) and tr[-1].v > 0.4

                try:
                    wait_until(moving, 60.0, "n3 moving at 0.4 m/s", 0.02)
                except AssertionError as exc:
                    raise AssertionError(f"{exc}\n{describe(list(procs.values()))}") from None
                died_at = time.monotonic()
                link_down(topo.links["stick"])
                v0 = _truths(col)[-1].v
                deadline = _rest_deadline(cfg, v0)

                def at_rest() -> bool:
                    check_alive(procs)
                    tr = Truths.of(col).since(died_at)
                    return bool(tr) and abs(tr[-1].v) < 0.005

                wait_until(at_rest, 3 * deadline + 10.0, "n3 at rest after the link died", 0.05)
                tr = Truths.of(col)
                after = tr.since(died_at)
                rest = next(m for m in after if abs(m.v) < 0.005)
                took = rest.t - tr.sim_time(died_at)
                # Truth every 5 ticks of 1 ms: simulated time, however late the ticks come.
                simulated = (rest.seq - after[0].seq) * cfg.timing.truth_period
                assert simulated <= deadline, (simulated, deadline)
                report.append(
                    f"link died at {v0:.2f} m/s: at rest {took:.2f} s later ({simulated:.2f} s "
                    f"simulated, allowed {deadline:.2f}) at x = {rest.x:.2f} m"
                )
                link_up(topo.links["stick"])
                wait_until(lambda: _at_the_wall(procs, col), 60.0, "n3 at rest at the wall", 0.1)
                closest = _no_contact(col, "n3 (a3)")
                report.append(f"a3 stopped {closest * 100:.1f} cm from the wall at x = {WALL_X}")
            # a2: straight at the wall through the impaired link.
            col = Collector(bus, "n2")
            col.start()
            with _robot(topo, port, "n2", "a2", course, script) as procs:
                wait_until(lambda: _at_the_wall(procs, col), 90.0, "n2 at rest at the wall", 0.1)
                closest = _no_contact(col, "n2 (a2)", upright=False)
                report.append(f"a2 stopped {closest * 100:.1f} cm from the wall")
                top = max(m.v for m in _truths(col))
                assert top > STICK * cfg.reference.stick_force / cfg.reference.c_v, top
    finally:
        print("\n" + "; ".join(report))
        bus.close()
        router.stop()
        router.kill()
