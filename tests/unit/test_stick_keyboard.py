"""The keyboard's key → stick state machine and the terminal byte decoder."""

from __future__ import annotations

import pytest

from services.stick.keyboard import KeyboardMachine, KeyboardParams, decode_keys
from services.stick.source import StickSample


def armed(step: float = 0.1) -> KeyboardMachine:
    m = KeyboardMachine(KeyboardParams(step=step))
    m.press("enter", 0.0)
    return m


def test_toggle_mode_is_released_until_armed() -> None:
    m = KeyboardMachine()
    m.press("w", 0.0)
    assert m.sample(0.1) == StickSample(0.0, 0.0, False)
    m.press("enter", 0.2)
    assert m.sample(0.3) == StickSample(0.1, 0.1, True)  # the w press was kept


def test_tank_keys_move_each_stick_and_both() -> None:
    m = armed()
    for key in "qqq":
        m.press(key, 0.1)
    m.press("d", 0.2)
    assert m.sample(0.3) == StickSample(0.3, -0.1, True)
    m.press("w", 0.4)
    m.press("s", 0.5)
    m.press("s", 0.6)
    assert m.sample(0.7) == StickSample(0.2, -0.2, True)
    m.press("e", 0.8)
    m.press("a", 0.9)
    assert m.sample(1.0) == StickSample(0.1, -0.1, True)


def test_arrows_drive_and_turn_on_the_spot() -> None:
    m = armed(step=0.25)
    m.press("up", 0.0)
    m.press("left", 0.1)
    assert m.sample(0.2) == StickSample(0.0, 0.5, True)
    m.press("right", 0.3)
    m.press("right", 0.4)
    m.press("down", 0.5)
    assert m.sample(0.6) == StickSample(0.25, -0.25, True)


def test_sticks_saturate_at_full_deflection_exactly() -> None:
    m = armed()
    for _ in range(14):
        m.press("w", 0.0)
    assert m.sample(0.1) == StickSample(1.0, 1.0, True)
    for _ in range(25):
        m.press("a", 0.2)
    assert m.sample(0.3) == StickSample(-1.0, 1.0, True)


def test_space_stops_and_disarming_zeroes() -> None:
    m = armed()
    m.press("w", 0.0)
    m.press("space", 0.1)
    assert m.sample(0.2) == StickSample(0.0, 0.0, True)
    m.press("w", 0.3)
    m.press("enter", 0.4)  # disarm
    assert m.sample(0.5) == StickSample(0.0, 0.0, False)
    m.press("enter", 0.6)  # re-arm: starts from rest, not the old speed
    assert m.sample(0.7) == StickSample(0.0, 0.0, True)


def test_escape_quits_and_releases_for_good() -> None:
    m = armed()
    m.press("w", 0.0)
    m.press("esc", 0.1)
    assert m.quit
    m.press("enter", 0.2)
    m.press("w", 0.3)
    assert m.sample(0.4) == StickSample(0.0, 0.0, False)


def test_unknown_keys_do_nothing() -> None:
    m = armed()
    m.press("z", 0.0)
    m.press("7", 0.0)
    assert m.sample(0.1) == StickSample(0.0, 0.0, True)


def test_hold_mode_deadman_lapses_without_keys_and_zeroes() -> None:
    m = KeyboardMachine(KeyboardParams(mode="hold", hold_timeout=0.5))
    assert m.sample(0.0).deadman is False
    m.press("w", 1.0)
    m.press("w", 1.03)  # autorepeat
    assert m.sample(1.5) == StickSample(0.2, 0.2, True)
    assert m.sample(1.54) == StickSample(0.0, 0.0, False)  # 0.51 s without a key
    m.press("q", 2.0)  # holding again starts from rest
    assert m.sample(2.1) == StickSample(0.1, 0.0, True)
    m.press("enter", 2.2)  # no toggle in hold mode; it only counts as a key
    assert m.sample(2.3) == StickSample(0.1, 0.0, True)


@pytest.mark.parametrize(
    ("data", "keys"),
    [
        (b"qQ w", ["q", "q", "space", "w"]),
        (b"\x1b[A\x1b[B\x1b[C\x1b[D", ["up", "down", "right", "left"]),
        (b"\r\n", ["enter", "enter"]),
        (b"\x1b", ["esc"]),
        (b"\x1bOPa", ["a"]),  # an F-key sequence is skipped
        (b"1\x7f", []),
    ],
)
def test_decode_terminal_bytes(data: bytes, keys: list[str]) -> None:
    assert decode_keys(data) == keys


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="step"):
        KeyboardParams(step=0.0)
    with pytest.raises(ValueError, match="hold_timeout"):
        KeyboardParams(hold_timeout=-1.0)
