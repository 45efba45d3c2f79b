"""The console's pure parts (who drives, what a page may send, what it is shown) and its
real web server on the in-memory bus, spoken to by a real WebSocket client."""

from __future__ import annotations

import asyncio
import json
from typing import Any

import aiohttp
import pytest

from schemas.codec import encode
from schemas.config import Config
from schemas.messages import RunEvent, SafetyEvent, StickInput, TruthState
from schemas.topics import alive_key, key
from services.bus import MemoryBus
from services.console.node import ConsoleService, ConsoleSettings
from services.console.seat import Seat, StickInputError, parse_sticks
from services.console.server import Access
from services.console.view import LiveState
from services.runner import NodeSettings
from services.stick.source import RELEASED, StickSample
from tests.support.nodes import Inbox, serving
from tests.support.procs import wait_until

CFG = Config()
FWD = StickSample(0.5, 0.6, True)


def test_the_first_page_drives_the_others_watch_and_the_next_takes_over() -> None:
    seat = Seat(timeout=0.25)
    assert seat.join("a") is True
    assert seat.join("b") is False
    assert seat.feed("b", FWD, 0.0) is False  # a watcher's sticks are not driven on
    assert seat.sample(0.0) == RELEASED
    assert seat.feed("a", FWD, 0.0) is True
    assert seat.sample(0.1) == FWD
    seat.leave("a")
    assert seat.driver == "b"
    assert seat.sample(0.1) == RELEASED  # the leaver's sticks go with it
    assert seat.feed("b", FWD, 0.2)
    assert seat.sample(0.3) == FWD


def test_a_silent_driver_reads_as_released_never_as_its_last_value() -> None:
    seat = Seat(timeout=0.25)
    seat.join("a")
    seat.feed("a", FWD, 1.0)
    assert seat.sample(1.25) == FWD
    assert seat.sample(1.2501) == RELEASED
    seat.feed("a", FWD, 2.0)
    seat.release("a")  # a hidden tab, Space
    assert seat.sample(2.0) == RELEASED


@pytest.mark.parametrize(
    ("msg", "field"),
    [
        ({"left": "1", "right": 0, "deadman": True}, "left"),
        ({"left": 0, "right": float("nan"), "deadman": True}, "right"),
        ({"left": 0, "right": True, "deadman": True}, "right"),
        ({"left": 0, "right": 0}, "deadman"),
        ({"left": 0, "right": 0, "deadman": 1}, "deadman"),
    ],
)
def test_a_bad_stick_message_names_its_field(msg: dict[str, Any], field: str) -> None:
    with pytest.raises(StickInputError, match=f"'{field}'"):
        parse_sticks(msg)


def test_sticks_are_clamped_to_the_unit_range() -> None:
    assert parse_sticks({"left": 3, "right": -2.5, "deadman": True}) == StickSample(1, -1, True)


def truth(t: float, x: float = 0.0) -> TruthState:
    zero = ("y", "phi", "v", "omega", "accel", "lat_accel", "tilt", "slide")
    return TruthState.model_validate(
        {"seq": 0, "t": t, "x": x, "toppled": False, "contact": False, "clearance": 0.2}
        | dict.fromkeys(zero, 0.0)
    )


def run(kind: str, t: float, condition: str = "a3") -> RunEvent:
    return RunEvent(
        seq=0, t=t, run_id="P07-a3", operator="P07", condition=condition, course="corridor",
        seed=1, kind=kind,  # type: ignore[arg-type]
    )  # fmt: skip


def test_live_state_times_the_run_and_says_what_is_lost() -> None:
    live = LiveState(hide_condition=True)
    assert live.on_run(run("start", 10.0), now=0.0)
    live.on_truth(truth(14.5), now=1.0)
    snap = live.snapshot(1.0, RELEASED, 1)
    assert snap["run"]["elapsed"] == pytest.approx(4.5)
    assert snap["run"]["condition"] is None  # hidden from the participant
    assert snap["run"]["control_time"] is None
    assert live.lost(1.0 + 0.5) == []
    assert live.lost(1.0 + 0.51) == ["simulator"]  # truth silent during a run
    live.on_alive("controller", False)
    assert "controller" in live.lost(1.1)
    live.on_run(run("goal", 28.25), now=2.0)
    snap = live.snapshot(2.0, RELEASED, 1)
    assert snap["run"]["state"] == "goal"
    assert snap["run"]["control_time"] == pytest.approx(18.25)
    assert live.lost(60.0) == ["controller"]  # no run on: silence is not loss
    live.on_safety(SafetyEvent(seq=0, t=3.0, kind="estop", phase="start", detail="x"), 2.0)
    assert live.snapshot(2.0, RELEASED, 1)["estop"] is True


def test_the_next_trial_s_ready_screen_keeps_how_the_last_one_ended() -> None:
    """A ready announcement clears the ended run, and its outcome stays as `previous`."""
    live = LiveState()
    assert live.snapshot(0.0, RELEASED, 1)["previous"] is None
    live.on_run(run("start", 1.0), now=0.0)
    live.on_run(run("goal", 13.5), now=1.0)
    nxt = run("ready", 14.0).model_copy(update={"run_id": "P07-a4"})
    live.on_run(nxt, now=2.0)
    snap = live.snapshot(2.0, RELEASED, 1)
    assert snap["run"] is None
    assert snap["ready"]["id"] == "P07-a4"
    assert snap["previous"]["id"] == "P07-a3"
    assert snap["previous"]["state"] == "goal"
    assert snap["previous"]["control_time"] == pytest.approx(12.5)
    # Announced again while waiting for Start (the driver repeats it): nothing changes.
    live.on_run(nxt, now=3.0)
    assert live.snapshot(3.0, RELEASED, 1)["previous"]["id"] == "P07-a3"


def test_access_needs_a_token_beyond_loopback() -> None:
    assert Access.make("127.0.0.1", 8090, None).token is None
    exposed = Access.make("0.0.0.0", 8090, None)
    assert exposed.token
    assert len(exposed.token) >= 12
    assert exposed.url().startswith("http://127.0.0.1:8090/?token=")


async def _talk(url: str, script: list[Any]) -> list[dict[str, Any]]:
    """Connect a page, run `script` (dicts or text to send; a predicate to poll until true,
    5 s at most), return the hello and the next state after the script."""
    got: list[dict[str, Any]] = []
    async with aiohttp.ClientSession() as http, http.ws_connect(url) as ws:
        got.append(json.loads((await ws.receive()).data))
        for step in script:
            if isinstance(step, dict):
                await ws.send_str(json.dumps(step))
            elif isinstance(step, str):
                await ws.send_str(step)
            else:
                deadline = asyncio.get_running_loop().time() + 5.0
                while not step():
                    assert asyncio.get_running_loop().time() < deadline, "timed out"
                    await asyncio.sleep(0.01)
        got.append(json.loads((await ws.receive()).data))
    return got


def test_the_server_takes_a_pages_sticks_and_ignores_bad_ones() -> None:
    bus = MemoryBus()
    sticks = Inbox(bus, "stick", StickInput, robot="c1")
    svc = ConsoleService(ConsoleSettings(robot="c1", port=0), CFG)
    settings = NodeSettings(name="stick", robot="c1", serves=("c1",))
    with serving(svc, settings, bus):
        wait_until(lambda: svc.url != "", 10, "the console's URL")
        assert svc.server is not None
        ws_url = f"http://127.0.0.1:{svc.server.port}/ws"
        bus.put(key("truth", "c1"), encode(truth(1.0, x=0.4)))
        bus.token(alive_key("simulator", "c1"))
        script: list[Any] = [
            "not json",
            {"type": "sticks", "left": "full"},  # bad field: ignored, not driven on
            {"type": "warp"},
            {"type": "sticks", "left": 0.5, "right": 0.7, "deadman": True},
            lambda: sum(m.deadman for m in sticks.msgs) >= 3,
        ]
        hello, state = asyncio.run(_talk(ws_url, script))
        assert hello["type"] == "hello"
        assert hello["drives"] is True
        assert hello["course"]["name"] == "corridor"
        assert hello["geometry"]["tip_accel"] == pytest.approx(CFG.object.tip_accel)
        assert state["type"] == "state"
        assert state["truth"]["x"] == pytest.approx(0.4)
        assert svc.server.bad_messages == 3
        driven = [m for m in sticks.msgs if m.deadman]
        assert driven
        assert all((m.left, m.right) == (0.5, 0.7) for m in driven)
        assert all(m.source == "console" for m in sticks.msgs)
        # The page went: an explicit release follows within the stick timeout.
        n = len(sticks)
        wait_until(lambda: len(sticks) > n + 2, 5, "sticks after the page left")
        assert not sticks.msgs[-1].deadman
        assert (sticks.msgs[-1].left, sticks.msgs[-1].right) == (0.0, 0.0)


def test_a_token_is_required_where_one_is_set() -> None:
    bus = MemoryBus()
    svc = ConsoleService(ConsoleSettings(robot="c1", port=0, token="s3cret-token"), CFG)
    with serving(svc, NodeSettings(name="stick", robot="c1", serves=("c1",)), bus):
        wait_until(lambda: svc.url != "", 10, "the console's URL")
        assert svc.url.endswith("?token=s3cret-token")
        assert svc.server is not None
        base = f"http://127.0.0.1:{svc.server.port}"

        async def status(path: str) -> int:
            async with aiohttp.ClientSession() as http, http.get(base + path) as r:
                return r.status

        assert asyncio.run(status("/")) == 403
        assert asyncio.run(status("/ws")) == 403
        assert asyncio.run(status("/?token=wrong")) == 403
        assert asyncio.run(status("/?token=s3cret-token")) == 200


def test_a_ready_trial_is_shown_until_it_starts_and_start_or_abort_come_from_the_driver() -> None:
    bus = MemoryBus()
    runs = Inbox(bus, "run", RunEvent, robot="P07")
    svc = ConsoleService(ConsoleSettings(robot="P07", port=0, hide_condition=True), CFG)
    with serving(svc, NodeSettings(name="stick", robot="P07", serves=("P07",)), bus):
        wait_until(lambda: svc.url != "", 10, "the console's URL")
        ready = run("ready", 0.0).model_copy(update={"detail": "trial 1 of 4", "practice": True})
        bus.put(key("run", "P07"), encode(ready))
        hello = svc.join("watcher-first")
        assert hello["drives"] is True
        svc.join("second")
        frame = json.loads(svc.frame("second"))
        assert frame["ready"]["id"] == "P07-a3"
        assert frame["ready"]["condition"] is None  # hidden
        assert frame["ready"]["practice"] is True
        svc.on_page_message("second", {"type": "start"})  # a watcher cannot start it
        assert [m.kind for m in runs.msgs] == ["ready"]
        svc.on_page_message("watcher-first", {"type": "abort"})  # nothing is running
        assert [m.kind for m in runs.msgs] == ["ready"]
        svc.on_page_message("watcher-first", {"type": "start"})
        go = runs.msgs[-1]
        assert (go.kind, go.run_id, go.practice, go.operator) == ("go", "P07-a3", True, "P07")
        bus.put(key("run", "P07"), encode(run("start", 0.0)))
        assert json.loads(svc.frame("second"))["ready"] is None
        bus.put(key("run", "P07"), encode(ready))  # announced again late: still started
        assert json.loads(svc.frame("second"))["ready"] is None
        svc.on_page_message("watcher-first", {"type": "abort"})
        assert runs.msgs[-1].kind == "abort"
        assert runs.msgs[-1].run_id == "P07-a3"


def test_two_robots_two_consoles_each_drives_its_own() -> None:
    bus = MemoryBus()
    a_sticks = Inbox(bus, "stick", StickInput, robot="ra")
    b_sticks = Inbox(bus, "stick", StickInput, robot="rb")
    a = ConsoleService(ConsoleSettings(robot="ra", port=0), CFG)
    b = ConsoleService(ConsoleSettings(robot="rb", port=0), CFG)
    with (
        serving(a, NodeSettings(name="stick", robot="ra", serves=("ra",)), bus),
        serving(b, NodeSettings(name="stick", robot="rb", serves=("rb",)), bus),
    ):
        wait_until(lambda: a.url != "" and b.url != "", 10, "both consoles")
        assert a.url != b.url
        a.join("pa")
        b.join("pb")
        a.on_page_message("pa", {"type": "sticks", "left": 0.3, "right": 0.3, "deadman": True})
        b.on_page_message("pb", {"type": "sticks", "left": -0.4, "right": 0.4, "deadman": True})
        wait_until(lambda: any(m.deadman for m in a_sticks.msgs), 5, "ra driven")
        wait_until(lambda: any(m.deadman for m in b_sticks.msgs), 5, "rb driven")
    assert {(m.left, m.right) for m in a_sticks.msgs if m.deadman} == {(0.3, 0.3)}
    assert {(m.left, m.right) for m in b_sticks.msgs if m.deadman} == {(-0.4, 0.4)}
