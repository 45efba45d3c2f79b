"""The headless browser for tests of the console page; skipped, saying why, only where no
browser can be had at all (`make test` installs Debian's chromium and chromium-driver)."""

from __future__ import annotations

import pytest

from services.bench.browser import chromium, missing_browser

__all__ = ["chromium", "need_browser"]


def need_browser() -> None:
    why = missing_browser()
    if why is not None:
        pytest.skip(why)
