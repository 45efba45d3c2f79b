"""Short courses for benchmarks: the corridor with an earlier goal line or time limit, so a
trial ends in seconds yet still ends the way a study's does (goal crossing, interpolated)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from schemas.course import course_path, load_course_text


def sprint_text(goal_x: float = 2.0, time_limit: float = 20.0) -> str:
    """The corridor's first straight as a course: goal line across it at `goal_x` (m)."""
    data: dict[str, Any] = yaml.safe_load(course_path("corridor").read_text(encoding="utf-8"))
    data["name"] = "sprint"
    data["description"] = f"corridor's first straight, goal line at x = {goal_x:g} m (bench)"
    data["goal"] = [[goal_x, -0.35], [goal_x, 0.35]]
    data["time_limit"] = time_limit
    text = yaml.safe_dump(data, sort_keys=False)
    load_course_text(text, "bench sprint course")  # refuse a broken course here, not later
    return text


def write_sprint(directory: Path, goal_x: float = 2.0, time_limit: float = 20.0) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "sprint.yaml"
    path.write_text(sprint_text(goal_x, time_limit), encoding="utf-8")
    return path
