"""Foxglove views of a trial: the course and the robot as foxglove.SceneUpdate, its pose as
foxglove.FrameTransform (JSON), derived from the course and the `truth` messages."""

from __future__ import annotations

import json
import math
from typing import Any

from schemas.course import Course

SCENE_TOPIC = "/foxglove/scene"
TF_TOPIC = "/foxglove/tf"
SCENE_SCHEMA_NAME = "foxglove.SceneUpdate"
TF_SCHEMA_NAME = "foxglove.FrameTransform"
WORLD_FRAME = "world"
ROBOT_FRAME = "robot"
MIN_PERIOD_NS = 20_000_000  # ≤ 50 Hz in both log time and run time

LINE_STRIP, LINE_LOOP, LINE_LIST = 0, 1, 2

Json = dict[str, Any]

# The two JSON Schemas below are written after Foxglove's published definitions,
# https://github.com/foxglove/foxglove-sdk/blob/main/schemas/jsonschema/SceneUpdate.json and
# .../FrameTransform.json (generated there from internal/schemas.ts): same titles, fields,
# types, enums and `required` lists; descriptions shortened.


def _obj(title: str, props: Json, description: str = "") -> Json:
    return {
        "title": title,
        "description": description or title,
        "type": "object",
        "properties": props,
        "required": list(props),
    }


def _num(description: str) -> Json:
    return {"type": "number", "description": description}


def _time(description: str) -> Json:
    return {
        "type": "object",
        "title": "time",
        "description": description,
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
    }


def _duration(description: str) -> Json:
    return {
        "type": "object",
        "title": "duration",
        "description": description,
        "properties": {
            "sec": {"type": "integer"},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
    }


def _vector3(description: str) -> Json:
    return _obj(
        "foxglove.Vector3",
        {k: _num(f"{k} component") for k in "xyz"},
        description,
    )


def _point3() -> Json:
    return _obj(
        "foxglove.Point3",
        {k: _num(f"{k} coordinate position") for k in "xyz"},
        "A point representing a position in 3D space",
    )


def _quaternion(description: str) -> Json:
    return _obj("foxglove.Quaternion", {k: _num(f"{k} value") for k in "xyzw"}, description)


def _pose(description: str) -> Json:
    return _obj(
        "foxglove.Pose",
        {
            "position": _vector3("Point denoting position in 3D space"),
            "orientation": _quaternion("Quaternion denoting orientation in 3D space"),
        },
        description,
    )


def _color(description: str) -> Json:
    return _obj(
        "foxglove.Color",
        {k: _num(f"{name} value between 0 and 1") for k, name in zip("rgba", _RGBA, strict=True)},
        description,
    )


_RGBA = ("Red", "Green", "Blue", "Alpha")


def _array(items: Json, description: str) -> Json:
    return {"type": "array", "items": items, "description": description}


def _enum(title: str, values: list[tuple[str, int, str]], description: str) -> Json:
    return {
        "title": title,
        "description": description,
        "oneOf": [{"title": n, "const": v, "description": d} for n, v, d in values],
    }


def _indices() -> Json:
    return _array({"type": "integer", "minimum": 0}, "Indices into `points` and `colors`")


def _primitives() -> Json:
    colors = _array(_color("A color in RGBA format"), "Per-point colors")
    return {
        "arrows": _array(
            _obj(
                "foxglove.ArrowPrimitive",
                {
                    "pose": _pose("Position of the arrow's tail and orientation of the arrow"),
                    "shaft_length": _num("Length of the arrow shaft"),
                    "shaft_diameter": _num("Diameter of the arrow shaft"),
                    "head_length": _num("Length of the arrow head"),
                    "head_diameter": _num("Diameter of the arrow head"),
                    "color": _color("Color of the arrow"),
                },
                "A primitive representing an arrow",
            ),
            "Arrow primitives",
        ),
        "cubes": _array(
            _obj(
                "foxglove.CubePrimitive",
                {
                    "pose": _pose("Position of the center of the cube and its orientation"),
                    "size": _vector3("Size of the cube along each axis"),
                    "color": _color("Color of the cube"),
                },
                "A primitive representing a cube or rectangular prism",
            ),
            "Cube primitives",
        ),
        "spheres": _array(
            _obj(
                "foxglove.SpherePrimitive",
                {
                    "pose": _pose("Position of the center of the sphere and its orientation"),
                    "size": _vector3("Size (diameter) of the sphere along each axis"),
                    "color": _color("Color of the sphere"),
                },
                "A primitive representing a sphere or ellipsoid",
            ),
            "Sphere primitives",
        ),
        "cylinders": _array(
            _obj(
                "foxglove.CylinderPrimitive",
                {
                    "pose": _pose("Position of the center of the cylinder and its orientation"),
                    "size": _vector3("Size of the cylinder's bounding box"),
                    "bottom_scale": _num("0-1, ratio of the bottom face's diameter to the box"),
                    "top_scale": _num("0-1, ratio of the top face's diameter to the box"),
                    "color": _color("Color of the cylinder"),
                },
                "A primitive representing a cylinder, elliptic cylinder, or truncated cone",
            ),
            "Cylinder primitives",
        ),
        "lines": _array(
            _obj(
                "foxglove.LinePrimitive",
                {
                    "type": _enum(
                        "foxglove.LineType",
                        [
                            ("LINE_STRIP", LINE_STRIP, "Connected line segments"),
                            ("LINE_LOOP", LINE_LOOP, "Closed polygon"),
                            ("LINE_LIST", LINE_LIST, "Individual line segments"),
                        ],
                        "Drawing primitive to use for lines",
                    ),
                    "pose": _pose("Origin of lines relative to reference frame"),
                    "thickness": _num("Line thickness"),
                    "scale_invariant": {
                        "type": "boolean",
                        "description": "Whether `thickness` is in screen pixels (true)",
                    },
                    "points": _array(_point3(), "Points along the line"),
                    "color": _color("Solid color for the whole line"),
                    "colors": colors,
                    "indices": _indices(),
                },
                "A primitive representing a series of points connected by lines",
            ),
            "Line primitives",
        ),
        "triangles": _array(
            _obj(
                "foxglove.TriangleListPrimitive",
                {
                    "pose": _pose("Origin of triangles relative to reference frame"),
                    "points": _array(_point3(), "Vertices, as a list of triples"),
                    "color": _color("Solid color for the whole shape"),
                    "colors": colors,
                    "indices": _indices(),
                },
                "A primitive representing a set of triangles or a surface tiled by triangles",
            ),
            "Triangle list primitives",
        ),
        "texts": _array(
            _obj(
                "foxglove.TextPrimitive",
                {
                    "pose": _pose("Position of the center of the text box and its orientation"),
                    "billboard": {"type": "boolean", "description": "Always face the camera"},
                    "font_size": _num("Font size (height of one line of text)"),
                    "scale_invariant": {
                        "type": "boolean",
                        "description": "Whether `font_size` is in screen pixels (true)",
                    },
                    "color": _color("Color of the text"),
                    "text": {"type": "string", "description": "Text"},
                },
                "A primitive representing a text label",
            ),
            "Text primitives",
        ),
        "models": _array(
            _obj(
                "foxglove.ModelPrimitive",
                {
                    "pose": _pose("Origin of model relative to reference frame"),
                    "scale": _vector3("Scale factor to apply to the model along each axis"),
                    "color": _color("Solid color for the whole model if `override_color`"),
                    "override_color": {
                        "type": "boolean",
                        "description": "Use `color` instead of the model's materials",
                    },
                    "url": {"type": "string", "description": "URL pointing to model file"},
                    "media_type": {"type": "string", "description": "Media type of the model"},
                    "data": {
                        "type": "string",
                        "contentEncoding": "base64",
                        "description": "Embedded model",
                    },
                },
                "A primitive representing a 3D model file",
            ),
            "Model primitives",
        ),
    }


def _scene_update_schema() -> Json:
    entity = _obj(
        "foxglove.SceneEntity",
        {
            "timestamp": _time("Timestamp of the entity"),
            "frame_id": {"type": "string", "description": "Frame of reference"},
            "id": {"type": "string", "description": "Identifier for the entity"},
            "lifetime": _duration("Time after which the entity is removed (0 = never)"),
            "frame_locked": {
                "type": "boolean",
                "description": "Whether the entity follows `frame_id` as it moves (true)",
            },
            "metadata": _array(
                _obj(
                    "foxglove.KeyValuePair",
                    {
                        "key": {"type": "string", "description": "Key"},
                        "value": {"type": "string", "description": "Value"},
                    },
                    "A key with its associated value",
                ),
                "Additional user-provided metadata associated with the entity",
            ),
            **_primitives(),
        },
        "A visual element in a 3D scene",
    )
    deletion = _obj(
        "foxglove.SceneEntityDeletion",
        {
            "timestamp": _time("Only matching entities earlier than this are deleted"),
            "type": _enum(
                "foxglove.SceneEntityDeletionType",
                [
                    ("MATCHING_ID", 0, "Delete the entity on the same topic with `id`"),
                    ("ALL", 1, "Delete all entities on the same topic"),
                ],
                "Type of deletion action to perform",
            ),
            "id": {"type": "string", "description": "Identifier matched for MATCHING_ID"},
        },
        "Command to remove previously published entities",
    )
    schema = _obj(
        SCENE_SCHEMA_NAME,
        {
            "deletions": _array(deletion, "Scene entities to delete"),
            "entities": _array(entity, "Scene entities to add or replace"),
        },
        "An update to the entities displayed in a 3D scene",
    )
    schema["$comment"] = "After https://github.com/foxglove/foxglove-sdk schemas/jsonschema"
    return schema


def _frame_transform_schema() -> Json:
    schema = _obj(
        TF_SCHEMA_NAME,
        {
            "timestamp": _time("Timestamp of transform"),
            "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
            "child_frame_id": {"type": "string", "description": "Name of the child frame"},
            "translation": _vector3("Position of the child frame's origin in the parent frame"),
            "rotation": _quaternion("Orientation of the child frame in the parent frame"),
        },
        "A transform between two reference frames in 3D space",
    )
    schema["$comment"] = "After https://github.com/foxglove/foxglove-sdk schemas/jsonschema"
    return schema


SCENE_UPDATE_SCHEMA: Json = _scene_update_schema()
FRAME_TRANSFORM_SCHEMA: Json = _frame_transform_schema()


def schema_bytes(schema: Json) -> bytes:
    """Schema record data of a Foxglove JSON schema."""
    return json.dumps(schema).encode()


# --- messages -------------------------------------------------------------------------------

WALL_COLOR = {"r": 0.85, "g": 0.85, "b": 0.85, "a": 1.0}
OBSTACLE_COLOR = {"r": 1.0, "g": 0.55, "b": 0.1, "a": 1.0}
GOAL_COLOR = {"r": 0.2, "g": 0.9, "b": 0.3, "a": 1.0}
ROBOT_COLOR = {"r": 0.2, "g": 0.5, "b": 1.0, "a": 0.8}
HEADING_COLOR = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}
BODY_HEIGHT = 0.12  # m, drawn height of the body cylinder
LINE_THICKNESS = 0.02  # m


def stamp(ns: int) -> Json:
    """Foxglove time of `ns` ns since the epoch."""
    sec, nsec = divmod(max(ns, 0), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def yaw_quaternion(phi: float) -> Json:
    """Quaternion of a rotation by `phi` rad about +z."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(phi / 2.0), "w": math.cos(phi / 2.0)}


def _pose_xyz(x: float, y: float, z: float, phi: float = 0.0) -> Json:
    return {"position": {"x": x, "y": y, "z": z}, "orientation": yaw_quaternion(phi)}


def _entity(ts: int, entity_id: str, **prims: list[Json]) -> Json:
    e: Json = {
        "timestamp": stamp(ts),
        "frame_id": WORLD_FRAME,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
    }
    for name in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts"):
        e[name] = prims.get(name, [])
    e["models"] = []
    return e


def _line(kind: int, points: list[tuple[float, float]], color: Json) -> Json:
    return {
        "type": kind,
        "pose": _pose_xyz(0.0, 0.0, 0.0),
        "thickness": LINE_THICKNESS,
        "scale_invariant": False,
        "points": [{"x": float(x), "y": float(y), "z": 0.0} for x, y in points],
        "color": color,
        "colors": [],
        "indices": [],
    }


def course_scene(course: Course, ts: int) -> Json:
    """SceneUpdate with the course: walls (strips), obstacles (loops), goal line (green)."""
    lines = [_line(LINE_STRIP, list(w), WALL_COLOR) for w in course.walls]
    lines += [_line(LINE_LOOP, list(p), OBSTACLE_COLOR) for p in course.obstacles]
    lines.append(_line(LINE_LIST, list(course.goal), GOAL_COLOR))
    return {"deletions": [], "entities": [_entity(ts, "course", lines=lines)]}


def robot_scene(x: float, y: float, phi: float, radius: float, ts: int) -> Json:
    """SceneUpdate with the robot body (a cylinder of `radius` m) and its heading arrow."""
    body = {
        "pose": _pose_xyz(x, y, BODY_HEIGHT / 2.0, phi),
        "size": {"x": 2.0 * radius, "y": 2.0 * radius, "z": BODY_HEIGHT},
        "bottom_scale": 1.0,
        "top_scale": 1.0,
        "color": ROBOT_COLOR,
    }
    arrow = {
        "pose": _pose_xyz(x, y, BODY_HEIGHT + 0.01, phi),
        "shaft_length": radius,
        "shaft_diameter": 0.02,
        "head_length": 0.04,
        "head_diameter": 0.05,
        "color": HEADING_COLOR,
    }
    return {"deletions": [], "entities": [_entity(ts, "robot", cylinders=[body], arrows=[arrow])]}


def frame_transform(x: float, y: float, phi: float, ts: int) -> Json:
    """FrameTransform world → robot for a planar pose."""
    return {
        "timestamp": stamp(ts),
        "parent_frame_id": WORLD_FRAME,
        "child_frame_id": ROBOT_FRAME,
        "translation": {"x": x, "y": y, "z": 0.0},
        "rotation": yaw_quaternion(phi),
    }


class PoseThrottle:
    """Lets a pose through at most every MIN_PERIOD_NS of log time *and* of run time, so
    the views stay ≤ 50 Hz both in real time and in a lockstep run faster than real time."""

    def __init__(self, period_ns: int = MIN_PERIOD_NS) -> None:
        self.period_ns = period_ns
        self._last_log: int | None = None
        self._last_run: int | None = None

    def due(self, log_ns: int, run_ns: int) -> bool:
        if self._last_log is not None and self._last_run is not None:
            if log_ns - self._last_log < self.period_ns:
                return False
            if abs(run_ns - self._last_run) < self.period_ns:
                return False
        self._last_log, self._last_run = log_ns, run_ns
        return True
