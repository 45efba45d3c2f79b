"""Fig. 10 (control time per operator and condition) and Fig. 7-9 panels of one trial (PNG)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Polygon

from schemas.config import Config
from schemas.errors import LogError
from services.analysis.table import STALLED, TIMED_OUT, TITLES, Study, operator_name
from services.analysis.trial import Trial, column
from services.safety.rules import Occurrence

COLOURS = {"a1": "#7f7f7f", "a2": "#1f77b4", "a3": "#2ca02c", "a4": "#9467bd"}
LEGEND_ROW = 0.09  # of Fig. 10's tallest bar: the height one legend row takes above it


def _save(fig: Figure, path: Path) -> Path:
    # The Agg canvas directly: no pyplot, no global backend state.
    FigureCanvasAgg(fig)
    try:
        fig.savefig(path, format="png", dpi=120)
    except OSError as exc:
        raise LogError(str(path), f"cannot write figure: {exc.strerror or exc}") from exc
    return path


def unfinished_mark(study: Study, op: str, cond: str) -> tuple[str, float] | None:
    """S, T or ST and the longest duration (s) of the cell's stalled / timed-out trials;
    None when it has none."""
    mine = [r.metrics for r in study.rows if r.operator == op and r.condition == cond]
    lost = [mt for mt in mine if mt.outcome in ("stalled", "timed_out")]
    if not lost:
        return None
    letters = (STALLED if any(mt.outcome == "stalled" for mt in lost) else "") + (
        TIMED_OUT if any(mt.outcome == "timed_out" for mt in lost) else ""
    )
    return letters, max(mt.duration for mt in lost)


def fig10_figure(study: Study) -> Figure:
    """Grouped bars of control time (s): operators × conditions. A cell's stalled / timed-out
    trials add a dotted bar at their duration lettered S / T; a cell whose trials all
    collided short of the goal gets a hatched DNF bar above the rest."""
    fig = Figure(figsize=(max(6.0, 0.9 * len(study.operators) + 2.0), 4.0))
    ax = fig.add_subplot()
    marks = {k: unfinished_mark(study, *k) for k in study.cells}
    heights = [c.control_time for c in study.cells.values() if c.control_time is not None]
    heights += [mk[1] for mk in marks.values() if mk is not None]
    dnf_height = 1.1 * max(heights) if heights else 1.0
    k = max(len(study.conditions), 1)
    width = 0.8 / k
    x = np.arange(len(study.operators), dtype=np.float64)
    for j, cond in enumerate(study.conditions):
        offs = x - 0.4 + width * (j + 0.5)
        for i, op in enumerate(study.operators):
            cell = study.cells.get((op, cond))
            if cell is None:
                continue
            mark = marks[(op, cond)]
            if cell.control_time is not None:
                ax.bar(offs[i], cell.control_time, width, color=COLOURS[cond])
            if mark is not None:
                letters, duration = mark
                ax.bar(offs[i], duration, width, fill=False, hatch="..",
                       edgecolor=COLOURS[cond])  # fmt: skip
                top = max(duration, cell.control_time or 0.0)
                ax.text(offs[i], top, letters, ha="center", va="bottom", fontsize=8,
                        fontweight="bold")  # fmt: skip
            elif cell.control_time is None:
                ax.bar(offs[i], dnf_height, width, fill=False, hatch="//",
                       edgecolor=COLOURS[cond])  # fmt: skip
                ax.text(offs[i], dnf_height, "DNF", ha="center", va="bottom", fontsize=7)
    handles = [Patch(color=COLOURS[c], label=TITLES[c]) for c in study.conditions]
    handles.append(Patch(fill=False, hatch="//", label="did not finish (collided)"))
    if any(mk is not None for mk in marks.values()):
        label = f"{STALLED}: stalled, {TIMED_OUT}: timed out (at its duration)"
        handles.append(Patch(fill=False, hatch="..", label=label))
    ax.legend(handles=handles, fontsize=8, loc="upper right")
    ax.set_xticks(x, [operator_name(op) for op in study.operators])
    ax.set_xlabel("Operator")
    ax.set_ylabel("Control time [s]")
    # Headroom for the legend's rows, so it does not cover the tallest bars or their letters.
    ax.set_ylim(0.0, dnf_height * (1.15 + LEGEND_ROW * len(handles)))
    ax.set_title("Fig. 10. Required time to pass through the course")
    fig.tight_layout()
    return fig


def fig10(study: Study, path: Path) -> Path:
    """Fig. 10 (fig10_figure) as a PNG at `path`."""
    return _save(fig10_figure(study), path)


def _at(t: npt.NDArray[np.float64], values: npt.NDArray[np.float64], when: float) -> float:
    return float(np.interp(when, t, values))


ACCEL_SPAN = 4.0  # the acceleration panel spans ± this many v̇max, as the paper's Fig. 7-9


def accel_panel(
    ax: Any, t: npt.NDArray[np.float64], a: npt.NDArray[np.float64], vmax: float
) -> int:
    """Panel (b): acceleration with the ±v̇max lines, scaled to ±ACCEL_SPAN·v̇max. Samples
    beyond (a wall impact: a one-step spike of hundreds of m/s²) are drawn at the edge and
    marked with their value, instead of flattening every other sample to a line. Returns
    how many samples were clipped."""
    span = ACCEL_SPAN * vmax
    clipped = np.clip(a, -span, span)
    out = np.abs(a) > span
    ax.plot(t, clipped, lw=0.8)
    for sign in (1.0, -1.0):
        ax.axhline(sign * vmax, color="k", ls="--", lw=0.8)
    if out.any():
        ax.plot(t[out], clipped[out], ls="none", marker="v", color="red", ms=6,
                label=f"beyond ±{span:.1f} m/s² (clipped)")  # fmt: skip
        worst = int(np.argmax(np.abs(np.where(out, a, 0.0))))
        ax.annotate(f"{a[worst]:.0f} m/s²", (t[worst], clipped[worst]), fontsize=8,
                    color="red", xytext=(4, -12 if a[worst] < 0 else 4),
                    textcoords="offset points")  # fmt: skip
        ax.legend(fontsize=8, loc="upper right")
    ax.set_ylim(-1.08 * span, 1.08 * span)
    ax.set(xlabel="Time [s]", ylabel="Acceleration [m/s²]",
           title=f"(b) acceleration, ±v̇max = {vmax:.2f} m/s²")  # fmt: skip
    return int(np.count_nonzero(out))


def trial_figure(trial: Trial, occurrences: Sequence[Occurrence], cfg: Config, path: Path) -> Path:
    """Fig. 7-9 panels: (a) u_l, u_r; (b) acceleration with ±v̇max; (c) φ; (d) the path."""
    if not trial.truth:
        raise LogError(str(trial.path), f"no truth messages on mrc/{trial.info.robot}/truth")
    fig = Figure(figsize=(11.0, 8.0))
    ax_u, ax_a, ax_phi, ax_xy = (fig.add_subplot(2, 2, i) for i in range(1, 5))
    i = trial.info
    fig.suptitle(f"{i.run_id}: operator {i.operator}, {TITLES[i.condition]}")
    start = trial.start_t

    rt = column(trial.reference, "t") - start
    ax_u.plot(rt, column(trial.reference, "u_l"), label="$u_l$")
    ax_u.plot(rt, column(trial.reference, "u_r"), label="$u_r$")
    ax_u.set(xlabel="Time [s]", ylabel="Input [N]", title="(a) operator input")
    ax_u.legend(fontsize=8)

    tt = column(trial.truth, "t") - start
    x, y = column(trial.truth, "x"), column(trial.truth, "y")
    vmax = cfg.accel_limit
    accel_panel(ax_a, tt, column(trial.truth, "accel"), vmax)
    ax_phi.plot(tt, np.degrees(column(trial.truth, "phi")))
    ax_phi.set(xlabel="Time [s]", ylabel="φ [deg]", title="(c) orientation")

    marked = [o for o in occurrences if o.phase != "end" and o.kind != "slip"]
    for o in marked:
        colour = "red" if o.kind == "collision" else "orange"
        ax_a.axvline(o.t - start, color=colour, lw=0.8, ls=":")

    for wall in trial.course.walls:
        w = np.asarray(wall)
        ax_xy.plot(w[:, 0], w[:, 1], color="k", lw=1.5)
    for poly in trial.course.obstacles:
        ax_xy.add_patch(Polygon(np.asarray(poly), closed=True, color="0.6"))
    g = np.asarray(trial.course.goal)
    ax_xy.plot(g[:, 0], g[:, 1], color="green", lw=2.0, label="goal")
    ax_xy.plot(x, y, color="C0", lw=1.0, label="path")
    styles = {"collision": ("x", "red"), "tumble_onset": ("^", "orange"), "toppled": ("*", "m")}
    shown: set[str] = set()
    tabs = column(trial.truth, "t")
    for o in marked:
        marker, colour = styles[o.kind]
        label = None if o.kind in shown else o.kind.replace("_", " ")
        shown.add(o.kind)
        ax_xy.plot(_at(tabs, x, o.t), _at(tabs, y, o.t), marker=marker, color=colour, ms=9,
                   ls="none", label=label)  # fmt: skip
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.set(xlabel="x [m]", ylabel="y [m]", title="(d) path")
    ax_xy.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)
