"""`mrc demo`: the most complete real run so far, every part a separate process."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from mrc_cli.app import app, fail, handles_errors
from services.ports import free_port


@app.command()
@handles_errors
def demo() -> None:
    """Start `mrc router`, subscribe and publish stick input through it as separate processes."""
    mrc = str(Path(sys.executable).parent / "mrc")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(
        [mrc, "router", "--listen", endpoint], stdout=subprocess.PIPE, text=True
    )
    try:
        assert router.stdout is not None
        for line in router.stdout:
            print(f"[router] {line.rstrip()}")
            if "ready" in line:
                break
        echo = subprocess.Popen(
            [mrc, "echo", "stick", "--count", "5", "--timeout", "20", "-e", endpoint],
            stdout=subprocess.PIPE,
            text=True,
        )
        pub = subprocess.Popen(
            [
                mrc,
                "pub",
                "stick",
                '{"left": 0.5, "right": 0.5, "source": "demo"}',
                "--count",
                "400",
                "--rate",
                "50",
                "-e",
                endpoint,
            ]
        )
        out, _ = echo.communicate(timeout=60)
        pub.terminate()
        pub.wait(10)
        msgs = [json.loads(s) for s in out.splitlines() if s.startswith("{")]
        for msg in msgs:
            print(f"[echo] {msg}")
        if echo.returncode != 0 or len(msgs) < 5:
            raise fail("demo: the subscriber did not receive the stick input")
        print(f"demo: {len(msgs)} stick messages crossed the router at {endpoint}")
    finally:
        router.terminate()
        router.wait(10)
