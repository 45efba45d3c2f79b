"""Bare Zenoh peers for the baselines: no mrc layers (no Node, no codec), one session each.

  python -m services.bench.peers echo ENDPOINT PING PONG     put every PING sample on PONG
  python -m services.bench.peers flood ENDPOINT KEY RATE S   publish RATE msg/s for S s
  python -m services.bench.peers count ENDPOINT KEY          count KEY's messages and seq gaps

Each prints `ready` once declared, and a JSON line with its figures (flood: after S s,
then it holds its session open until SIGINT; count: every 0.25 s while it changes, and
on SIGINT/SIGTERM).
"""

from __future__ import annotations

import json
import re
import signal
import sys
import threading
import time
from typing import Any

import zenoh

from services.bus.settings import BusSettings, zenoh_config

_SEQ = re.compile(rb'\{"seq":(\d+),')


def session(endpoint: str) -> zenoh.Session:
    return zenoh.open(zenoh_config(BusSettings(connect=(endpoint,))))


def release(*objs: Any) -> None:
    """Undeclare subscribers / publishers, close sessions (zenoh's stubs leave these untyped)."""
    for obj in objs:
        handle: Any = obj
        if isinstance(obj, zenoh.Session):
            handle.close()
        else:
            handle.undeclare()


def matching(pub: zenoh.Publisher) -> bool:
    """Whether a subscriber matches: `matching_status` is an object, always truthy."""
    status: Any = pub.matching_status
    return bool(status.matching)


def stick_payload(seq: int, t: float) -> bytes:
    """A StickInput as pydantic writes it (seq and t first), made without pydantic."""
    return b'{"seq":%d,"t":%.6f,"left":0.0,"right":0.0,"deadman":true,"source":"bench"}' % (seq, t)


def _wait_signal() -> None:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    while not stop.wait(0.2):
        pass


def echo(endpoint: str, ping: str, pong: str) -> None:
    s = session(endpoint)
    pub = s.declare_publisher(pong, congestion_control=zenoh.CongestionControl.BLOCK)

    def on_sample(sample: zenoh.Sample) -> None:
        pub.put(sample.payload.to_bytes())

    sub = s.declare_subscriber(ping, on_sample)
    print("ready", flush=True)
    _wait_signal()
    release(sub, pub, s)


def flood(endpoint: str, key: str, rate: float, seconds: float) -> None:
    s = session(endpoint)
    pub = s.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    deadline = time.monotonic() + 30.0
    while not matching(pub):
        if time.monotonic() > deadline:
            print(json.dumps({"error": f"no subscriber on {key} after 30 s"}), flush=True)
            sys.exit(1)
        time.sleep(0.01)
    print("ready", flush=True)
    total = int(rate * seconds)
    sent = 0
    t0 = time.monotonic()
    while sent < total:
        now = time.monotonic() - t0
        due = min(total, int(now * rate) + 1)
        if sent >= due:
            time.sleep(0.0002)
            continue
        while sent < due:
            pub.put(stick_payload(sent, now))
            sent += 1
    took = time.monotonic() - t0
    print(json.dumps({"sent": sent, "seconds": took}), flush=True)
    # Closing the session now could drop what still waits in its queues: hold it open
    # until the bench has seen the subscriber settle.
    _wait_signal()
    release(pub, s)


def count(endpoint: str, key: str) -> None:
    s = session(endpoint)
    lock = threading.Lock()
    st = {"received": 0, "gaps": 0, "last": -1, "first_ns": 0, "last_ns": 0}

    def on_sample(sample: zenoh.Sample) -> None:
        now = time.monotonic_ns()
        m = _SEQ.match(sample.payload.to_bytes())
        seq = int(m.group(1)) if m else -1
        with lock:
            if st["received"] == 0:
                st["first_ns"] = now
            st["received"] += 1
            st["last_ns"] = now
            if seq > st["last"] + 1:
                st["gaps"] += seq - st["last"] - 1
            st["last"] = max(seq, st["last"])

    def report() -> None:
        with lock:
            span = (st["last_ns"] - st["first_ns"]) / 1e9
            line = {"received": st["received"], "gaps": st["gaps"], "span": span}
        print(json.dumps(line), flush=True)

    sub = s.declare_subscriber(key, on_sample)
    print("ready", flush=True)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    last = -1
    while not stop.wait(0.25):  # progress, so the bench sees when everything has come
        if st["received"] != last:
            last = st["received"]
            report()
    release(sub)
    report()
    release(s)


def main(argv: list[str]) -> None:
    cmd, args = argv[0], argv[1:]
    if cmd == "echo":
        echo(args[0], args[1], args[2])
    elif cmd == "flood":
        flood(args[0], args[1], float(args[2]), float(args[3]))
    elif cmd == "count":
        count(args[0], args[1])
    else:
        raise SystemExit(f"unknown peer {cmd!r} (echo, flood, count)")


if __name__ == "__main__":
    main(sys.argv[1:])
