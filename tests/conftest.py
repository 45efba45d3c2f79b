"""Fixtures shared by every tier."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from schemas.config import Config, load_config
from tests.support.procs import Proc, start_router


@pytest.fixture(scope="module")
def cfg() -> Config:
    """The default configuration."""
    return load_config(None)


@pytest.fixture
def router() -> Iterator[tuple[Proc, str]]:
    """A real `mrc router` subprocess on a free port; always stopped afterwards."""
    proc, endpoint = start_router()
    try:
        yield proc, endpoint
    finally:
        proc.stop()
        proc.kill()


@pytest.fixture(scope="module")
def endpoint() -> Iterator[str]:
    """One router for a module's tests (each test uses its own robot ids); its endpoint."""
    proc, ep = start_router()
    try:
        yield ep
    finally:
        proc.stop()
        proc.kill()
