"""Gamepad: axis mapping and deadzone, event state, device choice and its errors (no hardware)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from services.stick.gamepad import (
    CODES,
    EV_ABS,
    EV_KEY,
    GamepadError,
    GamepadMapping,
    GamepadSource,
    GamepadState,
    axis_to_stick,
    code_of,
    find_device,
)
from services.stick.source import RELEASED, StickSample, StickSource

ABS_Y, ABS_RY, BTN_TL, BTN_TR = CODES["ABS_Y"], CODES["ABS_RY"], CODES["BTN_TL"], CODES["BTN_TR"]


@pytest.mark.parametrize(
    ("raw", "lo", "hi", "want"),
    [
        (-32768, -32768, 32767, 1.0),  # stick fully up = forward
        (32767, -32768, 32767, -1.0),
        (0, 0, 255, 1.0),  # an unsigned axis
        (255, 0, 255, -1.0),
        (127.5, 0, 255, 0.0),
        (64, 0, 256, (0.5 - 0.1) / 0.9),  # half way up, past a 0.1 deadzone
    ],
)
def test_axis_maps_to_stick_inverted(raw: float, lo: float, hi: float, want: float) -> None:
    assert axis_to_stick(raw, lo, hi, 0.1) == pytest.approx(want)


def test_deadzone_reads_zero_and_the_rest_is_rescaled() -> None:
    lo, hi, dz = -100, 100, 0.2
    assert axis_to_stick(-20, lo, hi, dz) == 0.0
    assert axis_to_stick(19, lo, hi, dz) == 0.0
    assert axis_to_stick(-60, lo, hi, dz) == pytest.approx(0.5)
    assert axis_to_stick(60, lo, hi, dz, invert=False) == pytest.approx(0.5)
    assert axis_to_stick(-21, lo, hi, dz) == pytest.approx(0.01 / 0.8)  # continuous at the edge


@given(raw=st.floats(-1e6, 1e6), dz=st.floats(0.0, 0.95))
def test_mapping_is_bounded_and_monotone(raw: float, dz: float) -> None:
    y = axis_to_stick(raw, -512, 511, dz)
    assert -1.0 <= y <= 1.0
    assert axis_to_stick(raw + 10, -512, 511, dz) <= y  # more down is never more forward


def test_degenerate_inputs_read_zero() -> None:
    assert axis_to_stick(5, 10, 10, 0.1) == 0.0
    assert axis_to_stick(float("nan"), -1, 1, 0.1) == 0.0


def test_codes_by_name_or_number() -> None:
    assert code_of("abs_y") == 1
    assert code_of("BTN_TR") == 311
    assert code_of(17) == 17
    assert code_of("4") == 4
    with pytest.raises(GamepadError, match="unknown event code 'ABS_NOPE'"):
        code_of("ABS_NOPE")


def test_mapping_refuses_bad_settings() -> None:
    with pytest.raises(GamepadError, match="deadzone"):
        GamepadMapping(deadzone=1.0)
    with pytest.raises(GamepadError, match="deadman"):
        GamepadMapping(deadman_buttons=())


RANGES = {ABS_Y: (-32768.0, 32767.0), ABS_RY: (-32768.0, 32767.0)}


def test_state_follows_events_and_needs_the_deadman() -> None:
    st_ = GamepadState(GamepadMapping(), dict(RANGES))
    st_.apply(EV_ABS, ABS_Y, -32768)
    st_.apply(EV_ABS, ABS_RY, 16384)
    assert st_.sample() == RELEASED  # no deadman button held
    st_.apply(EV_KEY, BTN_TR, 1)
    s = st_.sample()
    assert s.deadman
    assert s.left == pytest.approx(1.0)
    assert s.right == pytest.approx(-(0.5 - 0.08) / 0.92, abs=1e-4)
    st_.apply(EV_KEY, BTN_TR, 2)  # autorepeat keeps it held
    st_.apply(EV_KEY, BTN_TL, 1)
    st_.apply(EV_KEY, BTN_TR, 0)
    assert st_.sample().deadman  # the other shoulder is still down
    st_.apply(EV_KEY, BTN_TL, 0)
    assert st_.sample() == RELEASED


def test_state_starts_centred_and_ignores_other_axes() -> None:
    st_ = GamepadState(GamepadMapping(), dict(RANGES), held={BTN_TL})
    st_.apply(EV_ABS, CODES["ABS_X"], 30000)
    assert st_.sample() == StickSample(0.0, 0.0, True)


def test_state_needs_a_range_for_each_axis() -> None:
    with pytest.raises(GamepadError, match="axis code 4"):
        GamepadState(GamepadMapping(), {ABS_Y: (0.0, 255.0)})


# --- device choice and the source, with fake devices ----------------------------------


@dataclass
class AbsInfo:
    value: int
    min: int
    max: int


@dataclass
class Event:
    type: int
    code: int
    value: int


@dataclass
class FakeDevice:
    path: str
    name: str
    axes: tuple[int, ...] = (ABS_Y, ABS_RY)
    keys: tuple[int, ...] = (BTN_TL, BTN_TR)
    events: list[list[Event]] = field(default_factory=list)
    closed: bool = False
    gone: bool = False

    def capabilities(self) -> dict[int, Any]:
        return {EV_ABS: [(a, AbsInfo(0, -100, 100)) for a in self.axes], EV_KEY: list(self.keys)}

    def absinfo(self, code: int) -> AbsInfo:
        return AbsInfo(0, -100, 100)

    def active_keys(self) -> list[int]:
        return []

    def read(self) -> list[Event]:
        if self.gone:
            raise OSError(19, "No such device")
        if not self.events:
            raise BlockingIOError
        return self.events.pop(0)

    def close(self) -> None:
        self.closed = True


def fakes(devs: Sequence[FakeDevice]) -> dict[str, Any]:
    by_path = {d.path: d for d in devs}
    return {
        "list_devices": lambda: list(by_path),
        "open_device": lambda p: by_path[p],
        "event_nodes": lambda: list(by_path),
    }


PAD = FakeDevice("/dev/input/event5", "Logitech Gamepad F310")
KBD = FakeDevice("/dev/input/event2", "AT Keyboard", axes=(), keys=(30, 31))


def test_find_by_name_substring_or_first_usable() -> None:
    assert find_device("f310", GamepadMapping(), **fakes([KBD, PAD])) is PAD
    assert find_device(None, GamepadMapping(), **fakes([KBD, PAD])) is PAD
    assert KBD.closed  # looked at and put back


def test_no_matching_device_lists_what_was_found() -> None:
    with pytest.raises(GamepadError, match=r"no device named like 'xbox'.*event2 'AT Keyboard'"):
        find_device("xbox", GamepadMapping(), **fakes([KBD]))
    with pytest.raises(GamepadError, match="with the configured axes"):
        find_device(None, GamepadMapping(), **fakes([KBD]))


def test_no_devices_at_all() -> None:
    with pytest.raises(GamepadError, match="no input devices found"):
        find_device(None, GamepadMapping(), list_devices=list, open_device=print,
                    event_nodes=list)  # fmt: skip


def test_nodes_present_but_unreadable_is_a_permission_error() -> None:
    with pytest.raises(GamepadError, match=r"no permission.*'input' group"):
        find_device(None, GamepadMapping(), list_devices=list, open_device=print,
                    event_nodes=lambda: ["/dev/input/event0"])  # fmt: skip


def test_path_open_errors_are_explained() -> None:
    def denied(path: str) -> Any:
        raise PermissionError(13, "Permission denied")

    def missing(path: str) -> Any:
        raise FileNotFoundError(2, "No such file")

    m = GamepadMapping()
    with pytest.raises(GamepadError, match="no permission to read /dev/input/event9"):
        find_device("/dev/input/event9", m, list_devices=list, open_device=denied)
    with pytest.raises(GamepadError, match="no such device /dev/input/event9"):
        find_device("/dev/input/event9", m, list_devices=list, open_device=missing)


def test_source_drains_events_and_finishes_when_unplugged() -> None:
    dev = FakeDevice("/dev/input/event7", "pad")
    src = GamepadSource(device=dev)
    assert isinstance(src, StickSource)
    assert src.read(0.0) == RELEASED  # no events yet, no deadman
    dev.events.append([Event(EV_KEY, BTN_TL, 1), Event(EV_ABS, ABS_Y, -100),
                       Event(EV_ABS, ABS_RY, -100)])  # fmt: skip
    assert src.read(0.01) == StickSample(1.0, 1.0, True)
    assert src.read(0.02) == StickSample(1.0, 1.0, True)  # nothing new: state kept
    dev.gone = True
    assert src.read(0.03) == RELEASED
    assert src.finished(0.03)
    src.close()
    assert dev.closed
