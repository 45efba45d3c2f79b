"""Fixtures shared by every tier."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.support.procs import Proc, start_router


@pytest.fixture
def router() -> Iterator[tuple[Proc, str]]:
    """A real `mrc router` subprocess on a free port; always stopped afterwards."""
    proc, endpoint = start_router()
    try:
        yield proc, endpoint
    finally:
        proc.stop()
        proc.kill()
