"""Timed stick values from a CSV or JSON file, interpolated or held between points.

CSV: an optional `# interpolate: linear|hold` comment line, a header `t,left,right[,deadman]`,
then one row per point (`#` lines and blank lines are skipped). JSON: either
`{"interpolate": "linear"|"hold", "points": [[t, left, right(, deadman)], ...]}` or a list of
such rows or of objects `{"t": .., "left": .., "right": .., "deadman": ..}`. Without a
directive, both formats interpolate linearly. `deadman` defaults to true and is always held.
Before the first point and after the last the sticks are released (zero, deadman off).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from schemas.errors import ConfigError
from services.stick.source import RELEASED, StickSample

Interpolation = Literal["linear", "hold"]
MODES: tuple[Interpolation, ...] = ("linear", "hold")
DEFAULT_MODE: Interpolation = "linear"
FIELDS = ("t", "left", "right", "deadman")
_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


class ScriptError(ConfigError):
    """A stick script that cannot be used; names the file, the row (line or point) and field."""

    def __init__(self, path: str, row: str, field: str, reason: str) -> None:
        self.path = path
        self.row = row
        super().__init__(f"{path}: {row}" if row else path, field, reason)


@dataclass(frozen=True)
class StickScript:
    """A loaded script; a `StickSource` (read, finished, close)."""

    t: npt.NDArray[np.float64]  # (K,) s, strictly increasing
    left: npt.NDArray[np.float64]  # (K,) in [-1, 1]
    right: npt.NDArray[np.float64]  # (K,) in [-1, 1]
    deadman: npt.NDArray[np.bool_]  # (K,)
    interpolate: Interpolation
    source: str = ""

    @property
    def end(self) -> float:
        """Time of the last point, s; the script is finished after it."""
        return float(self.t[-1])

    def read(self, t: float) -> StickSample:
        if not math.isfinite(t) or t < self.t[0] or t > self.t[-1]:
            return RELEASED
        i = int(np.searchsorted(self.t, t, side="right")) - 1
        dm = bool(self.deadman[i])
        if self.interpolate == "hold" or i == len(self.t) - 1:
            return StickSample(float(self.left[i]), float(self.right[i]), dm)
        w = (t - self.t[i]) / (self.t[i + 1] - self.t[i])
        left = float(self.left[i] + w * (self.left[i + 1] - self.left[i]))
        right = float(self.right[i] + w * (self.right[i + 1] - self.right[i]))
        return StickSample(left, right, dm)

    def finished(self, t: float) -> bool:
        return t > self.end

    def close(self) -> None:
        """Nothing to release."""


def load_script(path: str | Path) -> StickScript:
    """Load a `.csv` or `.json` stick script; every error names the file, row and field."""
    p = Path(path)
    src = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScriptError(src, "", "<file>", f"cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ScriptError(src, "", "<file>", f"not UTF-8 text: {exc.reason}") from exc
    suffix = p.suffix.lower()
    if suffix == ".csv":
        rows, mode = _parse_csv(text, src)
    elif suffix == ".json":
        rows, mode = _parse_json(text, src)
    else:
        raise ScriptError(src, "", "<file>", f"unknown format '{suffix}' (use .csv or .json)")
    return _build(rows, mode, src)


Row = tuple[str, dict[str, Any]]  # (row label for errors, raw values by field)


def _parse_csv(text: str, src: str) -> tuple[list[Row], Interpolation]:
    mode: Interpolation = DEFAULT_MODE
    header: list[str] | None = None
    rows: list[Row] = []
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            key, sep, value = line[1:].partition(":")
            if sep and key.strip().lower() == "interpolate":
                mode = _mode(value.strip().lower(), src, f"line {n}")
            continue
        cells = [c.strip() for c in line.split(",")]
        if header is None:
            names = [c.lower() for c in cells]
            if names not in (list(FIELDS[:3]), list(FIELDS)):
                raise ScriptError(
                    src, f"line {n}", "<header>", f"expected 't,left,right[,deadman]', got '{line}'"
                )
            header = names
            continue
        if len(cells) != len(header):
            raise ScriptError(
                src, f"line {n}", "<row>", f"expected {len(header)} values, got {len(cells)}"
            )
        rows.append((f"line {n}", dict(zip(header, cells, strict=True))))
    if header is None:
        raise ScriptError(src, "", "<header>", "no header 't,left,right[,deadman]'")
    return rows, mode


def _parse_json(text: str, src: str) -> tuple[list[Row], Interpolation]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScriptError(src, f"line {exc.lineno}", "<syntax>", exc.msg) from exc
    mode: Interpolation = DEFAULT_MODE
    prefix = ""
    if isinstance(data, dict):
        mode, data = _json_object(data, src)
        prefix = "points"
    if not isinstance(data, list):
        raise ScriptError(src, "", prefix or "<root>", "expected a list of points")
    return [_json_row(item, f"{prefix}[{i}]", src) for i, item in enumerate(data)], mode


def _json_object(data: dict[str, Any], src: str) -> tuple[Interpolation, Any]:
    """The interpolation and the points (unchecked) of `{"interpolate": .., "points": ..}`."""
    unknown = set(data) - {"interpolate", "points"}
    if unknown:
        raise ScriptError(src, "", sorted(unknown)[0], "unknown key (use interpolate, points)")
    mode: Interpolation = DEFAULT_MODE
    if "interpolate" in data:
        value = data["interpolate"]
        mode = _mode(value if isinstance(value, str) else repr(value), src, "")
    return mode, data.get("points")


def _json_row(item: Any, label: str, src: str) -> Row:
    """One point: a list `[t, left, right(, deadman)]` or an object with those fields."""
    if isinstance(item, list):
        if len(item) not in (3, 4):
            raise ScriptError(
                src, label, "<row>", f"expected [t, left, right(, deadman)], got {len(item)}"
            )
        return label, dict(zip(FIELDS, item, strict=False))
    if isinstance(item, dict):
        unknown = set(item) - set(FIELDS)
        if unknown:
            raise ScriptError(src, label, sorted(unknown)[0], "unknown field")
        for f in FIELDS[:3]:
            if f not in item:
                raise ScriptError(src, label, f, "missing")
        return label, dict(item)
    raise ScriptError(src, label, "<row>", "expected a list or an object")


def _mode(value: str, src: str, row: str) -> Interpolation:
    for m in MODES:
        if value == m:
            return m
    raise ScriptError(src, row, "interpolate", f"'{value}' is not one of linear, hold")


def _number(value: Any, src: str, row: str, field: str) -> float:
    if isinstance(value, bool):
        raise ScriptError(src, row, field, f"expected a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ScriptError(src, row, field, f"expected a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ScriptError(src, row, field, f"{value!r} is not finite")
    return x


def _flag(value: Any, src: str, row: str) -> bool:
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    raise ScriptError(src, row, "deadman", f"expected true/false or 1/0, got {value!r}")


def _build(rows: list[Row], mode: Interpolation, src: str) -> StickScript:
    if not rows:
        raise ScriptError(src, "", "points", "the script has no points")
    ts: list[float] = []
    ls: list[float] = []
    rs: list[float] = []
    ds: list[bool] = []
    for label, row in rows:
        t = _number(row["t"], src, label, "t")
        if t < 0.0:
            raise ScriptError(src, label, "t", f"{t} is negative")
        if ts and t <= ts[-1]:
            raise ScriptError(src, label, "t", f"{t} does not increase (previous {ts[-1]})")
        sticks = []
        for f in ("left", "right"):
            x = _number(row[f], src, label, f)
            if not -1.0 <= x <= 1.0:
                raise ScriptError(src, label, f, f"{x} is outside [-1, 1]")
            sticks.append(x)
        ts.append(t)
        ls.append(sticks[0])
        rs.append(sticks[1])
        ds.append(_flag(row["deadman"], src, label) if "deadman" in row else True)
    return StickScript(
        t=np.array(ts),
        left=np.array(ls),
        right=np.array(rs),
        deadman=np.array(ds, dtype=bool),
        interpolate=mode,
        source=src,
    )
