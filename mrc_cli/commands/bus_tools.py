"""`mrc pub` and `mrc echo`: put and watch messages on the bus by topic name."""

from __future__ import annotations

import json
import sys
import time
from typing import Annotated

import typer

from mrc_cli.app import app, fail, handles_errors, setup_logging
from mrc_cli.options import ConnectOpt, PasswordOpt, RobotOpt, UserOpt, bus_settings


@app.command()
@handles_errors
def pub(
    name: Annotated[str, typer.Argument(help="topic name, e.g. stick")],
    payload: Annotated[str, typer.Argument(help="message JSON (seq and t may be left out)")],
    count: Annotated[int, typer.Option(help="how many times to publish")] = 1,
    rate: Annotated[float, typer.Option(help="messages per second")] = 10.0,
    raw: Annotated[
        bool, typer.Option(help="send the payload bytes as they are, unvalidated (for testing)")
    ] = False,
    connect: ConnectOpt = None,
    robot: RobotOpt = "r1",
    user: UserOpt = None,
    password: PasswordOpt = None,
) -> None:
    """Publish a message on a topic, numbering seq and stamping t unless given."""
    from schemas.codec import decode_as, encode
    from schemas.errors import DecodeError
    from schemas.topics import topic
    from services.bus import open_bus

    setup_logging()
    t = topic(name)
    body: dict[str, object] | None = None
    if not raw:
        try:
            parsed = json.loads(payload)
        except json.JSONDecodeError as exc:
            raise fail(f"{name}: payload is not JSON: {exc}") from None
        if not isinstance(parsed, dict):
            raise fail(f"{name}: payload must be a JSON object")
        body = parsed
        try:  # validate before joining the bus, so a bad message fails fast
            decode_as(t.model, json.dumps({"seq": 0, "t": 0.0, **body}), name)
        except DecodeError as exc:
            raise fail(str(exc)) from None
    bus = open_bus(bus_settings(connect, user, password))
    try:
        key = t.key(robot)
        pub_ = bus.publisher(key)
        start = time.monotonic()
        for i in range(count):
            if body is None:
                data = payload.encode()
            else:
                full = {"seq": i, "t": time.monotonic() - start, **body}
                try:
                    msg = decode_as(t.model, json.dumps(full), name)
                except DecodeError as exc:
                    raise fail(str(exc)) from None
                data = encode(msg)
            pub_.put(data)
            if i + 1 < count:
                time.sleep(max(0.0, start + (i + 1) / rate - time.monotonic()))
        pub_.close()
    finally:
        bus.close()


@app.command()
@handles_errors
def echo(
    name: Annotated[str, typer.Argument(help="topic name, e.g. stick")],
    count: Annotated[int, typer.Option(help="exit after this many valid messages (0 = never)")] = 0,
    timeout: Annotated[
        float, typer.Option(help="exit 1 if no message for this long (0 = never)")
    ] = 0.0,
    connect: ConnectOpt = None,
    robot: RobotOpt = "r1",
    user: UserOpt = None,
    password: PasswordOpt = None,
) -> None:
    """Print each valid message on a topic as a JSON line; rejected ones are logged on stderr."""
    from schemas.topics import topic
    from services.bus import open_bus
    from services.runner import Node, NodeSettings, StopFlag

    setup_logging()
    t = topic(name)
    stop = StopFlag()
    stop.install()
    bus = open_bus(bus_settings(connect, user, password))
    node = Node(NodeSettings(name="echo", robot=robot, bus=bus.settings), bus)
    sub = node.subscribe(name, t.model)
    got = 0
    last = time.monotonic()
    try:
        while not stop and (count == 0 or got < count):
            node.wait_for_message(0.05)
            for msg in sub.drain():
                sys.stdout.write(msg.model_dump_json() + "\n")
                got += 1
                last = time.monotonic()
                if count and got >= count:
                    break
            sys.stdout.flush()
            if timeout and time.monotonic() - last > timeout:
                raise fail(f"{name}: no message for {timeout} s")
    finally:
        rejected = node.counters.rejected.get(name, 0)
        if rejected:
            typer.echo(f"rejected {rejected} message(s) on {name}", err=True)
        node.close()
        bus.close()
