"""Courses: walls, obstacles, start pose, goal line, centreline and time limit; loaders."""

from __future__ import annotations

import itertools
import math
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from schemas.config import read_table
from schemas.errors import ConfigError, CourseError
from schemas.shipped import SHIPPED

Finite = Annotated[float, Field(allow_inf_nan=False)]
Point = tuple[Finite, Finite]
MIN_SEGMENT = 1e-6  # m: shorter wall segments are refused as zero-length


class Pose(BaseModel):
    """A planar pose: x, y in m, phi in rad (0 = +x, CCW positive)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    x: Finite
    y: Finite
    phi: Finite = 0.0


class Course(BaseModel):
    """A course in the world frame (m).

    walls: open polylines (two points or more); obstacles: closed polygons (three or more);
    goal: the segment whose crossing ends a trial; centreline: the path a driver aims along,
    from the start to past the goal; time_limit: s after which a trial does not finish.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    name: str
    description: str = ""
    walls: list[Annotated[list[Point], Field(min_length=2)]] = Field(min_length=1)
    obstacles: list[Annotated[list[Point], Field(min_length=3)]] = []
    start: Pose
    goal: tuple[Point, Point]
    centreline: Annotated[list[Point], Field(min_length=2)]
    time_limit: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] = 60.0

    @model_validator(mode="after")
    def _geometry(self) -> Course:
        for i, wall in enumerate(self.walls):
            for j in range(len(wall) - 1):
                if math.dist(wall[j], wall[j + 1]) < MIN_SEGMENT:
                    raise ValueError(f"walls.{i}: segment {j} has zero length")
        for i, poly in enumerate(self.obstacles):
            for j in range(len(poly)):
                if math.dist(poly[j], poly[(j + 1) % len(poly)]) < MIN_SEGMENT:
                    raise ValueError(f"obstacles.{i}: edge {j} has zero length")
        if math.dist(*self.goal) < MIN_SEGMENT:
            raise ValueError("goal: the goal line has zero length")
        return self

    @cached_property
    def segments(self) -> npt.NDArray[np.float64]:
        """Every wall and obstacle edge as an (N, 2, 2) array of [start, end] points."""
        segs: list[tuple[Point, Point]] = []
        for wall in self.walls:
            segs.extend(itertools.pairwise(wall))
        for poly in self.obstacles:
            segs.extend(zip(poly, poly[1:] + poly[:1], strict=True))
        return np.asarray(segs, dtype=np.float64).reshape(-1, 2, 2)

    def clearance(self, x: float, y: float, radius: float) -> float:
        """Distance from a circle at (x, y) to the nearest wall or obstacle edge (m)."""
        d = point_segment_distance(np.array([x, y]), self.segments)
        c = float(d.min()) - radius
        if any(point_in_polygon((x, y), poly) for poly in self.obstacles):
            c = -abs(c) - radius
        return c

    def check_start(self, radius: float, source: str) -> None:
        """Refuse a course whose start circle of `radius` touches a wall or obstacle."""
        c = self.clearance(self.start.x, self.start.y, radius)
        if c <= 0.0:
            raise CourseError(
                source,
                "start",
                f"the start pose lies inside a wall or obstacle (clearance {c:.3f} m)",
            )


def point_segment_distance(
    p: npt.NDArray[np.float64], segs: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Distances from point `p` (2,) to each segment of `segs` (N, 2, 2)."""
    a = segs[:, 0, :]
    ab = segs[:, 1, :] - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
    closest = a + t[:, None] * ab
    dist: npt.NDArray[np.float64] = np.linalg.norm(p - closest, axis=1)
    return dist


def point_in_polygon(p: Point, poly: list[Point]) -> bool:
    """Even-odd rule: is `p` strictly inside polygon `poly`?"""
    x, y = p
    inside = False
    for (x1, y1), (x2, y2) in zip(poly, poly[1:] + poly[:1], strict=True):
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def course_from_data(data: Any, source: str, body_radius: float = 0.11) -> Course:
    """Validate parsed data as a Course and check its start; errors name `source` and the field."""
    if not isinstance(data, dict):
        raise CourseError(source, "<root>", "expected a table with walls, start, goal, centreline")
    try:
        course = Course.model_validate(data)
    except ValidationError as err:
        first = err.errors(include_url=False)[0]
        field = ".".join(str(p) for p in first["loc"]) or "<root>"
        msg = first["msg"]
        if first["type"] == "value_error" and field == "<root>":
            # Geometry errors carry their own field path ("walls.2: ...").
            text = msg.removeprefix("Value error, ")
            field, _, msg = text.partition(": ")
        raise CourseError(source, field, msg) from err
    course.check_start(body_radius, source)
    return course


def course_path(name_or_path: str | Path) -> Path:
    """The file of a shipped course name, or the given path."""
    if isinstance(name_or_path, str) and name_or_path in SHIPPED:
        ref = resources.files("schemas") / "courses" / f"{name_or_path}.yaml"
        return Path(str(ref))
    return Path(name_or_path)


def load_course(name_or_path: str | Path, body_radius: float = 0.11) -> Course:
    """Load a shipped course by name (`corridor`, `obstacles`) or a course file by path."""
    path = course_path(name_or_path)
    if not path.exists():
        raise CourseError(
            str(name_or_path), "<file>", f"no such course file (shipped: {', '.join(SHIPPED)})"
        )
    try:
        data = read_table(path)
    except ConfigError as exc:
        raise CourseError(exc.source, exc.field, exc.reason) from exc
    return course_from_data(data, str(path), body_radius)


def load_course_text(text: str, source: str, body_radius: float = 0.11) -> Course:
    """Load a course from YAML/JSON text (a log attachment, say)."""
    import yaml

    try:
        data = yaml.safe_load(text)
    except (yaml.YAMLError, ValueError, RecursionError) as exc:
        raise CourseError(source, "<syntax>", str(exc).replace("\n", " ")) from exc
    return course_from_data(data, source, body_radius)
