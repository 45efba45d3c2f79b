"""Linux gamepad (evdev) as tank sticks: pure axis mapping and event state, a thin device shell.

Two absolute axes (default ABS_Y, the left stick's vertical, and ABS_RY, the right's) drive
left and right; pushing a stick up (evdev's minimum) is forward, so the axes are inverted.
A deadzone around the centre reads as zero and the rest is rescaled so the output is
continuous. The deadman is held while any of the deadman buttons (default BTN_TL, BTN_TR,
the shoulder buttons) is down. `evdev` is imported only when a device is opened.
"""

from __future__ import annotations

import errno
import glob
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from services.stick.source import RELEASED, StickSample, StickSourceError

# Linux input event codes (linux/input-event-codes.h), so mapping needs no evdev import.
EV_KEY = 1
EV_ABS = 3
CODES: dict[str, int] = {
    "ABS_X": 0,
    "ABS_Y": 1,
    "ABS_Z": 2,
    "ABS_RX": 3,
    "ABS_RY": 4,
    "ABS_RZ": 5,
    "ABS_HAT0Y": 17,
    "BTN_SOUTH": 304,
    "BTN_A": 304,
    "BTN_EAST": 305,
    "BTN_B": 305,
    "BTN_NORTH": 307,
    "BTN_X": 307,
    "BTN_WEST": 308,
    "BTN_Y": 308,
    "BTN_TL": 310,
    "BTN_TR": 311,
    "BTN_TL2": 312,
    "BTN_TR2": 313,
}


class GamepadError(StickSourceError):
    """No gamepad, no matching gamepad, no permission to read it, or it went away."""


def code_of(name_or_code: str | int) -> int:
    """An event code from its name (`ABS_Y`, `BTN_TL`, ...) or number."""
    if isinstance(name_or_code, int):
        return name_or_code
    key = name_or_code.strip().upper()
    if key in CODES:
        return CODES[key]
    if key.isdigit():
        return int(key)
    try:
        from evdev import ecodes

        value = getattr(ecodes, key, None)
    except ImportError:
        value = None
    if isinstance(value, int):
        return value
    raise GamepadError(f"gamepad: unknown event code '{name_or_code}' (e.g. ABS_Y, BTN_TL)")


@dataclass(frozen=True)
class GamepadMapping:
    """Which axes and buttons drive the sticks, and how."""

    left_axis: int = CODES["ABS_Y"]
    right_axis: int = CODES["ABS_RY"]
    deadman_buttons: tuple[int, ...] = (CODES["BTN_TL"], CODES["BTN_TR"])
    deadzone: float = 0.08  # fraction of half the axis range that reads as zero
    invert: bool = True  # evdev's minimum is stick up; up is forward

    def __post_init__(self) -> None:
        if not 0.0 <= self.deadzone < 1.0:
            raise GamepadError(f"gamepad: deadzone {self.deadzone} is not in [0, 1)")
        if not self.deadman_buttons:
            raise GamepadError("gamepad: at least one deadman button is needed")


def axis_to_stick(raw: float, lo: float, hi: float, deadzone: float, invert: bool = True) -> float:
    """A raw axis value with range [lo, hi] as a stick deflection in [-1, 1].

    The centre is (lo + hi) / 2; |x| ≤ deadzone reads 0 and the rest is rescaled to reach ±1
    at the ends, so the mapping is continuous and monotone.
    """
    if hi <= lo or not math.isfinite(raw):
        return 0.0
    x = (2.0 * raw - (lo + hi)) / (hi - lo)
    x = min(1.0, max(-1.0, x))
    mag = abs(x)
    y = 0.0 if mag <= deadzone else math.copysign((mag - deadzone) / (1.0 - deadzone), x)
    return -y if invert else y


@dataclass
class GamepadState:
    """Pure event state: the latest axis values and the buttons held."""

    mapping: GamepadMapping
    ranges: dict[int, tuple[float, float]]  # axis code → (min, max) from absinfo
    axes: dict[int, float] = field(default_factory=dict)  # axis code → raw value
    held: set[int] = field(default_factory=set)

    def __post_init__(self) -> None:
        for code in (self.mapping.left_axis, self.mapping.right_axis):
            if code not in self.ranges:
                raise GamepadError(f"gamepad: no range (absinfo) for axis code {code}")
            lo, hi = self.ranges[code]
            self.axes.setdefault(code, (lo + hi) / 2.0)

    def apply(self, ev_type: int, code: int, value: int) -> None:
        """One input event (type, code, value)."""
        if ev_type == EV_ABS and code in self.ranges:
            self.axes[code] = float(value)
        elif ev_type == EV_KEY:
            if value:  # 1 = press, 2 = autorepeat
                self.held.add(code)
            else:
                self.held.discard(code)

    def sample(self) -> StickSample:
        m = self.mapping
        sticks = []
        for code in (m.left_axis, m.right_axis):
            lo, hi = self.ranges[code]
            sticks.append(axis_to_stick(self.axes[code], lo, hi, m.deadzone, m.invert))
        deadman = any(b in self.held for b in m.deadman_buttons)
        if not deadman:
            return RELEASED
        return StickSample(sticks[0], sticks[1], True)


def _has_controls(caps: dict[int, Any], mapping: GamepadMapping) -> bool:
    abs_codes = {c[0] if isinstance(c, tuple) else c for c in caps.get(EV_ABS, [])}
    keys = set(caps.get(EV_KEY, []))
    axes = {mapping.left_axis, mapping.right_axis} <= abs_codes
    return axes and any(b in keys for b in mapping.deadman_buttons)


def find_device(
    selector: str | None,
    mapping: GamepadMapping,
    list_devices: Callable[[], Sequence[str]] | None = None,
    open_device: Callable[[str], Any] | None = None,
    event_nodes: Callable[[], Iterable[str]] | None = None,
) -> Any:
    """Open the gamepad named by `selector`: a path (`/dev/input/event3`) or a name substring
    (case-insensitive); None takes the first device with both axes and a deadman button.

    The callables default to evdev's and exist so the choice can be tested without hardware.
    """
    if list_devices is None or open_device is None:
        try:
            import evdev
        except ImportError as exc:
            raise GamepadError(f"gamepad: the evdev package is not available ({exc})") from exc
        list_devices = list_devices or evdev.list_devices
        open_device = open_device or evdev.InputDevice
    nodes = sorted(event_nodes() if event_nodes else glob.glob("/dev/input/event*"))

    if selector and selector.startswith("/"):
        return _open(selector, open_device)

    paths = list(list_devices())  # evdev lists only the nodes this user may read
    if not paths:
        if nodes:
            raise GamepadError(
                f"gamepad: no permission to read {', '.join(nodes)}; add yourself to the "
                "'input' group (then log in again) or add a udev rule for the gamepad"
            )
        raise GamepadError("gamepad: no input devices found (is a gamepad plugged in?)")
    seen: list[str] = []
    for path in sorted(paths):
        dev = _open(path, open_device)
        name = str(getattr(dev, "name", ""))
        seen.append(f"{path} '{name}'")
        if selector:
            ok = selector.lower() in name.lower()
        else:
            ok = _has_controls(dev.capabilities(), mapping)
        if ok:
            return dev
        dev.close()
    want = f"named like '{selector}'" if selector else "with the configured axes and buttons"
    raise GamepadError(f"gamepad: no device {want}; found: {'; '.join(seen)}")


def _open(path: str, open_device: Callable[[str], Any]) -> Any:
    try:
        return open_device(path)
    except PermissionError as exc:
        raise GamepadError(
            f"gamepad: no permission to read {path}; add yourself to the 'input' group"
        ) from exc
    except FileNotFoundError as exc:
        raise GamepadError(f"gamepad: no such device {path}") from exc
    except OSError as exc:
        raise GamepadError(f"gamepad: cannot open {path}: {exc.strerror or exc}") from exc


class GamepadSource:
    """A `StickSource` over an evdev device; events are drained without blocking at each read.

    If the device disappears the source is finished (the node then publishes zero).
    """

    def __init__(
        self, selector: str | None = None, mapping: GamepadMapping | None = None, device: Any = None
    ) -> None:
        self.mapping = mapping or GamepadMapping()
        self.device = device if device is not None else find_device(selector, self.mapping)
        m = self.mapping
        ranges: dict[int, tuple[float, float]] = {}
        axes: dict[int, float] = {}
        for code in (m.left_axis, m.right_axis):
            info = self.device.absinfo(code)
            ranges[code] = (float(info.min), float(info.max))
            axes[code] = float(info.value)
        held = set(self.device.active_keys())
        self.state = GamepadState(m, ranges, axes, held)
        self._gone = False

    def read(self, t: float) -> StickSample:
        if self._gone:
            return RELEASED
        try:
            for ev in self.device.read():
                self.state.apply(ev.type, ev.code, ev.value)
        except BlockingIOError:
            pass  # no events since the last read
        except OSError as exc:
            if exc.errno != errno.ENODEV:
                raise GamepadError(f"gamepad: read failed: {exc.strerror or exc}") from exc
            self._gone = True  # unplugged
            return RELEASED
        return self.state.sample()

    def finished(self, t: float) -> bool:
        return self._gone

    def close(self) -> None:
        self.device.close()
