"""Stick scripts: both formats, linear vs hold, end of script, errors naming file, row, field."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from schemas.errors import ConfigError
from services.stick.script import ScriptError, load_script
from services.stick.source import RELEASED, StickSample, StickSource


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


CSV = """# a ramp up, a turn, a stop
t,left,right,deadman
0,0,0,1
1,0.5,0.5,1
2,0.5,-0.5,true
3,0,0,0
"""


def test_csv_interpolates_linearly_by_default(tmp_path: Path) -> None:
    s = load_script(write(tmp_path, "s.csv", CSV))
    assert isinstance(s, StickSource)
    assert s.interpolate == "linear"
    assert s.read(0.5) == StickSample(0.25, 0.25, True)
    r = s.read(1.25)
    assert r.left == pytest.approx(0.5)
    assert r.right == pytest.approx(0.25)
    assert s.read(2.5).deadman is True  # deadman is held from the previous point
    assert s.read(3.0) == StickSample(0.0, 0.0, False)


def test_csv_hold_directive_holds_values(tmp_path: Path) -> None:
    s = load_script(write(tmp_path, "s.csv", "# interpolate: hold\n" + CSV))
    assert s.interpolate == "hold"
    assert s.read(0.99) == StickSample(0.0, 0.0, True)
    assert s.read(1.0) == StickSample(0.5, 0.5, True)
    assert s.read(2.7) == StickSample(0.5, -0.5, True)


def test_script_is_released_outside_its_points_and_finished_after_the_last(
    tmp_path: Path,
) -> None:
    s = load_script(write(tmp_path, "s.csv", "t,left,right\n0.5,0.2,0.2\n2,0.2,0.2\n"))
    assert s.read(0.0) == RELEASED
    assert s.read(1.0) == StickSample(0.2, 0.2, True)  # deadman defaults to true
    assert not s.finished(2.0)
    assert s.finished(2.01)
    assert s.read(2.01) == RELEASED


def test_json_object_with_points_and_hold(tmp_path: Path) -> None:
    data = {"interpolate": "hold", "points": [[0, 0.1, 0.2], [1, -0.3, 0.4, False], [2, 0, 0]]}
    s = load_script(write(tmp_path, "s.json", json.dumps(data)))
    assert s.read(0.5) == StickSample(0.1, 0.2, True)
    assert s.read(1.5) == StickSample(-0.3, 0.4, False)


def test_json_list_of_objects_interpolates(tmp_path: Path) -> None:
    data = [
        {"t": 0, "left": 0, "right": 0},
        {"t": 2, "left": 1, "right": -1, "deadman": True},
    ]
    s = load_script(write(tmp_path, "s.json", json.dumps(data)))
    assert s.interpolate == "linear"
    assert s.read(1.5) == StickSample(0.75, -0.75, True)
    assert s.end == 2.0


@pytest.mark.parametrize(
    ("text", "row", "field", "why"),
    [
        ("t,left,right\n0,0,0\n1,1.5,0\n", "line 3", "left", "outside [-1, 1]"),
        ("t,left,right\n0,0,0\n1,0,-2\n", "line 3", "right", "outside [-1, 1]"),
        ("t,left,right\n0,0,0\n1,nan,0\n", "line 3", "left", "not finite"),
        ("t,left,right\n0,0,inf\n", "line 2", "right", "not finite"),
        ("t,left,right\n0,0,0\n# note\n0,0.1,0\n", "line 4", "t", "does not increase"),
        ("t,left,right\n1,0,0\n0.5,0,0\n", "line 3", "t", "does not increase"),
        ("t,left,right\n-1,0,0\n", "line 2", "t", "negative"),
        ("t,left,right\n0,abc,0\n", "line 2", "left", "expected a number"),
        ("t,left,right,deadman\n0,0,0,maybe\n", "line 2", "deadman", "true/false"),
        ("t,left,right\n0,0\n", "line 2", "<row>", "expected 3 values"),
        ("time,l,r\n0,0,0\n", "line 1", "<header>", "t,left,right"),
        ("# interpolate: cubic\nt,left,right\n0,0,0\n", "line 1", "interpolate", "cubic"),
        ("t,left,right\n", "", "points", "no points"),
    ],
)
def test_csv_errors_name_file_row_and_field(
    tmp_path: Path, text: str, row: str, field: str, why: str
) -> None:
    p = write(tmp_path, "bad.csv", text)
    with pytest.raises(ScriptError) as info:
        load_script(p)
    err = info.value
    assert isinstance(err, ConfigError)
    assert err.path == str(p)
    assert err.row == row
    assert err.field == field
    assert why in err.reason
    msg = str(err)
    assert str(p) in msg
    assert row in msg
    assert f"'{field}'" in msg


@pytest.mark.parametrize(
    ("data", "row", "field", "why"),
    [
        ({"points": [[0, 0, 0], [1, 0, 1.01]]}, "points[1]", "right", "outside [-1, 1]"),
        ({"points": [[0, 0, 0], [0, 0, 0]]}, "points[1]", "t", "does not increase"),
        ({"points": [[0, 0]]}, "points[0]", "<row>", "expected [t, left, right"),
        ({"points": [[0, True, 0]]}, "points[0]", "left", "expected a number"),
        ({"interpolate": "spline", "points": []}, "", "interpolate", "spline"),
        ({"points": [], "speed": 2}, "", "speed", "unknown key"),
        ({"points": {}}, "", "points", "expected a list"),
        ([{"t": 0, "left": 0}], "[0]", "right", "missing"),
        ([{"t": 0, "left": 0, "right": 0, "turbo": 1}], "[0]", "turbo", "unknown field"),
        ([{"t": 0, "left": 0, "right": 0, "deadman": "x"}], "[0]", "deadman", "true/false"),
        ([3], "[0]", "<row>", "a list or an object"),
        ([], "", "points", "no points"),
    ],
)
def test_json_errors_name_file_row_and_field(
    tmp_path: Path, data: object, row: str, field: str, why: str
) -> None:
    p = write(tmp_path, "bad.json", json.dumps(data))
    with pytest.raises(ScriptError) as info:
        load_script(p)
    err = info.value
    assert (err.path, err.row, err.field) == (str(p), row, field)
    assert why in err.reason
    assert str(p) in str(err)


def test_json_syntax_error_names_the_line(tmp_path: Path) -> None:
    p = write(tmp_path, "bad.json", '{"points": [\n  [0, 0, 0],\n  [1, 0 0]\n]}')
    with pytest.raises(ScriptError) as info:
        load_script(p)
    assert (info.value.row, info.value.field) == ("line 3", "<syntax>")


def test_unreadable_or_unknown_files_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ScriptError, match="cannot read"):
        load_script(tmp_path / "missing.csv")
    with pytest.raises(ScriptError, match=r"unknown format '\.txt'"):
        load_script(write(tmp_path, "s.txt", "t,left,right\n"))
