"""The secure router (deploy/router-secure.json5) through a real `mrc router --config`:
credentials are checked, and each user may put only on its own topics and announce only itself.
"""

from __future__ import annotations

import functools
import os
import re
import shutil
import signal
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh

from schemas.errors import BusError
from schemas.topics import TOPICS, alive_key
from services.bus import BusSettings, ZenohBus, open_bus
from services.launch.secrets import make_secrets, read_passwords
from services.ports import free_port
from tests.support.procs import MRC, Proc, mrc, wait_until

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "deploy" / "router-secure.json5"
WAIT = 20.0  # s: deadlines of positive waits on two shared, busy cores

# What each user may write: the table, written out here independently of the config.
WRITES: dict[str, set[str]] = {
    "controller": {"motor", "reference", "odom", "done/controller"},
    "stick": {"stick", "done/stick"},
    "simulator": {"encoders", "ir", "truth", "run", "clock"},
    "driver": {"encoders", "ir"},
    "safety": {"safety"},
    "recorder": {"recording"},
    "experiment": {"run"},
    "monitor": set(),
}
NO_TOKEN = {"monitor"}  # users not allowed any liveliness token


@dataclass
class SecureRouter:
    endpoint: str
    passwords: dict[str, str]
    folder: Path

    def settings(self, user: str | None, password: str | None = None) -> BusSettings:
        if user is not None and password is None:
            password = self.passwords[user]
        return BusSettings(connect=(self.endpoint,), user=user, password=password, open_timeout=1.0)

    def open(self, user: str) -> ZenohBus:
        return open_bus(self.settings(user))


@pytest.fixture(scope="module")
def secure(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SecureRouter]:
    folder = tmp_path_factory.mktemp("secure")
    config = folder / "router-secure.json5"
    shutil.copy(SHIPPED, config)
    made = make_secrets(config, folder / "secrets")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # The config names its password file relative to the router's working directory.
    here = os.getcwd()
    os.chdir(folder)
    try:
        proc = Proc([MRC, "router", "--listen", endpoint, "--config", str(config)], "router")
    finally:
        os.chdir(here)
    try:
        proc.wait_line(lambda s: "ready" in s, 30.0)
        yield SecureRouter(endpoint, read_passwords(made.passwords), folder)
    finally:
        proc.stop()
        proc.kill()


def test_secrets_cover_every_acl_user_and_are_private(secure: SecureRouter) -> None:
    assert set(secure.passwords) == set(WRITES)
    assert len(set(secure.passwords.values())) == len(WRITES)
    assert all(re.fullmatch(r"[0-9a-f]{48}", p) for p in secure.passwords.values())
    for name in ("passwords.txt", "credentials.env"):
        assert (secure.folder / "secrets" / name).stat().st_mode & 0o077 == 0


@pytest.mark.parametrize(
    ("user", "password"),
    [
        (None, None),  # no credentials at all
        ("controller", "wrong"),
        ("controller", "stick"),  # another user's password: filled in below
        ("intruder", "anything"),  # a user the router does not know
        ("controller", ""),
    ],
    ids=["none", "wrong-password", "someone-elses-password", "unknown-user", "empty-password"],
)
def test_without_valid_credentials_no_session(
    secure: SecureRouter, user: str | None, password: str | None
) -> None:
    if password == "stick":
        password = secure.passwords["stick"]
    with pytest.raises(BusError, match=re.escape(secure.endpoint)):
        open_bus(secure.settings(user, password))


def test_valid_credentials_open_a_session(secure: SecureRouter) -> None:
    for user in WRITES:
        secure.open(user).close()


class Observer:
    """A session authenticated as the simulator: every put on mrc/** and every token."""

    def __init__(self, bus: ZenohBus) -> None:
        self._lock = threading.Lock()
        self.puts: list[tuple[str, bytes]] = []
        self.alive: set[str] = set()
        self.ever_alive: list[str] = []
        self.bus = bus
        bus.subscribe("mrc/**", self._on_put)
        bus.watch_alive("mrc/*/alive/*", self._on_alive)

    def _on_put(self, key: str, payload: bytes) -> None:
        with self._lock:
            self.puts.append((key, payload))

    def _on_alive(self, key: str, present: bool) -> None:
        with self._lock:
            if present:
                self.alive.add(key)
                self.ever_alive.append(key)
            else:
                self.alive.discard(key)

    def payloads(self) -> set[bytes]:
        with self._lock:
            return {p for _, p in self.puts}

    def tokens(self) -> set[str]:
        with self._lock:
            return set(self.alive)

    def seen_tokens(self) -> list[str]:
        with self._lock:
            return list(self.ever_alive)


@pytest.fixture
def observer(secure: SecureRouter) -> Iterator[Observer]:
    bus = secure.open("simulator")
    try:
        yield Observer(bus)
    finally:
        bus.close()


def keys_to_try() -> dict[str, str]:
    """topic label -> key on robot r1, every topic of the registry, `done` for two services;
    plus motor of another robot (the ACL's `*` covers every robot)."""
    out = {n: t.key("r1") for n, t in TOPICS.items() if n != "done"}
    for s in ("controller", "stick"):
        out[f"done/{s}"] = TOPICS["done"].key("r1", service=s)
    out["motor@r2"] = TOPICS["motor"].key("r2")
    return out


def allowed(user: str, label: str) -> bool:
    return label.split("@", maxsplit=1)[0] in WRITES[user]


def matching(pub: zenoh.Publisher) -> bool:
    """Has the router told this publisher of a subscriber? (The stubs say matching_status is a
    bool; it is an always-truthy object with `.matching`.)"""
    status: Any = pub.matching_status
    return bool(status.matching)


def put_everything(bus: ZenohBus, user: str, labels: list[str]) -> list[bytes]:
    """Put one tagged payload on each key in order, each only once the router has told this
    session of a subscriber (so nothing is held back on this side and it is the router that
    decides); the payloads sent."""
    keys = keys_to_try()
    pubs: list[tuple[zenoh.Publisher, bytes]] = []
    for label in labels:
        pub = bus.session.declare_publisher(
            keys[label], congestion_control=zenoh.CongestionControl.BLOCK
        )
        what = f"{user}: a subscriber of {label}"
        wait_until(functools.partial(matching, pub), WAIT, what)
        pubs.append((pub, f"{user}|{label}".encode()))
    for pub, payload in pubs:
        pub.put(payload)
    return [p for _, p in pubs]


@pytest.mark.parametrize("user", list(WRITES))
def test_each_user_puts_only_where_the_acl_allows(
    secure: SecureRouter, observer: Observer, user: str
) -> None:
    labels = list(keys_to_try())
    # Forbidden keys first: the router handles one session's messages in order, so once an
    # allowed one (sent after) has arrived, a forbidden one let through would be there too.
    order = sorted(labels, key=lambda lb: allowed(user, lb))
    spoof = "stick" if user == "controller" else "controller"
    own = alive_key(user, "r1")
    bus = secure.open(user)
    try:
        # Pretending to be another service (handles kept: a dropped token is undeclared).
        tokens = [bus.token(alive_key(spoof, "r1"))]
        sent = put_everything(bus, user, order)
        if user not in NO_TOKEN:
            tokens.append(bus.token(own))
        expected = {p for p, lb in zip(sent, order, strict=True) if allowed(user, lb)}
        wait_until(lambda: expected <= observer.payloads(), WAIT, f"{user}'s allowed puts")
        if user in NO_TOKEN:
            # Nothing of its own reaches anyone: close it, then wait for a put that is allowed.
            bus.close()
            barrier = put_everything(secure.open("controller"), "controller", ["odom"])
            wait_until(lambda: set(barrier) <= observer.payloads(), WAIT, "the barrier put")
        else:
            wait_until(lambda: own in observer.tokens(), WAIT, f"{user}'s own token")
            bus.close()
            # The token goes when the router has handled everything the session sent.
            wait_until(lambda: own not in observer.tokens(), WAIT, f"{user}'s token to go")
    finally:
        bus.close()
    got = {p for p in observer.payloads() if p.startswith(f"{user}|".encode())}
    assert got == expected, f"{user}: let through {sorted(got - expected)}"
    assert alive_key(spoof, "r1") not in observer.seen_tokens()


def test_recorder_putting_on_motor_moves_nothing(secure: SecureRouter, observer: Observer) -> None:
    """The issue's case: the recorder (authenticated) publishes motor commands; the simulator
    receives none of them, while the controller's commands do arrive."""
    rec = secure.open("recorder")
    try:
        pub = rec.session.declare_publisher("mrc/r1/motor")
        wait_until(lambda: matching(pub), WAIT, "the simulator's subscription")
        for i in range(100):
            pub.put(b'{"seq": %d, "t": 0.0, "torque_l": 1.2, "torque_r": 1.2}' % i)
        _token = rec.token(alive_key("recorder", "r1"))
        wait_until(lambda: "mrc/r1/alive/recorder" in observer.tokens(), WAIT, "recorder token")
    finally:
        rec.close()
    wait_until(lambda: "mrc/r1/alive/recorder" not in observer.tokens(), WAIT, "recorder gone")
    ctl = secure.open("controller")
    try:
        ok = ctl.session.declare_publisher("mrc/r1/motor")
        wait_until(lambda: matching(ok), WAIT, "the simulator's subscription")
        ok.put(b"from the controller")
        wait_until(lambda: b"from the controller" in observer.payloads(), WAIT, "controller motor")
    finally:
        ctl.close()
    motor = [p for k, p in observer.puts if k == "mrc/r1/motor"]
    assert motor == [b"from the controller"]


def test_mrc_up_secure_runs_the_services_under_the_acl(tmp_path: Path) -> None:
    """`mrc up --secure` with the shipped compose file: every service logs in as itself, the
    controller's motor commands reach the simulator, and it all stops cleanly."""
    config = tmp_path / "router-secure.json5"
    shutil.copy(SHIPPED, config)
    made = make_secrets(config, tmp_path / "secrets")
    p = mrc(
        "up",
        "-f",
        str(REPO / "deploy" / "compose.yaml"),
        "--secure",
        "--only",
        "simulator,controller,stick",
        "--env",
        f"MRC_SECURE_ROUTER_CONFIG={config}",
        "--env",
        f"MRC_SECURE_ENV_FILE={made.env}",
        "--env",
        f"MRC_RUNS_DIR={tmp_path / 'runs'}",
        name="mrc up",
    )
    try:
        p.wait_line(lambda s: "all services ready" in s, 120.0)
        started = p.wait_line(lambda s: "router started" in s, 1.0)
        assert "--config" in started
        endpoint = started.split("--listen ")[1].split()[0]
        pw = read_passwords(made.passwords)
        watch = open_bus(BusSettings(connect=(endpoint,), user="monitor", password=pw["monitor"]))
        try:
            motor: list[bytes] = []
            watch.subscribe("mrc/r1/motor", lambda k, b: motor.append(b))
            wait_until(lambda: len(motor) > 0, WAIT, "a motor command, seen by the monitor")
        finally:
            watch.close()
        p.signal(signal.SIGINT)
        code = p.popen.wait(60)
    finally:
        p.kill()
    lines = p.lines()
    assert code == 0, lines[-30:]
    stopping = next(s for s in lines if s.startswith("simulator") and "simulator stopping" in s)
    received = re.search(r"received: .*motor=(\d+)", stopping)
    assert received is not None, stopping
    assert int(received.group(1)) > 0, stopping
