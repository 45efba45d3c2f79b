"""Who drives a robot from the console: the first page to connect; the others watch.

Pure: the caller passes the time. A driver silent for longer than the stick timeout reads as
released (sticks zero, deadman off), never as its last value: a page that froze, lost its
link or went to the background must not keep the robot driving.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from services.stick.source import RELEASED, StickSample, clamp_stick


class StickInputError(ValueError):
    """A page's stick message that cannot be read; it is ignored, never driven on."""


def parse_sticks(msg: Mapping[str, object]) -> StickSample:
    """A stick sample from a page's JSON message {left, right, deadman}.

    Raises StickInputError naming the field at fault; a value outside [-1, 1] is clamped.
    """
    values: list[float] = []
    for name in ("left", "right"):
        v = msg.get(name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise StickInputError(f"field {name!r}: a finite number is needed, got {v!r}")
        values.append(clamp_stick(float(v)))
    deadman = msg.get("deadman")
    if not isinstance(deadman, bool):
        raise StickInputError(f"field 'deadman': true or false is needed, got {deadman!r}")
    return StickSample(values[0], values[1], deadman)


@dataclass
class Seat:
    """The pages connected to one robot's console, in the order they came."""

    timeout: float  # s: a driver silent this long reads as released
    _pages: list[str] = field(default_factory=list)
    _last: tuple[StickSample, float] | None = None  # the driver's newest sample, and when

    @property
    def driver(self) -> str | None:
        """The page that drives now (the longest connected), or None."""
        return self._pages[0] if self._pages else None

    @property
    def pages(self) -> int:
        return len(self._pages)

    def join(self, page: str) -> bool:
        """A page connects; True when it drives at once (no one else does)."""
        if page not in self._pages:
            self._pages.append(page)
        return self.driver == page

    def leave(self, page: str) -> None:
        """A page goes; if it drove, its sticks are let go and the next page drives."""
        if page not in self._pages:
            return
        if self.driver == page:
            self._last = None
        self._pages.remove(page)

    def feed(self, page: str, sample: StickSample, now: float) -> bool:
        """A page's sticks at `now`; taken only from the driver (True), else ignored."""
        if page != self.driver:
            return False
        self._last = (sample, now)
        return True

    def release(self, page: str) -> None:
        """The driver lets go at once (a hidden tab, Space): zero until it sends again."""
        if page == self.driver:
            self._last = None

    def sample(self, now: float) -> StickSample:
        """What the sticks read at `now`: the driver's newest sample while it is fresh."""
        if self._last is None:
            return RELEASED
        s, at = self._last
        if now - at > self.timeout:
            return RELEASED
        return s
