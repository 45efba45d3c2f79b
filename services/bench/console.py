"""`mrc bench console`: a key press in the headless browser to `stick` on Zenoh, the console
page's frame rate, and the 1 kHz loops' missed periods, with the configuration a person's
real-time trial runs in: router, simulator and controller under SCHED_FIFO (refused without
the right, which the result says), the console as the stick reader, safety monitor and
recorder."""

from __future__ import annotations

import re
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
RT_PRIORITY = 50
_SUMMARY = re.compile(r"(\w+) stopping;.*ticks (\d+), deadline misses (\d+)")


@dataclass(frozen=True)
class ConsoleResult:
    presses: int  # per repeat
    repeats: int
    press_p50_ms: Spread  # the page's key down -> first stick message with both sticks > 0
    press_p99_ms: Spread
    release_p50_ms: Spread  # the page's key up -> first explicit zero (deadman off)
    release_p99_ms: Spread
    # The same from the moment WebDriver was asked to press (its delivery to the page is
    # the harness's, but a busy machine makes it most of the figure).
    webdriver_press_p50_ms: Spread
    webdriver_release_p50_ms: Spread
    page_fps: Spread  # the page's own count of frames drawn per second
    scheduling: str  # of router, simulator and controller
    simulator_misses_per_10k: float  # over the services' whole life, start-up included
    controller_misses_per_10k: float
    target: str = "press p99 < 200 ms, release p99 < 250 ms, page ≥ 30 fps, misses < 10 per 10k"


class _Sticks:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.got: list[tuple[float, float, StickInput]] = []  # monotonic, wall, message

    def on(self, k: str, payload: bytes) -> None:
        msg = decode(k, payload)
        if isinstance(msg, StickInput):
            with self.lock:
                self.got.append((time.monotonic(), time.time(), msg))

    def first_after(self, t0: float, forward: bool) -> tuple[float, float] | None:
        """(monotonic, wall) arrival of the first message after monotonic t0 that is
        forward (or released)."""
        with self.lock:
            for at, wall, m in self.got:
                if at < t0:
                    continue
                if forward and m.deadman and m.left > 0 and m.right > 0:
                    return at, wall
                if not forward and not m.deadman and m.left == 0 and m.right == 0:
                    return at, wall
        return None


def run_console(workdir: Path, presses: int = 20, repeats: int = 3) -> ConsoleResult:
    workdir.mkdir(parents=True, exist_ok=True)
    p50p: list[float] = []
    p99p: list[float] = []
    p50r: list[float] = []
    p99r: list[float] = []
    wdp: list[float] = []
    wdr: list[float] = []
    fps: list[float] = []
    misses: dict[str, float] = {}
    with procs(workdir) as ps:
        rt = ["--rt-priority", str(RT_PRIORITY)]
        ep = ps.router(*rt)
        common = ["-e", ep, "--robot", ROBOT]
        ps.mrc("record", "record", "--out", str(workdir / "rec"), "-e", ep)
        ps.mrc("safety", "safety", "-e", ep, *rt)
        sim = ps.mrc("simulator", "simulator", "--realtime", *rt, *common)
        ctl = ps.mrc("controller", "controller", "--realtime", *rt, *common, "--condition", "a4")
        # The console at normal priority, as `mrc stick --source console` runs it: under
        # SCHED_FIFO its frames starved the browser (p50 201 ms, 26 fps).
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
                    (press, release), (wd_press, wd_release) = _presses(d, sticks, presses, ps.all)
                    p50p.append(percentile(press, 50))
                    p99p.append(percentile(press, 99))
                    p50r.append(percentile(release, 50))
                    p99r.append(percentile(release, 99))
                    wdp.append(percentile(wd_press, 50))
                    wdr.append(percentile(wd_release, 50))
                    fps.append(float(d.execute_script("return window.mrcConsole.fps;")))
        finally:
            bus.close()
        granted = all(f"SCHED_FIFO priority {RT_PRIORITY}" in p.text() for p in (sim, ctl))
        for p in (ctl, sim):
            p.stop()
            m = _SUMMARY.search(p.text())
            if m is None:
                raise BenchError(f"{p.name} printed no summary line; log {p.log}")
            misses[p.name] = int(m.group(3)) / max(int(m.group(2)), 1) * 1e4
    fifo = f"SCHED_FIFO {RT_PRIORITY}"
    return ConsoleResult(
        presses=presses,
        repeats=repeats,
        press_p50_ms=spread(p50p),
        press_p99_ms=spread(p99p),
        release_p50_ms=spread(p50r),
        release_p99_ms=spread(p99r),
        webdriver_press_p50_ms=spread(wdp),
        webdriver_release_p50_ms=spread(wdr),
        page_fps=spread(fps),
        scheduling=fifo if granted else f"{fifo} refused (normal)",
        simulator_misses_per_10k=misses["simulator"],
        controller_misses_per_10k=misses["controller"],
    )


def _presses(
    driver: Any, sticks: _Sticks, n: int, watch: list[Any]
) -> tuple[tuple[list[float], list[float]], tuple[list[float], list[float]]]:
    """n presses of ArrowUp: ms from the page's key event (its own stamp, the same clock) to
    both sticks forward on Zenoh, and from its release to zero; then the same two from the
    moment WebDriver was asked."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    press: list[float] = []
    release: list[float] = []
    wd_press: list[float] = []
    wd_release: list[float] = []
    for _ in range(n):
        t0 = time.monotonic()
        ActionChains(driver).key_down(Keys.ARROW_UP).perform()
        at, wall = _wait(sticks, t0, True, watch)
        wd_press.append((at - t0) * 1e3)
        press.append(
            wall * 1e3 - float(driver.execute_script("return window.mrcConsole.keyDownAt;"))
        )
        t1 = time.monotonic()
        ActionChains(driver).key_up(Keys.ARROW_UP).perform()
        at, wall = _wait(sticks, t1, False, watch)
        wd_release.append((at - t1) * 1e3)
        release.append(
            wall * 1e3 - float(driver.execute_script("return window.mrcConsole.keyUpAt;"))
        )
    return (press, release), (wd_press, wd_release)


def _wait(sticks: _Sticks, t0: float, forward: bool, watch: list[Any]) -> tuple[float, float]:
    wait_for(
        lambda: sticks.first_after(t0, forward) is not None,
        10.0,
        "the sticks " + ("forward" if forward else "released"),
        watch,
        poll=0.002,
    )
    got = sticks.first_after(t0, forward)
    if got is None:
        raise BenchError("stick message lost")
    return got


def _wait_js(driver: Any, expr: str, what: str, timeout: float = 30.0) -> None:
    wait_for(lambda: bool(driver.execute_script(f"return {expr};")), timeout, what, poll=0.05)
