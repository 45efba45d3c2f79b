"""`mrc demo`: stick input published and echoed through a router, each a separate process."""

from __future__ import annotations

import json
import queue
import time

from mrc_cli.app import app, fail, handles_errors


@app.command()
@handles_errors
def demo() -> None:
    """Start `mrc router`, subscribe and publish stick input through it as separate processes."""
    from services.launch.child import Child, LineSink, child_env, mrc_command
    from services.ports import free_port

    mrc = mrc_command()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    lines: queue.SimpleQueue[tuple[str, str]] = queue.SimpleQueue()

    def sink(name: str) -> LineSink:
        return lambda _stream, text: lines.put((name, text))

    def next_line(until: float) -> tuple[str, str]:
        try:
            return lines.get(timeout=max(0.0, until - time.monotonic()))
        except queue.Empty:
            raise fail("demo: timed out waiting for the router and the subscriber") from None

    env = child_env()
    children = [
        Child("router", [*mrc, "router", "--listen", endpoint], env=env, on_line=sink("router"))
    ]
    try:
        deadline = time.monotonic() + 30.0
        while True:
            name, text = next_line(deadline)
            print(f"[{name}] {text}")
            if "ready" in text:
                break
        echo_args = ["echo", "stick", "--count", "5", "--timeout", "20", "-e", endpoint]
        children.append(Child("echo", [*mrc, *echo_args], env=env, on_line=sink("echo")))
        stick = '{"left": 0.5, "right": 0.5, "source": "demo"}'
        pub_args = ["pub", "stick", stick, "--count", "400", "--rate", "50", "-e", endpoint]
        children.append(Child("pub", [*mrc, *pub_args], env=env))
        msgs: list[object] = []
        deadline = time.monotonic() + 60.0
        while len(msgs) < 5:
            name, text = next_line(deadline)
            if name == "echo" and text.startswith("{"):
                msgs.append(json.loads(text))
                print(f"[echo] {text}")
        print(f"demo: {len(msgs)} stick messages crossed the router at {endpoint}")
    finally:
        for c in reversed(children):
            c.stop()
