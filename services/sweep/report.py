"""`mrc sweep report`: a sweep table's counts per parameter value and condition (Table 2
style) and its plots (collision and tumble rate over one or two parameters, control time).

Counts are pure over the rows; the rich tables and PNGs are drawn from them. Rates are of
the trials that ran (refused rows are counted apart); a parameter of more than MAX_LEVELS
distinct values (a `--random` sweep) is binned into BINS equal-width bins.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from schemas.errors import LogError
from services.sweep.batch import Row
from services.sweep.table import parameter_columns, read_table_rows

if TYPE_CHECKING:
    from matplotlib.figure import Figure
    from rich.table import Table

MAX_LEVELS = 12
BINS = 8
MAX_POINT_ROWS = 60  # the per-point table is printed up to this many points
COLOURS = {"a1": "#7f7f7f", "a2": "#1f77b4", "a3": "#2ca02c", "a4": "#9467bd"}


@dataclass(frozen=True)
class Counts:
    """Trials of one group: run (not refused), collided, tumbled (toppled), finished, the
    mean control time of the finished (s), and refused."""

    trials: int
    collided: int
    tumbled: int
    finished: int
    mean_time: float | None
    refused: int

    @property
    def collision_rate(self) -> float:
        return self.collided / self.trials if self.trials else math.nan

    @property
    def tumble_rate(self) -> float:
        return self.tumbled / self.trials if self.trials else math.nan

    def cell(self) -> str:
        """'collided/tumbled of n' or 'refused'."""
        if not self.trials:
            return "refused" if self.refused else "-"
        time = f", {self.mean_time:.1f} s" if self.mean_time is not None else ""
        return f"{self.collided}/{self.tumbled} of {self.trials}{time}"


def counts(rows: Sequence[Row]) -> Counts:
    ran = [r for r in rows if r["status"] != "refused"]
    times = [float(r["control_time"]) for r in ran if r["finished"] and _num(r["control_time"])]
    return Counts(
        trials=len(ran),
        collided=sum(bool(r["collision"]) for r in ran),
        tumbled=sum(bool(r["tumble"]) for r in ran),
        finished=sum(bool(r["finished"]) for r in ran),
        mean_time=sum(times) / len(times) if times else None,
        refused=len(rows) - len(ran),
    )


def _num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class Summary:
    """A table's rows, its swept paths, the conditions in it and each path's levels (its
    values, or bin edges when binned)."""

    table: Path
    rows: tuple[Row, ...]
    paths: tuple[str, ...]
    conditions: tuple[str, ...]
    levels: dict[str, tuple[Any, ...]]
    edges: dict[str, tuple[float, ...]]  # paths binned: BINS + 1 edges

    def level(self, path: str, v: Any) -> Any:
        """The level of value `v` of `path` (a bin's centre when binned)."""
        e = self.edges.get(path)
        if e is None:
            return v
        k = min(BINS - 1, max(0, int((float(v) - e[0]) / (e[-1] - e[0]) * BINS)))
        return round((e[k] + e[k + 1]) / 2.0, 6)

    def group(self, condition: str, at: Mapping[str, Any] | None = None) -> Counts:
        """Counts of the rows of `condition` whose parameters are at the levels `at`."""
        want = dict(at or {})

        def ok(r: Row) -> bool:
            return r["condition"] == condition and all(
                self.level(p, r[p]) == v for p, v in want.items()
            )

        return counts([r for r in self.rows if ok(r)])


def summarise(table: Path) -> Summary:
    """Read a sweep table and find its levels."""
    names, rows = read_table_rows(table)
    if not rows:
        raise LogError(str(table), "the sweep table has no rows")
    paths = tuple(parameter_columns(names))
    conds = tuple(sorted({str(r["condition"]) for r in rows}))
    levels: dict[str, tuple[Any, ...]] = {}
    edges: dict[str, tuple[float, ...]] = {}
    for p in paths:
        vals = sorted({r[p] for r in rows}, key=_value_order)
        if len(vals) > MAX_LEVELS and all(_num(v) for v in vals):
            lo, hi = float(vals[0]), float(vals[-1])
            edges[p] = tuple(lo + (hi - lo) * k / BINS for k in range(BINS + 1))
            vals = [round((edges[p][k] + edges[p][k + 1]) / 2.0, 6) for k in range(BINS)]
        levels[p] = tuple(vals)
    return Summary(table, tuple(rows), paths, conds, levels, edges)


def _value_order(v: Any) -> tuple[int, float, str]:
    return (0, float(v), "") if _num(v) else (1, 0.0, str(v))


# -- rich tables


def summary_tables(s: Summary) -> list[Table]:
    """Per condition overall; per value of each path × condition; per point × condition
    (when there are at most MAX_POINT_ROWS points). Cells: collided/tumbled of n, mean
    control time."""
    from rich.table import Table

    out: list[Table] = []

    def table(title: str, first: Sequence[str]) -> Table:
        t = Table(title=title, title_justify="left")
        for f in first:
            t.add_column(f)
        for c in s.conditions:
            t.add_column(c, justify="right")
        t.caption = "collided/toppled of n run, mean control time of the finished"
        return t

    overall = table(f"{s.table.name}: all points", [""])
    overall.add_row("all", *(s.group(c).cell() for c in s.conditions))
    out.append(overall)
    for p in s.paths:
        t = table(f"by {p}" + (" (binned)" if p in s.edges else ""), [p])
        for v in s.levels[p]:
            t.add_row(_fmt(v), *(s.group(c, {p: v}).cell() for c in s.conditions))
        out.append(t)
    pts = sorted({tuple(r[p] for p in s.paths) for r in s.rows}, key=_point_order)
    if len(s.paths) > 1 and len(pts) <= MAX_POINT_ROWS:
        t = table("by point", list(s.paths))
        for pt in pts:
            rows = [r for r in s.rows if tuple(r[p] for p in s.paths) == pt]
            t.add_row(*(_fmt(v) for v in pt),
                      *(counts([r for r in rows if r["condition"] == c]).cell()
                        for c in s.conditions))  # fmt: skip
        out.append(t)
    return out


def _point_order(pt: tuple[Any, ...]) -> tuple[Any, ...]:
    return tuple(_value_order(v) for v in pt)


def _fmt(v: Any) -> str:
    return f"{v:g}" if _num(v) else str(v)


# -- plots


def plot_all(s: Summary, folder: Path, stem: str) -> list[Path]:
    """The PNGs: `stem-rates.png` (collision and tumble rate over the first parameter, a
    line per condition; a heatmap per condition over the first two when there are two or
    more) and `stem-time.png` (mean control time likewise)."""
    folder.mkdir(parents=True, exist_ok=True)
    if len(s.paths) >= 2:
        return [
            _save(_heatmaps(s, "collision_rate", "collision rate", "Reds"),
                  folder / f"{stem}-collision.png"),
            _save(_heatmaps(s, "tumble_rate", "tumble rate", "Oranges"),
                  folder / f"{stem}-tumble.png"),
            _save(_heatmaps(s, "mean_time", "mean control time (s)", "viridis"),
                  folder / f"{stem}-time.png"),
        ]  # fmt: skip
    return [
        _save(_rate_lines(s), folder / f"{stem}-rates.png"),
        _save(_time_lines(s), folder / f"{stem}-time.png"),
    ]


def _x(s: Summary) -> tuple[str, list[Any]]:
    if not s.paths:
        return "", ["all"]
    return s.paths[0], list(s.levels[s.paths[0]])


def _at(s: Summary, cond: str, path: str, v: Any) -> Counts:
    return s.group(cond, {path: v} if path else None)


def _positions(xs: list[Any]) -> tuple[list[float], list[str] | None]:
    if all(_num(v) for v in xs):
        return [float(v) for v in xs], None
    return [float(i) for i in range(len(xs))], [str(v) for v in xs]


def _rate_lines(s: Summary) -> Figure:
    from matplotlib.figure import Figure

    path, xs = _x(s)
    pos, labels = _positions(xs)
    fig = Figure(figsize=(9, 4), layout="constrained")
    for ax, what, title in zip(fig.subplots(1, 2), ("collision_rate", "tumble_rate"),
                               ("collision rate", "tumble rate"), strict=True):  # fmt: skip
        for c in s.conditions:
            ys = [getattr(_at(s, c, path, v), what) for v in xs]
            ax.plot(pos, ys, marker="o", label=c, color=COLOURS.get(c))
        ax.set_title(title)
        ax.set_xlabel(path or "")
        ax.set_ylim(-0.03, 1.03)
        if labels:
            ax.set_xticks(pos, labels)
        ax.legend()
    return fig


def _time_lines(s: Summary) -> Figure:
    from matplotlib.figure import Figure

    path, xs = _x(s)
    pos, labels = _positions(xs)
    fig = Figure(figsize=(5, 4), layout="constrained")
    ax = fig.subplots()
    for c in s.conditions:
        ys = [_at(s, c, path, v).mean_time for v in xs]
        ax.plot(pos, [math.nan if y is None else y for y in ys], marker="o", label=c,
                color=COLOURS.get(c))  # fmt: skip
    ax.set_title("mean control time of finished trials")
    ax.set_xlabel(path)
    ax.set_ylabel("s")
    if labels:
        ax.set_xticks(pos, labels)
    ax.legend()
    return fig


def _heatmaps(s: Summary, what: str, title: str, cmap: str) -> Figure:
    """A heatmap per condition over the first two parameters (others pooled); refused
    or empty cells marked -."""
    import numpy as np
    from matplotlib.figure import Figure

    px, py = s.paths[0], s.paths[1]
    xs, ys = list(s.levels[px]), list(s.levels[py])
    n = len(s.conditions)
    fig = Figure(figsize=(3.2 * n + 1.4, 3.8), layout="constrained")
    axes = fig.subplots(1, n, squeeze=False)[0]
    rate = what != "mean_time"
    image = None
    for ax, c in zip(axes, s.conditions, strict=True):
        grid = np.full((len(ys), len(xs)), np.nan)
        for j, vy in enumerate(ys):
            for i, vx in enumerate(xs):
                got = getattr(s.group(c, {px: vx, py: vy}), what)
                grid[j, i] = math.nan if got is None else got
        image = ax.imshow(grid, origin="lower", cmap=cmap, aspect="auto",
                          vmin=0.0 if rate else None, vmax=1.0 if rate else None)  # fmt: skip
        for (j, i), v in np.ndenumerate(grid):
            label = "-" if not math.isfinite(v) else (f"{v:.0%}" if rate else f"{v:.1f}")
            ax.text(i, j, label, ha="center", va="center", fontsize=8)
        ax.set_xticks(range(len(xs)), [_fmt(v) for v in xs], rotation=45)
        ax.set_yticks(range(len(ys)), [_fmt(v) for v in ys])
        ax.set_xlabel(px)
        ax.set_ylabel(py)
        ax.set_title(c)
    if image is not None:
        fig.colorbar(image, ax=list(axes), label=title)
    pooled = s.paths[2:]
    fig.suptitle(title + (f" (pooled over {', '.join(pooled)})" if pooled else ""))
    return fig


def _save(fig: Figure, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)  # the Agg canvas directly: no pyplot, no global backend state
    try:
        fig.savefig(path, format="png", dpi=110)
    except OSError as exc:
        raise LogError(str(path), f"cannot write figure: {exc.strerror or exc}") from exc
    return path
