"""Through a real `mrc router`: client processes exchange messages; bad ones are refused."""

from __future__ import annotations

import json

import pytest

from tests.support.procs import Proc, mrc

pytestmark = pytest.mark.slow


def test_two_clients_exchange_a_stick_input(router: tuple[Proc, str]) -> None:
    _, endpoint = router
    sub = mrc("echo", "stick", "--count", "1", "--timeout", "30", "-e", endpoint, name="echo")
    try:
        # Publish until the subscriber has it: the subscription may not have reached the router
        # when the first message flies.
        pub = mrc(
            "pub",
            "stick",
            '{"left": 0.25, "right": -0.5}',
            "--count",
            "200",
            "--rate",
            "20",
            "-e",
            endpoint,
            name="pub",
        )
        line = sub.wait_line(lambda s: s.startswith("{"), 30.0)
        msg = json.loads(line)
        assert (msg["left"], msg["right"], msg["deadman"]) == (0.25, -0.5, True)
        sub.popen.wait(10)
        assert sub.popen.returncode == 0
    finally:
        sub.stop()
        pub.stop()


def test_malformed_stick_payloads_rejected_and_subscriber_goes_on(router: tuple[Proc, str]) -> None:
    _, endpoint = router
    sub = mrc("echo", "stick", "-e", endpoint, name="echo")
    try:
        # First make sure the subscription is through: good messages until one arrives.
        warm = mrc(
            "pub",
            "stick",
            '{"left": 0.0, "right": 0.0}',
            "--count",
            "400",
            "--rate",
            "40",
            "-e",
            endpoint,
            name="warm",
        )
        sub.wait_line(lambda s: s.startswith("{"), 30.0)
        warm.stop()
        bad = [
            ("not json at all", "<payload>"),
            ('{"seq":0,"t":0,"left":0,"right":0,"turbo":1}', "turbo"),
            ('{"seq":0,"t":0,"left":NaN,"right":0}', "left"),
            ('{"seq":0,"t":0,"left":1.5,"right":0}', "left"),
        ]
        for payload, field in bad:
            p = mrc("pub", "stick", payload, "--raw", "-e", endpoint, name="bad")
            assert p.popen.wait(30) == 0
            sub.wait_line(lambda s, f=field: "rejected" in s and f"'{f}'" in s, 20.0, which="err")
        good = mrc(
            "pub",
            "stick",
            '{"seq": 99, "t": 1.0, "left": 0.75, "right": 0.5}',
            "--raw",
            "-e",
            endpoint,
            name="good",
        )
        assert good.popen.wait(30) == 0
        line = sub.wait_line(lambda s: '"seq":99' in s, 20.0)
        assert json.loads(line)["left"] == 0.75
    finally:
        code = sub.stop()
    assert code == 0
    assert any("rejected 4 message(s) on stick" in s for s in sub.lines("err"))
    assert sub.alive() is False


def test_router_stops_cleanly_on_sigterm() -> None:
    import signal

    from tests.support.procs import start_router

    proc, _ = start_router()
    proc.signal(signal.SIGTERM)
    assert proc.popen.wait(10) == 0
    proc.wait_line(lambda s: "router stopped" in s, 5.0)
