"""The operator console in a real browser against a running system: router, simulator and
controller in real time, `mrc console` as the robot's stick reader, and Debian's headless
Chromium at the page. What reaches Zenoh on `stick` is what the test checks."""

from __future__ import annotations

import io
import math
import shutil
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from schemas.codec import decode
from schemas.config import Config
from schemas.messages import StickInput
from schemas.topics import key
from services.bus import BusSettings, ZenohBus, open_bus
from services.ports import free_port
from tests.support.browser import chromium, need_browser
from tests.support.procs import Proc, mrc, start_router, wait_until

pytestmark = pytest.mark.slow

CFG = Config()
ROBOT = "web1"
SHOTS = Path(__file__).resolve().parents[2] / "docs"
PRESS = 0.2  # s from key press to both sticks > 0 on Zenoh (the bound)
RELEASE = 0.25  # s from key release, pad disconnect or closed tab to an explicit zero
DEAD_ZONE = 0.12  # the page's gamepad dead zone (console.js)


@dataclass
class Sticks:
    """Every `stick` message of the robot with its arrival time."""

    got: list[tuple[float, StickInput]] = field(default_factory=list)
    wall: list[float] = field(default_factory=list)  # time.time() of each arrival
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on(self, k: str, payload: bytes) -> None:
        msg = decode(k, payload)
        assert isinstance(msg, StickInput)
        with self.lock:
            self.got.append((time.monotonic(), msg))
            self.wall.append(time.time())

    def since_page_event(self, page_ms: float, pred: Callable[[StickInput], bool]) -> float:
        """s from an event the page stamped (ms since the epoch, the same machine's clock)
        to the first message after it that satisfies pred."""
        with self.lock:
            at = next(w for w, (_, m) in zip(self.wall, self.got, strict=True)
                      if w >= page_ms / 1e3 and pred(m))  # fmt: skip
        return at - page_ms / 1e3

    def first_after(self, t0: float, pred: Callable[[StickInput], bool]) -> float | None:
        """Arrival of the first message after t0 that satisfies pred."""
        with self.lock:
            return next((at for at, m in self.got if at >= t0 and pred(m)), None)

    def wait(self, t0: float, pred: Callable[[StickInput], bool], what: str) -> float:
        wait_until(lambda: self.first_after(t0, pred) is not None, 10.0, what)
        at = self.first_after(t0, pred)
        assert at is not None
        return at - t0

    def latest(self) -> StickInput:
        with self.lock:
            return self.got[-1][1]


def forward(m: StickInput) -> bool:
    return m.deadman and m.left > 0 and m.right > 0


def released(m: StickInput) -> bool:
    return not m.deadman and m.left == 0 and m.right == 0


@dataclass
class System:
    url: str
    bus: ZenohBus
    sticks: Sticks
    procs: list[Proc]


@pytest.fixture
def system() -> Iterator[System]:
    need_browser()
    router, ep = start_router()
    procs = [router]
    bus: ZenohBus | None = None
    try:
        common = ["-e", ep, "--robot", ROBOT]
        procs.append(mrc("simulator", *common, name="simulator"))
        procs.append(mrc("controller", *common, "--condition", "a4", name="controller"))
        con = mrc("console", *common, "--port", str(free_port()), name="console")
        procs.append(con)
        line = con.wait_line(lambda s: "open http" in s, 60)
        url = line.split("open ", 1)[1].strip()
        bus = open_bus(BusSettings(connect=(ep,)))
        sticks = Sticks()
        bus.subscribe(key("stick", ROBOT), sticks.on)
        yield System(url, bus, sticks, procs)
    finally:
        if bus is not None:
            bus.close()
        for p in reversed(procs):
            p.stop()


def js(driver: Any, expr: str) -> Any:
    return driver.execute_script(f"return {expr};")


def wait_page(driver: Any, expr: str, what: str, timeout: float = 20.0) -> None:
    wait_until(lambda: bool(js(driver, expr)), timeout, what, poll=0.05)


def pixel(img: Any, view: dict[str, float], x: float, y: float) -> tuple[int, int, int]:
    """The screenshot's colour at world point (x, y), by the page's own transform."""
    px, py = view["ox"] + view["scale"] * x, view["oy"] - view["scale"] * y
    r, g, b = img.getpixel((round(px), round(py)))[:3]
    return int(r), int(g), int(b)


def check_drawing(driver: Any, out: Path) -> None:
    from PIL import Image

    wait_page(driver, "window.mrcConsole.state && window.mrcConsole.state.truth", "a truth frame")
    # Drawing at all is what the screenshot needs; the frame rate itself is measured by
    # `mrc bench console` (60 fps here when idle), since a busy machine's headless Chromium
    # drew fewer than 20 a second for 20 s in a CI run.
    wait_page(driver, "window.mrcConsole.fps > 2", "the page drawing frames")
    png = driver.get_screenshot_as_png()
    out.write_bytes(png)
    img = Image.open(io.BytesIO(png)).convert("RGB")
    view = js(driver, "window.mrcConsole.view")
    course = js(driver, "window.mrcConsole.course")
    truth = js(driver, "window.mrcConsole.state.truth")
    # A wall: the middle of each wall's first segment is drawn bright.
    for wall in course["walls"]:
        (x0, y0), (x1, y1) = wall[0], wall[1]
        r, g, b = pixel(img, view, (x0 + x1) / 2, (y0 + y1) / 2)
        assert min(r, g, b) > 150, f"wall at {(x0 + x1) / 2:.2f}, {(y0 + y1) / 2:.2f}: {r, g, b}"
    # The robot's body, half its radius behind the centre: the blue fill.
    back = 0.5 * CFG.robot.body_radius
    bx, by = truth["x"] - back * math.cos(truth["phi"]), truth["y"] - back * math.sin(truth["phi"])
    r, g, b = pixel(img, view, bx, by)
    assert b > r + 40, f"robot body at {bx:.2f}, {by:.2f}: {r, g, b}"
    assert b > 80, f"robot body at {bx:.2f}, {by:.2f}: {r, g, b}"
    # Off the course, nothing: the background.
    r, g, b = pixel(img, view, truth["x"], truth["y"] - 0.6)
    assert max(r, g, b) < 60, (r, g, b)


FAKE_PAD = """
const axes = arguments[0];
window.__pad = {id: "test pad (STANDARD GAMEPAD)", index: 0, connected: true,
  mapping: "standard", axes: axes, timestamp: performance.now(),
  buttons: Array.from({length: 17}, (_, i) => ({pressed: i === 4, touched: i === 4,
                                                 value: i === 4 ? 1 : 0}))};
navigator.getGamepads = () => [window.__pad];
window.dispatchEvent(new Event("gamepadconnected"));
"""
HIDE = """
window.mrcConsole.eventAt = performance.timeOrigin + performance.now();
Object.defineProperty(document, "hidden", {value: true, configurable: true});
Object.defineProperty(document, "visibilityState", {value: "hidden", configurable: true});
document.dispatchEvent(new Event("visibilitychange"));
"""
SHOW = """
delete document.hidden; delete document.visibilityState;
document.dispatchEvent(new Event("visibilitychange"));
"""
UNPLUG = """
window.mrcConsole.eventAt = performance.timeOrigin + performance.now();
window.__pad = null;
navigator.getGamepads = () => [null];
window.dispatchEvent(new Event("gamepaddisconnected"));
"""


def test_a_person_drives_from_the_browser(system: System, tmp_path: Path) -> None:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    s = system.sticks
    with chromium() as d:
        d.get(system.url)
        wait_page(d, "window.mrcConsole.open && window.mrcConsole.hello", "the page's hello")
        assert js(d, "window.mrcConsole.hello.drives") is True
        assert d.find_element("id", "role").text == "you drive"
        shot = tmp_path / "console.png"
        check_drawing(d, shot)
        if SHOTS.is_dir():
            shutil.copyfile(shot, SHOTS / "console.png")  # the README's screenshot
        wait_until(lambda: bool(s.got) and released(s.latest()), 10, "released sticks at rest")

        # Keyboard: hold ArrowUp, then let go.
        # Timed from the key events as the page saw them: what WebDriver takes to deliver a
        # key to the page is the test harness's, not the console's.
        t0 = time.monotonic()
        ActionChains(d).key_down(Keys.ARROW_UP).perform()
        s.wait(t0, forward, "both sticks forward after ArrowUp")
        pressed = s.since_page_event(js(d, "window.mrcConsole.keyDownAt"), forward)
        time.sleep(0.5)  # hold it: the robot drives
        t1 = time.monotonic()
        ActionChains(d).key_up(Keys.ARROW_UP).perform()
        s.wait(t1, released, "zero after ArrowUp is released")
        let_go = s.since_page_event(js(d, "window.mrcConsole.keyUpAt"), released)
        print(f"\nArrowUp -> stick {pressed * 1e3:.0f} ms; release -> zero {let_go * 1e3:.0f} ms")
        assert pressed < PRESS
        assert let_go < RELEASE

        # A tab that goes to the background lets go, key held or not.
        t_hide = time.monotonic()
        ActionChains(d).key_down(Keys.ARROW_UP).perform()
        s.wait(t_hide, forward, "both sticks forward before the tab hides")
        t_hidden = time.monotonic()
        d.execute_script(HIDE)
        s.wait(t_hidden, released, "zero after the tab went to the background")
        hidden = s.since_page_event(js(d, "window.mrcConsole.eventAt"), released)
        assert hidden < RELEASE
        ActionChains(d).key_up(Keys.ARROW_UP).perform()
        d.execute_script(SHOW)

        # Gamepad through the Gamepad API, then unplugged.
        t2 = time.monotonic()
        d.execute_script(FAKE_PAD, [0.0, -0.8, 0.0, -0.8])
        want = (0.8 - DEAD_ZONE) / (1 - DEAD_ZONE)

        def pad_drives(m: StickInput) -> bool:
            return m.deadman and abs(m.left - want) < 1e-6 and abs(m.right - want) < 1e-6

        s.wait(t2, pad_drives, f"the pad's sticks at {want:.3f}")
        wait_until(lambda: "test pad" in d.find_element("id", "pad").text, 5, "the pad shown")
        t3 = time.monotonic()
        d.execute_script(UNPLUG)
        s.wait(t3, released, "zero after the pad is unplugged")
        unplugged = s.since_page_event(js(d, "window.mrcConsole.eventAt"), released)
        assert unplugged < RELEASE

        # A second page watches; when the first closes, with its key held, the sticks go to
        # zero and the second page drives.
        first = d.current_window_handle
        d.switch_to.new_window("window")
        d.get(system.url)
        wait_page(d, "window.mrcConsole.state && window.mrcConsole.state.pages === 2", "2 pages")
        assert js(d, "window.mrcConsole.state.drives") is False
        assert "another page drives" in d.find_element("id", "role").text
        second = d.current_window_handle
        d.switch_to.window(first)
        t4 = time.monotonic()
        ActionChains(d).key_down(Keys.ARROW_UP).perform()
        s.wait(t4, forward, "the first page driving again")
        t5 = time.monotonic()
        d.close()
        gone = time.monotonic() - t5  # WebDriver's own time to close the window
        closed = s.wait(t5, released, "zero after the driving page closed")
        assert closed - gone < RELEASE, (closed, gone)
        d.switch_to.window(second)
        wait_page(d, "window.mrcConsole.state.drives === true", "the second page taking over")
        assert d.find_element("id", "role").text == "you drive"
