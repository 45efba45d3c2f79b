"""Test support for fault injection: real-time stacks whose processes are killed, stopped and
restarted, a router that can be restarted on its port, the simulator's clock seen from the
test, and network namespaces joined by veth with an impaired stick link.

Run as a module it is the userspace link impairer (`python -m tests.support.faults impair`),
used where the kernel has no `sch_netem`.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import os
import random
import re
import select
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from schemas.messages import TruthState
from tests.support.procs import MRC, RT_PRIORITY, Proc, mrc
from tests.support.trials import HALF_WIDTH, Collector, describe

SUMMARY = re.compile(r"ticks (\d+), deadline misses (\d+)")

# A dead end: the short course's corridor closed by a wall 1.5 m ahead of the start.
WALL_X = 1.5  # m
DEAD_END = f"""\
name: dead-end
description: straight corridor {2 * HALF_WIDTH} m wide, closed {WALL_X} m ahead
time_limit: 600.0
start: {{x: 0.0, y: 0.0, phi: 0.0}}
goal: [[1.0, -{HALF_WIDTH}], [1.0, {HALF_WIDTH}]]
walls:
  - [[-0.5, {HALF_WIDTH}], [{WALL_X}, {HALF_WIDTH}]]
  - [[-0.5, -{HALF_WIDTH}], [{WALL_X}, -{HALF_WIDTH}]]
  - [[-0.5, -{HALF_WIDTH}], [-0.5, {HALF_WIDTH}]]
  - [[{WALL_X}, -{HALF_WIDTH}], [{WALL_X}, {HALF_WIDTH}]]
centreline: [[0.0, 0.0], [{WALL_X}, 0.0]]
"""


def write_dead_end(directory: Path) -> Path:
    path = directory / "dead-end.yaml"
    path.write_text(DEAD_END, encoding="utf-8")
    return path


# --- processes -------------------------------------------------------------------------------


def router_on(port: int, host: str = "127.0.0.1", timeout: float = 30.0) -> Proc:
    """`mrc router` on tcp/HOST:PORT (a fixed port, so that it can be restarted on it)."""
    proc = mrc("router", "--listen", f"tcp/{host}:{port}", name="router")
    proc.wait_line(lambda s: "ready" in s, timeout)
    return proc


def service_summary(proc: Proc) -> tuple[int, int]:
    """(ticks, deadline misses) from a stopped service's 'stopping' line on stderr."""
    for line in reversed(proc.lines("err")):
        mt = SUMMARY.search(line)
        if mt is not None and "stopping" in line:
            return int(mt.group(1)), int(mt.group(2))
    raise AssertionError(f"{proc.name}: no stop summary\n{describe([proc])}")


def check_alive(procs: dict[str, Proc]) -> bool:
    """True while every process runs; fails the test, with their stderr, once one exited."""
    if any(not p.alive() for p in procs.values()):
        raise AssertionError(f"a service exited:\n{describe(list(procs.values()))}")
    return True


def mrc_cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    """Run `mrc ARGS...` to completion."""
    return subprocess.run(
        [MRC, *args], capture_output=True, text=True, timeout=timeout, check=False
    )


# --- the simulator's clock -------------------------------------------------------------------


@dataclass
class Truths:
    """Truth samples of one robot with their arrival times, and the simulator's clock.

    The simulator stamps truth with its run time; arrival = stamp + offset + latency. The
    smallest arrival - stamp seen is the offset plus the least latency, so `sim_time(mono)`
    maps a moment of the test (monotonic s) to the simulator's clock to within that latency.
    """

    samples: list[tuple[float, TruthState]] = field(default_factory=list)

    @classmethod
    def of(cls, col: Collector) -> Truths:
        k = f"mrc/{col.robot}/truth"
        out = []
        for r in col.snapshot():
            if r.key == k and isinstance(r.msg, TruthState):
                out.append((r.at, r.msg))
        return cls(out)

    @property
    def offset(self) -> float:
        return min(at - m.t for at, m in self.samples)

    def sim_time(self, mono: float) -> float:
        return mono - self.offset

    def since(self, mono: float) -> list[TruthState]:
        """Truth stamped (on the simulator's clock) at or after monotonic time `mono`."""
        t0 = self.sim_time(mono)
        return [m for _, m in self.samples if m.t >= t0]

    def latest(self) -> TruthState | None:
        return self.samples[-1][1] if self.samples else None


def latest_truth(col: Collector) -> TruthState | None:
    tr = [m for m in col.of("truth") if isinstance(m, TruthState)]
    return tr[-1] if tr else None


# --- network namespaces ----------------------------------------------------------------------


def _ip(*args: str, ns: str | None = None, check: bool = True) -> subprocess.CompletedProcess[str]:
    cmd = ["ip", *(["-n", ns] if ns else []), *args]
    return subprocess.run(cmd, capture_output=True, text=True, check=check, timeout=10)


def netns_unavailable() -> str | None:
    """Why network namespaces cannot be used here, or None when they can."""
    name = f"mrcprobe{os.getpid()}"
    try:
        r = _ip("netns", "add", name, check=False)
    except FileNotFoundError:
        return "no `ip` command (iproute2) on this machine"
    if r.returncode != 0:
        return f"`ip netns add` not permitted: {r.stderr.strip()}"
    _ip("netns", "del", name, check=False)
    return None


def netem_unavailable() -> str | None:
    """Why `tc qdisc ... netem` cannot be used here, or None when it can."""
    dev = f"mrcq{os.getpid() % 100000}"
    if _ip("link", "add", dev, "type", "dummy", check=False).returncode != 0:
        return "cannot create a test link for tc"
    try:
        r = subprocess.run(
            ["tc", "qdisc", "add", "dev", dev, "root", "netem", "delay", "1ms"],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except FileNotFoundError:
        return "no `tc` command"
    finally:
        _ip("link", "del", dev, check=False)
    return None if r.returncode == 0 else f"tc netem refused: {r.stderr.strip()}"


@dataclass
class Link:
    """A veth pair between namespace `ns` (address `inner`) and the root (address `outer`)."""

    ns: str
    inner_dev: str
    outer_dev: str
    inner: str
    outer: str


@dataclass
class Topology:
    """Namespaces joined by veth to the root namespace, where the router listens.

    `impairment` says how the stick link is impaired: 'netem' (tc on the stick's veth) or
    'userspace' (the kernel has no netem: frames from the stick's namespace cross a third
    namespace through `impair`, which delays and drops them the way netem would).
    """

    tag: str
    links: dict[str, Link] = field(default_factory=dict)
    namespaces: list[str] = field(default_factory=list)
    root_devs: list[str] = field(default_factory=list)
    impairment: str = ""
    impairer: Proc | None = None

    def exec(self, ns_of: str, args: Sequence[str]) -> list[str]:
        """argv that runs `args` inside the namespace of link `ns_of`."""
        return ["ip", "netns", "exec", self.links[ns_of].ns, *args]

    def add_ns(self, name: str) -> str:
        ns = f"mrc{self.tag}{name}"
        _ip("netns", "add", ns)
        self.namespaces.append(ns)
        _ip("link", "set", "lo", "up", ns=ns)
        return ns

    def veth(self, a: str, b: str, ns_a: str | None, ns_b: str | None) -> None:
        _ip("link", "add", a, "type", "veth", "peer", "name", b)
        if ns_b is None:
            self.root_devs.append(b)
        for dev, ns in ((a, ns_a), (b, ns_b)):
            if ns is not None:
                _ip("link", "set", dev, "netns", ns)
            _ip("link", "set", dev, "up", ns=ns)

    def close(self) -> None:
        if self.impairer is not None:
            self.impairer.kill()
        for dev in self.root_devs:
            _ip("link", "del", dev, check=False)
        for ns in reversed(self.namespaces):
            _ip("netns", "del", ns, check=False)


@contextmanager
def topology(subnet: int, delay: float, loss: float, seed: int = 1) -> Iterator[Topology]:
    """Two namespaces, `robot` (clean link) and `stick` (delay s and loss fraction on what it
    sends), each joined to the root by veth on 10.SUBNET.{1,2}.0/24. Always torn down."""
    topo = Topology(tag=f"{os.getpid() % 10000:04d}")
    t = topo.tag
    try:
        robot = topo.add_ns("r")
        topo.veth(f"mr{t}a", f"mr{t}b", robot, None)
        topo.links["robot"] = _address(robot, f"mr{t}a", f"mr{t}b", f"10.{subnet}.1")
        stick = topo.add_ns("s")
        if netem_unavailable() is None:
            topo.veth(f"ms{t}a", f"ms{t}b", stick, None)
            subprocess.run(
                ["ip", "netns", "exec", stick, "tc", "qdisc", "add", "dev", f"ms{t}a", "root",
                 "netem", "delay", f"{delay * 1000:g}ms", "loss", f"{loss * 100:g}%"],
                check=True, capture_output=True, text=True, timeout=10,
            )  # fmt: skip
            topo.impairment = "netem"
        else:
            mid = topo.add_ns("i")
            topo.veth(f"ms{t}a", f"mi{t}a", stick, mid)
            topo.veth(f"mi{t}b", f"ms{t}b", mid, None)
            topo.impairer = Proc(
                ["ip", "netns", "exec", mid, sys.executable, "-m", "tests.support.faults",
                 "impair", f"mi{t}a", f"mi{t}b", "--delay", str(delay), "--loss", str(loss),
                 "--seed", str(seed)],
                "impairer",
                # The emulated link at the services' priority, as the kernel's network stack
                # is above every process: starved at normal priority beside them, it held
                # seconds of frames and delivered them after the link was cut.
                rt_priority=int(RT_PRIORITY),
            )  # fmt: skip
            topo.impairer.wait_line(lambda s: s.startswith("impairing"), 20.0)
            topo.impairment = "userspace"
        topo.links["stick"] = _address(stick, f"ms{t}a", f"ms{t}b", f"10.{subnet}.2")
        yield topo
    finally:
        topo.close()


def _address(ns: str, inner_dev: str, outer_dev: str, prefix: str) -> Link:
    _ip("addr", "add", f"{prefix}.2/24", "dev", inner_dev, ns=ns)
    _ip("addr", "add", f"{prefix}.1/24", "dev", outer_dev)
    return Link(ns, inner_dev, outer_dev, f"{prefix}.2", f"{prefix}.1")


def link_down(link: Link) -> None:
    """The link dies: its inner end goes down."""
    _ip("link", "set", link.inner_dev, "down", ns=link.ns)


def link_up(link: Link) -> None:
    _ip("link", "set", link.inner_dev, "up", ns=link.ns)


# --- the userspace impairer ------------------------------------------------------------------

_ETH_P_ALL = 0x0003
_PACKET_OUTGOING = 4


def impair(dev_in: str, dev_out: str, delay: float, loss: float, seed: int) -> None:
    """Bridge frames between two interfaces of this namespace: those from `dev_in` reach
    `dev_out` `delay` s later, a fraction `loss` of them never (netem's delay and loss on
    one direction); frames the other way pass at once. Runs until killed."""
    rng = random.Random(seed)
    socks = {}
    for dev in (dev_in, dev_out):
        s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(_ETH_P_ALL))
        s.bind((dev, 0))
        socks[dev] = s
    s_in, s_out = socks[dev_in], socks[dev_out]
    due: list[tuple[float, int, bytes]] = []
    n = 0
    print(f"impairing {dev_in} -> {dev_out}: delay {delay} s, loss {loss}", flush=True)
    while True:
        wait = max(0.0, due[0][0] - time.monotonic()) if due else 1.0
        ready, _, _ = select.select([s_in, s_out], [], [], wait)
        for s in ready:
            frame, addr = s.recvfrom(65536)
            if addr[2] == _PACKET_OUTGOING:
                continue  # our own sends, seen on the way out
            if s is s_out:
                _send(s_in, frame)
            elif rng.random() >= loss:
                n += 1
                heapq.heappush(due, (time.monotonic() + delay, n, frame))
        now = time.monotonic()
        while due and due[0][0] <= now:
            _send(s_out, heapq.heappop(due)[2])


def _send(s: socket.socket, frame: bytes) -> None:
    with contextlib.suppress(OSError):  # a link going down loses what is in flight
        s.send(_checksummed(frame))


def _checksummed(frame: bytes) -> bytes:
    """The frame with its IPv4 TCP/UDP checksum filled in: veth leaves it to an offload
    that a frame read from a packet socket no longer gets."""
    if len(frame) < 34 or frame[12:14] != b"\x08\x00":
        return frame
    ihl = (frame[14] & 0x0F) * 4
    proto = frame[23]
    total = int.from_bytes(frame[16:18], "big")
    l4 = 14 + ihl
    end = 14 + total
    at = {6: 16, 17: 6}.get(proto)
    if at is None or end > len(frame) or l4 + at + 2 > end:
        return frame
    seg = bytearray(frame[l4:end])
    seg[at : at + 2] = b"\x00\x00"
    pseudo = frame[26:34] + bytes([0, proto]) + len(seg).to_bytes(2, "big")
    csum = _ones_complement(pseudo + bytes(seg))
    if proto == 17 and csum == 0:
        csum = 0xFFFF
    seg[at : at + 2] = csum.to_bytes(2, "big")
    return frame[:l4] + bytes(seg) + frame[end:]


def _ones_complement(data: bytes) -> int:
    if len(data) % 2:
        data += b"\x00"
    total = sum(int.from_bytes(data[i : i + 2], "big") for i in range(0, len(data), 2))
    while total >> 16:
        total = (total & 0xFFFF) + (total >> 16)
    return ~total & 0xFFFF


# --- the flood publisher ---------------------------------------------------------------------


def flood(endpoint: str, key_expr: str, rate: float, count: int) -> None:
    """Put `count` encoder readings on `key_expr` at `rate` Hz (paced every 10 messages),
    numbered from 0, then print how long it took."""
    from services.bus import BusSettings, open_bus

    bus = open_bus(BusSettings(connect=(endpoint,)))
    try:
        pub = bus.publisher(key_expr)
        print("flooding", flush=True)
        start = time.monotonic()
        for i in range(count):
            pub.put(b'{"seq":%d,"t":%.6f,"count_l":0,"count_r":0}' % (i, i / rate))
            if i % 10 == 9:
                delay = start + (i + 1) / rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
        print(f"flooded {count} in {time.monotonic() - start:.3f} s", flush=True)
        pub.close()
    finally:
        bus.close()


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m tests.support.faults")
    sub = p.add_subparsers(dest="cmd", required=True)
    fl = sub.add_parser("flood")
    fl.add_argument("endpoint")
    fl.add_argument("key")
    fl.add_argument("--rate", type=float, default=10_000.0)
    fl.add_argument("--count", type=int, default=30_000)
    q = sub.add_parser("impair")
    q.add_argument("dev_in")
    q.add_argument("dev_out")
    q.add_argument("--delay", type=float, default=0.1)
    q.add_argument("--loss", type=float, default=0.2)
    q.add_argument("--seed", type=int, default=1)
    a = p.parse_args(argv)
    if a.cmd == "flood":
        flood(a.endpoint, a.key, a.rate, a.count)
    else:
        impair(a.dev_in, a.dev_out, a.delay, a.loss, a.seed)


if __name__ == "__main__":
    main()
