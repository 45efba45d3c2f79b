"""Debian's headless Chromium under ChromeDriver (selenium): the console page in a real
browser, for `mrc bench console` and the browser tests.

`make test` installs the packages (chromium, chromium-driver) where they are missing.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from services.bench.procs import BenchError

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
# As the machine's notes say: without the background-networking flags Chromium's connections
# to Google's hosts are refused by a closed network, many at a time.
FLAGS = (
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-renderer-backgrounding",
    "--disable-background-timer-throttling",
    "--disable-backgrounding-occluded-windows",
    "--window-size=1280,800",
    "--force-device-scale-factor=1",
)


def missing_browser() -> str | None:
    """Why no headless browser can be had here, or None."""
    if CHROMIUM is None or CHROMEDRIVER is None:
        return (
            "no headless browser: Debian's chromium and chromium-driver are not installed "
            "(make test installs them with apt-get where it can)"
        )
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "no selenium: install the dev extra (pip install -e '.[dev]')"
    return None


@contextmanager
def chromium() -> Iterator[Any]:
    """A selenium Chrome driver on Debian's Chromium, quit at the end."""
    why = missing_browser()
    if why is not None:
        raise BenchError(why)
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    opts = Options()
    assert CHROMIUM is not None
    assert CHROMEDRIVER is not None
    opts.binary_location = CHROMIUM
    with tempfile.TemporaryDirectory(prefix="mrc-chromium-") as profile:
        for flag in (*FLAGS, f"--user-data-dir={profile}"):
            opts.add_argument(flag)
        driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
        try:
            yield driver
        finally:
            driver.quit()
