"""`mrc view` live: a robot driven in real time (simulator, controller, a synthetic operator)
through a real router, and a Foxglove WebSocket client that sees the recorder's channels
advertised, subscribes to the robot's truth and the scene, and receives them as they come."""

from __future__ import annotations

import asyncio
import json
import math
import struct
import time
from dataclasses import dataclass, field
from typing import Any

import aiohttp
import jsonschema
import pytest

from schemas.messages import TruthState
from schemas.topics import key, robot_of
from services.ports import free_port
from services.recorder import foxglove as fx
from services.view.channels import key_channel
from tests.support.procs import Proc, mrc
from tests.support.trials import describe, stop_all

pytestmark = pytest.mark.slow

# The SDK's server speaks the Foxglove WebSocket protocol under its current name; the first
# is the name it had before (the same protocol), offered as an older Foxglove app does.
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
MESSAGE_DATA = 0x01
HEADER = struct.Struct("<BIQ")  # opcode, subscription id, log time (ns)
START = 90.0  # s for every process to be up and the robot's truth advertised (loaded machine)
MOVE = 30.0  # s more for the truth to show the robot moving, and the scene to show it
TRUTH_SUB, SCENE_SUB = 1, 2
SCENE_V = jsonschema.Draft202012Validator(fx.SCENE_UPDATE_SCHEMA)


@dataclass
class Seen:
    """What the client received."""

    protocol: str = ""
    server: dict[str, Any] = field(default_factory=dict)
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)  # id -> advertisement
    truth: list[tuple[int, TruthState]] = field(default_factory=list)  # (log time, message)
    entities: dict[str, int] = field(default_factory=dict)  # scene entity id -> count

    def topic_id(self, topic: str) -> int | None:
        return next((i for i, c in self.channels.items() if c["topic"] == topic), None)

    def moved(self) -> bool:
        if len(self.truth) < 20:
            return False
        (_, a), (_, b) = self.truth[0], self.truth[-1]
        return math.hypot(b.x - a.x, b.y - a.y) > 0.02


def check_alive(procs: dict[str, Proc]) -> None:
    if any(not p.alive() for p in procs.values()):
        raise AssertionError(f"a service exited:\n{describe(list(procs.values()))}")


async def watch(url: str, robot: str, procs: dict[str, Proc]) -> Seen:
    """Connect, wait for the advertisements, subscribe, receive until the robot moved."""
    seen = Seen()
    truth_key = key("truth", robot)
    subscribed = False
    deadline = time.monotonic() + START
    async with (
        aiohttp.ClientSession() as session,
        session.ws_connect(url, protocols=SUBPROTOCOLS, heartbeat=None) as ws,
    ):
        seen.protocol = ws.protocol or ""
        while True:
            check_alive(procs)
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(
                    f"timed out: subscribed={subscribed}, {len(seen.truth)} truth, "
                    f"entities {seen.entities}, channels "
                    f"{sorted(c['topic'] for c in seen.channels.values())}\n"
                    f"{describe(list(procs.values()))}"
                )
            try:
                msg = await ws.receive(timeout=min(left, 1.0))
            except TimeoutError:
                continue
            if msg.type == aiohttp.WSMsgType.TEXT:
                data = json.loads(msg.data)
                if data["op"] == "serverInfo":
                    seen.server = data
                elif data["op"] == "advertise":
                    seen.channels.update({c["id"]: c for c in data["channels"]})
                elif data["op"] == "unadvertise":
                    for i in data["channelIds"]:
                        seen.channels.pop(i, None)
            elif msg.type == aiohttp.WSMsgType.BINARY:
                op, sub, log_ns = HEADER.unpack_from(msg.data)
                payload = msg.data[HEADER.size :]
                if op != MESSAGE_DATA:
                    continue
                if sub == TRUTH_SUB:
                    seen.truth.append((log_ns, TruthState.model_validate_json(payload)))
                elif sub == SCENE_SUB:
                    scene = json.loads(payload)
                    SCENE_V.validate(scene)
                    for e in scene["entities"]:
                        seen.entities[e["id"]] = seen.entities.get(e["id"], 0) + 1
            else:
                raise AssertionError(f"the server closed the connection: {msg!r}")

            truth_id, scene_id = seen.topic_id(truth_key), seen.topic_id(fx.SCENE_TOPIC)
            if not subscribed and truth_id is not None and scene_id is not None:
                subs = [
                    {"id": TRUTH_SUB, "channelId": truth_id},
                    {"id": SCENE_SUB, "channelId": scene_id},
                ]
                await ws.send_str(json.dumps({"op": "subscribe", "subscriptions": subs}))
                subscribed = True
                deadline = time.monotonic() + MOVE
            if seen.moved() and seen.entities.get("robot") and seen.entities.get("course"):
                return seen


def test_view_serves_the_live_robot_on_the_recorders_channels(endpoint: str) -> None:
    robot = "viewer"
    port = free_port()
    procs: dict[str, Proc] = {}
    try:
        procs["view"] = mrc(
            "view", "--port", str(port), "--robot", robot, "--course", "corridor",
            "-e", endpoint, name="view",
        )  # fmt: skip
        line = procs["view"].wait_line(lambda s: s.startswith("serving ws://"), 60.0)
        url = line.split()[1]
        assert url == f"ws://127.0.0.1:{port}"
        common = ["--realtime", "--robot", robot, "-e", endpoint]
        procs["simulator"] = mrc("simulator", "--course", "corridor", *common, name="simulator")
        procs["controller"] = mrc("controller", *common, name="controller")
        procs["stick"] = mrc("stick", "--source", "operator:1", *common, name="stick")

        seen = asyncio.run(watch(url, robot, procs))

        assert seen.protocol in SUBPROTOCOLS
        assert seen.server["op"] == "serverInfo"
        ads = {c["topic"]: c for c in seen.channels.values()}
        assert {fx.SCENE_TOPIC, fx.TF_TOPIC} <= set(ads)
        assert ads[fx.SCENE_TOPIC]["schemaName"] == fx.SCENE_SCHEMA_NAME
        assert ads[fx.TF_TOPIC]["schemaName"] == fx.TF_SCHEMA_NAME
        truth_key = key("truth", robot)
        spec = key_channel(truth_key)
        assert spec is not None
        truth_ad = ads[truth_key]
        assert (truth_ad["encoding"], truth_ad["schemaEncoding"]) == ("json", "jsonschema")
        assert truth_ad["schemaName"] == spec.schema_name == "TruthState"
        assert json.loads(truth_ad["schema"]) == json.loads(spec.schema)
        assert {robot_of(k) for k in ads if not k.startswith("/")} == {robot}

        times = [t for t, _ in seen.truth]
        assert times == sorted(times)
        assert abs(times[-1] / 1e9 - time.time()) < 60.0  # log times are the wall clock
        for _, tr in seen.truth:
            assert math.isfinite(tr.x)
            assert math.isfinite(tr.y)
        assert len({(tr.x, tr.y) for _, tr in seen.truth}) > 1

        view = procs.pop("view")
        code = view.stop(10.0)
        assert code == 0, describe([view])
        (summary,) = [s for s in view.lines("err") if "view stopping" in s]
        assert "rejected: none" in summary, summary
    finally:
        stop_all(procs)
