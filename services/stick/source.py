"""The protocol every stick source follows (script, keyboard, gamepad, synthetic operator)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from schemas.errors import MrcError


@dataclass(frozen=True)
class StickSample:
    """One reading of the two sticks: deflections in [-1, 1] and whether the deadman is held."""

    left: float
    right: float
    deadman: bool


RELEASED = StickSample(0.0, 0.0, False)  # what a source gives once it stops or lets go


@runtime_checkable
class StickSource(Protocol):
    """A source of stick samples, read by the stick node at its publishing rate.

    `t` is run time in s. After `finished(t)` is true the node publishes an explicit zero and
    stops reading; `close()` releases what the source holds (a device, the terminal).
    """

    def read(self, t: float) -> StickSample: ...

    def finished(self, t: float) -> bool: ...

    def close(self) -> None: ...


class StickSourceError(MrcError):
    """A stick source that cannot be opened or read."""


def clamp_stick(x: float) -> float:
    """`x` limited to [-1, 1]; a non-finite value reads as 0 (a broken input never drives)."""
    if not math.isfinite(x):
        return 0.0
    return min(1.0, max(-1.0, x))
