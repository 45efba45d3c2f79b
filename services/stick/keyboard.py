"""Tank driving from terminal keys: a pure key → stick state machine and a termios reader.

Keys (each press moves a stick by `step`; sticks stay where they were put, like a throttle):
    q / a   left stick up / down          e / d   right stick up / down
    w / s   both sticks up / down         arrows  up/down = both, left/right = turn on the spot
    space   stop (both sticks to zero)    enter   arm / disarm the deadman (toggle mode)
    esc     quit (the node then publishes zero)
Deadman, `mode="toggle"` (default): off until Enter arms it; Enter again (or esc) disarms
and zeroes the sticks, so re-arming never jumps back to the old speed. `mode="hold"`: on
while keys keep arriving (a held key's autorepeat counts), off and zeroed once no key has
come for `hold_timeout` s; terminals report no key releases, so this is the only way.
"""

from __future__ import annotations

import atexit
import os
import select
import sys
import termios
from dataclasses import dataclass, field
from typing import Literal

from services.stick.source import StickSample, StickSourceError

Mode = Literal["toggle", "hold"]

KEY_HELP = (
    "q/a left +/-, e/d right +/-, w/s both +/-, arrows drive/turn, space stop, "
    "enter arm/disarm, esc quit"
)

# (left, right) change per press, in units of `step`.
_MOVES: dict[str, tuple[int, int]] = {
    "q": (1, 0),
    "a": (-1, 0),
    "e": (0, 1),
    "d": (0, -1),
    "w": (1, 1),
    "s": (-1, -1),
    "up": (1, 1),
    "down": (-1, -1),
    "left": (-1, 1),
    "right": (1, -1),
}


@dataclass(frozen=True)
class KeyboardParams:
    """Settings of the key machine."""

    step: float = 0.1  # stick deflection per key press
    mode: Mode = "toggle"
    hold_timeout: float = 0.6  # s: hold mode; longer than the usual autorepeat delay (~0.5 s)

    def __post_init__(self) -> None:
        if not 0.0 < self.step <= 1.0:
            raise ValueError(f"step {self.step} is not in (0, 1]")
        if self.hold_timeout <= 0.0:
            raise ValueError(f"hold_timeout {self.hold_timeout} must be positive")


@dataclass
class KeyboardMachine:
    """Pure state machine: keys (with run time, s) in, stick samples out."""

    params: KeyboardParams = field(default_factory=KeyboardParams)
    left: float = 0.0
    right: float = 0.0
    armed: bool = False
    quit: bool = False
    last_key: float = float("-inf")  # s, time of the latest key (hold mode)

    def press(self, key: str, t: float) -> None:
        """Apply one key (a character, or 'space', 'enter', 'esc', 'up', 'down', ...)."""
        if self.quit:
            return
        if self.params.mode == "hold" and not self._held(t):
            self._zero()  # the deadman lapsed: start again from rest
        self.last_key = t
        if key == "esc":
            self.quit = True
            self.armed = False
            self._zero()
        elif key == "space":
            self._zero()
        elif key == "enter":
            if self.params.mode == "toggle":
                self.armed = not self.armed
                if not self.armed:
                    self._zero()
        elif key.lower() in _MOVES:
            dl, dr = _MOVES[key.lower()]
            self.left = _snap(self.left + dl * self.params.step)
            self.right = _snap(self.right + dr * self.params.step)

    def sample(self, t: float) -> StickSample:
        """The sticks at run time `t`, s."""
        deadman = self.armed if self.params.mode == "toggle" else self._held(t)
        if self.quit or not deadman:
            if self.params.mode == "hold" and not self.quit:
                self._zero()
            return StickSample(0.0, 0.0, False)
        return StickSample(self.left, self.right, True)

    def _held(self, t: float) -> bool:
        return t - self.last_key <= self.params.hold_timeout

    def _zero(self) -> None:
        self.left = 0.0
        self.right = 0.0


def _snap(x: float) -> float:
    # Round to 1e-9 so ten presses of 0.1 land exactly on 1.0, then clamp.
    return min(1.0, max(-1.0, round(x, 9)))


_ESCAPES = {b"[A": "up", b"[B": "down", b"[C": "right", b"[D": "left"}


def decode_keys(data: bytes) -> list[str]:
    """Terminal bytes to key names (arrow escape sequences, space, enter, esc, characters)."""
    keys: list[str] = []
    i = 0
    while i < len(data):
        b = data[i : i + 1]
        if b == b"\x1b":
            seq = data[i + 1 : i + 3]
            if seq in _ESCAPES:
                keys.append(_ESCAPES[seq])
                i += 3
                continue
            if seq[:1] in (b"[", b"O") and len(seq) == 2:
                i += 3  # another escape sequence (F-keys, ...): ignore it
                continue
            keys.append("esc")
        elif b == b" ":
            keys.append("space")
        elif b in (b"\r", b"\n"):
            keys.append("enter")
        elif b.isalpha():
            keys.append(b.decode("ascii").lower())
        i += 1
    return keys


class KeyboardError(StickSourceError):
    """The keyboard source cannot read keys (no terminal)."""


class TerminalKeys:
    """Reads keys from the controlling terminal without echo or line buffering.

    Ctrl-C still raises SIGINT (ISIG stays on). The terminal's settings are restored by
    `close()`, and by an atexit hook should the process end without it.
    """

    def __init__(self) -> None:
        if sys.stdin.isatty():
            self._fd = sys.stdin.fileno()
            self._own = False
        else:
            try:
                self._fd = os.open("/dev/tty", os.O_RDONLY | os.O_NOCTTY)
            except OSError as exc:
                raise KeyboardError(
                    f"keyboard: no terminal to read keys from ({exc.strerror or exc}); "
                    "run `mrc stick --source keyboard` in an interactive terminal"
                ) from exc
            self._own = True
        self._saved = termios.tcgetattr(self._fd)
        mode = termios.tcgetattr(self._fd)
        mode[3] &= ~(termios.ICANON | termios.ECHO)  # lflag: no line buffering, no echo
        mode[6][termios.VMIN] = 0
        mode[6][termios.VTIME] = 0
        termios.tcsetattr(self._fd, termios.TCSAFLUSH, mode)
        self._closed = False
        atexit.register(self.close)

    def poll(self) -> list[str]:
        """Keys typed since the last poll; never blocks."""
        if self._closed:
            return []
        data = b""
        while select.select([self._fd], [], [], 0.0)[0]:
            chunk = os.read(self._fd, 64)
            if not chunk:
                break
            data += chunk
        return decode_keys(data)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        termios.tcsetattr(self._fd, termios.TCSAFLUSH, self._saved)
        if self._own:
            os.close(self._fd)
        atexit.unregister(self.close)


class KeyboardSource:
    """A `StickSource` over the terminal: polls keys at every read."""

    def __init__(self, params: KeyboardParams | None = None) -> None:
        self.machine = KeyboardMachine(params or KeyboardParams())
        self._keys = TerminalKeys()

    def read(self, t: float) -> StickSample:
        for key in self._keys.poll():
            self.machine.press(key, t)
        return self.machine.sample(t)

    def finished(self, t: float) -> bool:
        return self.machine.quit

    def close(self) -> None:
        self._keys.close()
