"""What a sweep varies and over what: `--set` axes, sweep files, grid or random points.

Pure: parsing and validation only (no run, no I/O but reading a sweep file). Every point is
validated as a whole `Config` before anything runs, so a bad path or value is refused up
front with the field named.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from schemas.config import Config, read_table
from schemas.errors import ConfigError
from schemas.messages import CONDITIONS, Condition
from services.experiment.plan import parse_conditions, parse_operators, participant_id

Scalar = bool | int | float | str
# A tuple for tuple-valued fields (reference.sensor_angles_deg).
Value = Scalar | tuple[Scalar, ...]
Point = dict[str, Value]

DEFAULT_OPERATORS = "10"
DEFAULT_CONDITIONS = ",".join(CONDITIONS)
DEFAULT_COURSE = "corridor"


@dataclass(frozen=True)
class Axis:
    """One swept field: its dotted path, its grid values, and for a range its box
    [start, stop] (what `--random` samples)."""

    path: str
    values: tuple[Value, ...]
    box: tuple[float, float] | None = None


@dataclass(frozen=True)
class SweepSpec:
    """Axes × operators × conditions × courses × seeds; `random` > 0 samples that many
    points of the axes' box instead of the grid (with `random_seed`); `batch` caps the
    robots of one task (0: every trial of a point and course in one)."""

    axes: tuple[Axis, ...] = ()
    operators: tuple[str, ...] = tuple(str(i) for i in range(1, 11))
    conditions: tuple[Condition, ...] = CONDITIONS
    courses: tuple[str, ...] = (DEFAULT_COURSE,)
    seeds: tuple[int, ...] = (1,)
    random: int = 0
    random_seed: int = 0
    batch: int = 0
    base: Config = field(default_factory=Config)

    @property
    def paths(self) -> tuple[str, ...]:
        return tuple(a.path for a in self.axes)


# -- paths and values


def field_default(path: str, source: str = "--set") -> Any:
    """The default of the Config field at dotted `path`; ConfigError naming it if there is
    no such field (or it is a whole section)."""
    model: type[BaseModel] = Config
    parts = path.split(".")
    for i, name in enumerate(parts):
        fields = model.model_fields
        if name not in fields:
            where = ".".join(parts[:i]) or "the configuration"
            raise ConfigError(
                source, path, f"no such field ({where} has: {', '.join(sorted(fields))})"
            )
        default = fields[name].default
        if i == len(parts) - 1:
            if isinstance(default, BaseModel):
                raise ConfigError(source, path, "a section, not a field: name one of its fields")
            return default
        if not isinstance(default, BaseModel):
            raise ConfigError(source, path, f"'{'.'.join(parts[: i + 1])}' is not a section")
        model = type(default)
    raise ConfigError(source, path, "empty path")  # pragma: no cover  (split gives a part)


def _split_top(text: str) -> list[str]:
    """Split on commas outside brackets ('[30,60],[40,70]' -> two parts)."""
    parts: list[str] = []
    depth, start = 0, 0
    for i, c in enumerate(text):
        if c in "[(":
            depth += 1
        elif c in "])":
            depth -= 1
        elif c == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts]


def _scalar(text: str) -> Value:
    """A value as written: JSON (numbers, true/false, [lists]) or else the bare string."""
    try:
        data = json.loads(text)
    except ValueError:
        return text
    return _value(data)


def _value(data: Any) -> Value:
    if isinstance(data, list | tuple):
        return tuple(_scalar_of(x) for x in data)
    return _scalar_of(data)


def _scalar_of(data: Any) -> Scalar:
    return data if isinstance(data, bool | int | float | str) else str(data)


def _range(path: str, start: float, stop: float, count: int, source: str) -> Axis:
    if count < 1:
        raise ConfigError(source, path, f"a range needs a count of at least 1, got {count}")
    if not (math.isfinite(start) and math.isfinite(stop)):
        raise ConfigError(source, path, "a range needs finite ends")
    grid = np.linspace(start, stop, count) if count > 1 else np.array([start])
    default = field_default(path, source)
    if isinstance(default, bool) or not isinstance(default, int | float):
        raise ConfigError(
            source, path, f"a range needs a numeric field, this one holds {default!r}"
        )
    floats = [float(v) for v in grid]
    values: tuple[Value, ...] = tuple(floats)
    if isinstance(default, int):  # integral grid points of an int field as ints
        values = tuple(int(v) if v.is_integer() else v for v in floats)
    return Axis(path, values, (float(start), float(stop)))


def parse_values(path: str, text: str, source: str = "--set") -> Axis:
    """`START:STOP:COUNT` (inclusive range) or a comma list of values for field `path`."""
    field_default(path, source)
    pieces = text.split(":")
    if len(pieces) == 3:
        try:
            start, stop, count = float(pieces[0]), float(pieces[1]), int(pieces[2])
        except ValueError:
            raise ConfigError(
                source, path, f"'{text}': a range is START:STOP:COUNT (numbers, COUNT whole)"
            ) from None
        return _range(path, start, stop, count, source)
    values = tuple(_scalar(p) for p in _split_top(text))
    if any(v == "" for v in values):
        raise ConfigError(source, path, f"'{text}': an empty value in the list")
    return Axis(path, values)


def parse_set(text: str, source: str = "--set") -> Axis:
    """`PATH=VALUES` of one `--set`."""
    path, eq, values = text.partition("=")
    path = path.strip()
    if not eq or not path or not values.strip():
        raise ConfigError(source, text, "give PATH=START:STOP:COUNT or PATH=V1,V2,...")
    return parse_values(path, values.strip(), source)


def axis_from_data(path: str, data: Any, source: str) -> Axis:
    """An axis of a sweep file: a string as on the command line, a list of values, a table
    {start, stop, count}, or one value."""
    if isinstance(data, str):
        return parse_values(path, data, source)
    if isinstance(data, list):
        field_default(path, source)
        if not data:
            raise ConfigError(source, path, "an empty list of values")
        return Axis(path, tuple(_value(v) for v in data))
    if isinstance(data, dict):
        keys = set(data)
        if keys != {"start", "stop", "count"}:
            raise ConfigError(source, path, "a range table has exactly start, stop and count")
        try:
            start, stop, count = float(data["start"]), float(data["stop"]), int(data["count"])
        except (TypeError, ValueError):
            raise ConfigError(source, path, "start and stop are numbers, count whole") from None
        return _range(path, start, stop, count, source)
    field_default(path, source)
    return Axis(path, (_value(data),))


def parse_seeds(text: str, source: str = "--seeds") -> tuple[int, ...]:
    """'1,2,5' or '1-4' (inclusive) or a mix: the seeds, in order, without repeats."""
    out: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        lo, dash, hi = part.partition("-")
        try:
            got = range(int(lo), int(hi) + 1) if dash and lo else [int(part)]
        except ValueError:
            raise ConfigError(source, part, "a seed is a whole number, a range is A-B") from None
        for s in got:
            if s < 0:
                raise ConfigError(source, part, "seeds are >= 0")
            if s not in out:
                out.append(s)
    if not out:
        raise ConfigError(source, text, "no seed given")
    return tuple(out)


def sweep_operators(text: str, source: str = "--operators") -> tuple[str, ...]:
    """`mrc experiment`'s operator syntax, people refused: the runner drives no console."""
    ops = parse_operators(text)
    for op in ops:
        if participant_id(op) is not None:
            raise ConfigError(
                source, op, "a sweep drives synthetic operators and stick scripts, not people"
            )
    return tuple(ops)


# -- points


def points(spec: SweepSpec) -> list[Point]:
    """The grid of the axes (product, in axis order) or `random` points of their box.

    A random point takes a uniform draw in each range (rounded for an int field) and a
    uniform pick from each list, from one generator seeded by `random_seed`."""
    if not spec.axes:
        return [{}]
    if spec.random <= 0:
        return [
            dict(zip(spec.paths, combo, strict=True))
            for combo in itertools.product(*(a.values for a in spec.axes))
        ]
    rng = np.random.default_rng(spec.random_seed)
    columns: list[list[Value]] = []
    for a in spec.axes:
        if a.box is not None:
            draws = rng.uniform(a.box[0], a.box[1], size=spec.random).tolist()
            if isinstance(field_default(a.path), int):
                draws = [round(d) for d in draws]
            columns.append(draws)
        else:
            picks = rng.integers(0, len(a.values), size=spec.random).tolist()
            columns.append([a.values[i] for i in picks])
    return [dict(zip(spec.paths, row, strict=True)) for row in zip(*columns, strict=True)]


def read_path(cfg: Config, path: str) -> Value:
    """The value of dotted `path` in `cfg` (as the table stores it)."""
    obj: Any = cfg
    for name in path.split("."):
        obj = getattr(obj, name)
    return _value(list(obj)) if isinstance(obj, tuple | list) else _value(obj)


def point_config(base: Config, point: Mapping[str, Value], source: str, label: str) -> Config:
    """`base` with the point's values, validated whole; ConfigError naming the field (the
    swept paths of a section whose own check refuses the combination) and the point."""
    data = base.model_dump()
    for path, value in point.items():
        *sections, name = path.split(".")
        node = data
        for s in sections:
            node = node[s]
        node[name] = list(value) if isinstance(value, tuple) else value
    try:
        return Config.model_validate(data)
    except ValidationError as err:
        first = err.errors(include_url=False)[0]
        loc = ".".join(str(p) for p in first["loc"])
        if loc in point:
            got = f" (got {point[loc]!r})"
        else:  # a section's own validator: name the swept fields in it
            inside = [p for p in point if p.startswith(loc + ".")] if loc else list(point)
            loc = ", ".join(inside) or loc or "<root>"
            got = ""
        raise ConfigError(source, loc, f"{first['msg']}{got} at {label}") from err


def point_configs(spec: SweepSpec, source: str) -> list[tuple[Point, Config]]:
    """Every point with its Config, each validated; the point's values as the Config holds
    them (a range's 3.0 of an int field is 3)."""
    pts = points(spec)
    out: list[tuple[Point, Config]] = []
    for i, p in enumerate(pts):
        label = "point " + ", ".join(f"{k}={v!r}" for k, v in p.items()) if p else "the point"
        cfg = point_config(spec.base, p, source, f"{label} ({i + 1} of {len(pts)})")
        out.append(({k: read_path(cfg, k) for k in p}, cfg))
    return out


# -- sweep files

NonNegInt = Annotated[int, Field(ge=0)]


class SweepFile(BaseModel):
    """A sweep file (TOML or YAML), the command line's options as keys (docs/sweep.md)."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    vary: dict[str, Any] = Field(default_factory=dict, alias="set")
    random: NonNegInt = 0
    random_seed: int = 0
    operators: str | int | list[str | int] | None = None
    conditions: str | list[str] | None = None
    courses: list[str] | str | None = None
    seeds: str | int | list[int] | None = None
    batch: NonNegInt = 0
    config: str | None = None  # base configuration file, relative to the sweep file
    out: str | None = None  # the table, relative to the sweep file


def read_sweep_file(path: Path) -> SweepFile:
    """Parse and check a sweep file's layout; ConfigError naming the file and key."""
    data = read_table(path)
    if not isinstance(data, dict):
        raise ConfigError(str(path), "<root>", "a sweep file is a table of keys")
    try:
        return SweepFile.model_validate(data)
    except ValidationError as err:
        first = err.errors(include_url=False)[0]
        loc = ".".join(str(p) for p in first["loc"]) or "<root>"
        raise ConfigError(str(path), loc, first["msg"]) from err


def _joined(v: str | int | Sequence[str | int] | None) -> str | None:
    if v is None or isinstance(v, str):
        return v
    if isinstance(v, int):
        return str(v)
    return ",".join(str(x) for x in v)


@dataclass(frozen=True)
class SweepArgs:
    """What the command line gives (None: not given, the file's or the default applies)."""

    sets: tuple[str, ...] = ()
    random: int | None = None
    random_seed: int | None = None
    operators: str | None = None
    conditions: str | None = None
    courses: tuple[str, ...] = ()
    seeds: str | None = None
    batch: int | None = None


def build_spec(
    args: SweepArgs,
    file: SweepFile | None = None,
    source: str = "sweep",
    base: Config | None = None,
) -> SweepSpec:
    """The spec of a file's keys overridden by the command line's (a `--set` of a path the
    file sets replaces its values); `source` names the file in errors."""
    f = file or SweepFile()
    axes: dict[str, Axis] = {p: axis_from_data(p, d, source) for p, d in f.vary.items()}
    for text in args.sets:
        a = parse_set(text)
        axes[a.path] = a
    random = args.random if args.random is not None else f.random
    if random < 0:
        raise ConfigError("--random", str(random), "give a number of points >= 0")
    if random and not axes:
        raise ConfigError("--random", str(random), "nothing to sample: give --set ranges")
    courses = args.courses or (
        (f.courses,) if isinstance(f.courses, str) else tuple(f.courses or ())
    )
    seeds = args.seeds or _joined(f.seeds) or "1"
    batch = args.batch if args.batch is not None else f.batch
    if batch < 0:
        raise ConfigError("--batch", str(batch), "give robots per batch >= 0 (0: all)")
    return SweepSpec(
        axes=tuple(axes.values()),
        operators=sweep_operators(args.operators or _joined(f.operators) or DEFAULT_OPERATORS),
        conditions=tuple(
            parse_conditions(args.conditions or _joined(f.conditions) or DEFAULT_CONDITIONS)
        ),
        courses=_unique(courses or (DEFAULT_COURSE,), "--course"),
        seeds=parse_seeds(seeds),
        random=random,
        random_seed=args.random_seed if args.random_seed is not None else f.random_seed,
        batch=batch,
        base=base or Config(),
    )


def _unique(items: Sequence[str], source: str) -> tuple[str, ...]:
    if len(set(items)) != len(items):
        raise ConfigError(source, ",".join(items), "course repeated")
    return tuple(items)
