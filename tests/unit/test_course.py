"""Courses: shipped ones load, bad files are refused with the reason and the field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from schemas.course import SHIPPED, load_course, point_segment_distance
from schemas.errors import CourseError

GOOD = {
    "name": "box",
    "walls": [[[0, -1], [5, -1]], [[0, 1], [5, 1]]],
    "start": {"x": 1.0, "y": 0.0, "phi": 0.0},
    "goal": [[4, -1], [4, 1]],
    "centreline": [[1, 0], [5, 0]],
    "time_limit": 20,
}


def write(tmp_path: Path, data: object, name: str = "c.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_courses_load(name: str) -> None:
    c = load_course(name)
    assert c.name == name
    assert c.segments.shape[1:] == (2, 2)
    assert c.clearance(c.start.x, c.start.y, 0.11) > 0.1


def test_corridor_is_about_0_7_m_wide() -> None:
    c = load_course("corridor")
    # Along the first straight the body circle sees both walls at 0.35 m.
    assert c.clearance(1.0, 0.0, 0.0) == pytest.approx(0.35)


def test_good_file(tmp_path: Path) -> None:
    c = load_course(write(tmp_path, GOOD))
    assert c.time_limit == 20
    assert c.clearance(1.0, 0.0, 0.11) == pytest.approx(0.89)


def test_point_segment_distance() -> None:
    segs = np.array([[[0.0, 0.0], [2.0, 0.0]], [[3.0, 3.0], [3.0, 4.0]]])
    d = point_segment_distance(np.array([1.0, 1.0]), segs)
    np.testing.assert_allclose(d, [1.0, np.hypot(2.0, 2.0)])


@pytest.mark.parametrize(
    ("change", "field", "reason"),
    [
        ({"goal": None}, "goal", ""),
        ("no-goal", "goal", "required"),
        ({"walls": [[[0, -1], [0, -1], [5, -1]]]}, "walls.0", "zero length"),
        ({"walls": [[[0, -1], [".nan", -1]]]}, "walls.0.1.0", "finite"),
        ({"start": {"x": 1.0, "y": 0.95}}, "start", "inside a wall"),
        ({"obstacles": [[[0.5, -0.5], [1.5, -0.5], [1.5, 0.5], [0.5, 0.5]]]}, "start", "inside"),
        ({"goal": [[4, 0], [4, 0]]}, "goal", "zero length"),
        ({"time_limit": -1}, "time_limit", "greater than 0"),
        ({"walls": []}, "walls", "at least 1"),
        ({"surprise": 1}, "surprise", "Extra inputs"),
    ],
)
def test_bad_courses_refused(tmp_path: Path, change: object, field: str, reason: str) -> None:
    data = dict(GOOD)
    if change == "no-goal":
        del data["goal"]
    else:
        assert isinstance(change, dict)
        data.update(change)
    text = yaml.safe_dump(data).replace("'.nan'", ".nan")
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(CourseError) as err:
        load_course(p)
    assert err.value.field == field
    assert reason in err.value.reason
    assert str(p) in str(err.value)


def test_missing_course_names_shipped() -> None:
    with pytest.raises(CourseError, match="corridor"):
        load_course("no-such-course")
