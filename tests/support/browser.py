"""Debian's headless Chromium under ChromeDriver (selenium), for tests of the console page.

`make test` installs the packages (chromium, chromium-driver) where they are missing; a test
is skipped, saying why, only where neither can be had.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest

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


def need_browser() -> None:
    if CHROMIUM is None or CHROMEDRIVER is None:
        pytest.skip(
            "no headless browser: Debian's chromium and chromium-driver are not installed "
            "(make test installs them with apt-get where it can)"
        )


@contextmanager
def chromium() -> Iterator[Any]:
    """A selenium Chrome driver on Debian's Chromium, quit at the end."""
    need_browser()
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
