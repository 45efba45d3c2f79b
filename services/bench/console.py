"""`mrc bench console`: a key press in the headless browser to `stick` on Zenoh, and the
console page's frame rate, with router, simulator, controller and console running."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas.codec import decode
from schemas.messages import StickInput
from schemas.topics import key
from services.bench.browser import chromium
from services.bench.procs import BenchError, procs, wait_for
from services.bench.stats import Spread, percentile, spread
from services.bus import BusSettings, open_bus
from services.ports import free_port

ROBOT = "benchconsole"


@dataclass(frozen=True)
class ConsoleResult:
    presses: int  # per repeat
    repeats: int
    press_p50_ms: Spread  # key down -> first stick message with both sticks > 0
    press_p99_ms: Spread
    release_p50_ms: Spread  # key up -> first explicit zero (deadman off)
    release_p99_ms: Spread
    page_fps: Spread  # the page's own count of frames drawn per second
    target: str = "press p99 < 200 ms, release p99 < 250 ms, page ≥ 30 fps"


class _Sticks:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.got: list[tuple[float, StickInput]] = []

    def on(self, k: str, payload: bytes) -> None:
        msg = decode(k, payload)
        if isinstance(msg, StickInput):
            with self.lock:
                self.got.append((time.monotonic(), msg))

    def first_after(self, t0: float, forward: bool) -> float | None:
        with self.lock:
            for at, m in self.got:
                if at < t0:
                    continue
                if forward and m.deadman and m.left > 0 and m.right > 0:
                    return at
                if not forward and not m.deadman and m.left == 0 and m.right == 0:
                    return at
        return None


def run_console(workdir: Path, presses: int = 20, repeats: int = 3) -> ConsoleResult:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    workdir.mkdir(parents=True, exist_ok=True)
    press: list[float] = []
    release: list[float] = []
    p50p: list[float] = []
    p99p: list[float] = []
    p50r: list[float] = []
    p99r: list[float] = []
    fps: list[float] = []
    with procs(workdir) as ps:
        ep = ps.router()
        common = ["-e", ep, "--robot", ROBOT]
        ps.mrc("simulator", "simulator", *common)
        ps.mrc("controller", "controller", *common, "--condition", "a4")
        con = ps.mrc("console", "console", *common, "--port", str(free_port()))
        text = con.wait_text(lambda s: "open http" in s, 60.0, "the console's URL")
        url = text.split("open ", 1)[1].split()[0]
        bus = open_bus(BusSettings(connect=(ep,)))
        sticks = _Sticks()
        bus.subscribe(key("stick", ROBOT), sticks.on)
        try:
            with chromium() as d:
                d.get(url)
                _wait_js(d, "window.mrcConsole.open && window.mrcConsole.state", "the page")
                for _ in range(repeats):
                    press, release = [], []
                    for _ in range(presses):
                        t0 = time.monotonic()
                        ActionChains(d).key_down(Keys.ARROW_UP).perform()
                        press.append(_wait(sticks, t0, True, ps.all) * 1e3)
                        t1 = time.monotonic()
                        ActionChains(d).key_up(Keys.ARROW_UP).perform()
                        release.append(_wait(sticks, t1, False, ps.all) * 1e3)
                    p50p.append(percentile(press, 50))
                    p99p.append(percentile(press, 99))
                    p50r.append(percentile(release, 50))
                    p99r.append(percentile(release, 99))
                    fps.append(float(d.execute_script("return window.mrcConsole.fps;")))
        finally:
            bus.close()
    return ConsoleResult(
        presses=presses,
        repeats=repeats,
        press_p50_ms=spread(p50p),
        press_p99_ms=spread(p99p),
        release_p50_ms=spread(p50r),
        release_p99_ms=spread(p99r),
        page_fps=spread(fps),
    )


def _wait(sticks: _Sticks, t0: float, forward: bool, watch: list[Any]) -> float:
    wait_for(
        lambda: sticks.first_after(t0, forward) is not None,
        10.0,
        "the sticks " + ("forward" if forward else "released"),
        watch,
        poll=0.002,
    )
    at = sticks.first_after(t0, forward)
    if at is None:
        raise BenchError("stick message lost")
    return at - t0


def _wait_js(driver: Any, expr: str, what: str, timeout: float = 30.0) -> None:
    wait_for(lambda: bool(driver.execute_script(f"return {expr};")), timeout, what, poll=0.05)
