"""Table 2 (collision / tumble per operator and condition), per-condition summaries, renderers."""

from __future__ import annotations

import csv
import io
import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from rich.console import Console
from rich.table import Table

from schemas.errors import LogError
from schemas.messages import CONDITIONS, Condition
from services.analysis.metrics import OUTCOMES, STALL_TIME, Outcome, TrialMetrics, trial_metrics
from services.analysis.stats import PairedTest, mean_sd, paired_wilcoxon
from services.analysis.trial import Trial, load_trial
from services.experiment.folder import study_folder, trial_files
from services.recorder.routing import ROLLING_PREFIX

Format = Literal["text", "md", "csv", "json"]
FORMATS: tuple[Format, ...] = ("text", "md", "csv", "json")
NO, YES, NONE = "○", "×", "–"
# Appended to both marks of a cell where a trial stalled / timed out (no collision, no goal),
# so that its ○ ○ does not read as a clean pass.
STALLED, TIMED_OUT = "S", "T"
LEGEND = (
    f"{NO}: did not occur, {YES}: occurred, {NONE}: no trial; "
    f"{STALLED}: stalled (no progress for {STALL_TIME:g} s while driving forward), "
    f"{TIMED_OUT}: timed out (neither finished nor stalled)"
)
TITLES: dict[str, str] = {
    "a1": "(a1) Manual control",
    "a2": "(a2) Obstacle avoidance",
    "a3": "(a3) Obstacle and tumble avoidance",
    "a4": "(a4) a3 + speed governor",
}
RECORD_FIELDS = (
    "file", "run_id", "operator", "condition", "collision", "tumble", "slip", "tumble_onset",
    "collisions", "finished", "control_time", "min_clearance", "peak_accel_ratio",
    "stick_reversals", "duration", "undecodable", "kind", "practice",
    "peak_horizontal_accel_ratio", "wheel_clearance_left", "wheel_clearance_right",
    "outcome", "stall_s", "stall_t",
)  # fmt: skip
PERSON = "participant:"  # the operator of a person's trial: participant:ID
KINDS = ("all", "people", "synthetic")
PAIRS: tuple[tuple[Condition, Condition], ...] = (("a1", "a2"), ("a2", "a3"), ("a3", "a4"))


@dataclass(frozen=True)
class TrialRow:
    """One trial's identity and metrics, as the report lists it."""

    file: str
    run_id: str
    operator: str
    condition: Condition
    metrics: TrialMetrics
    undecodable: int = 0  # messages of the read topics that failed to decode (skipped)
    practice: bool = False  # a person's practice trial: listed, left out of the tables

    @property
    def kind(self) -> str:
        """'people' for a person's trial, else 'synthetic'."""
        return "people" if self.operator.startswith(PERSON) else "synthetic"

    def record(self) -> dict[str, Any]:
        """Flat record for json / csv (control_time None when not finished)."""
        own = {"file": self.file, "run_id": self.run_id, "operator": self.operator,
               "condition": self.condition, "undecodable": self.undecodable,
               "kind": self.kind, "practice": self.practice}  # fmt: skip
        return {n: own[n] if n in own else getattr(self.metrics, n) for n in RECORD_FIELDS}


def row_of(trial: Trial, metrics: TrialMetrics) -> TrialRow:
    """The report row of a loaded trial."""
    i = trial.info
    bad = sum(trial.undecodable.values())
    return TrialRow(str(trial.path), i.run_id, i.operator, i.condition, metrics, bad, i.practice)


@dataclass(frozen=True)
class Cell:
    """Table 2 cell pair of one operator and condition (× if any of its trials had it).

    finished: trials that reached the goal (collided or not), the n of control_time;
    stalled / timed_out: trials of those outcomes."""

    trials: int
    collision: bool
    tumble: bool
    finished: int
    control_time: float | None  # s, mean over the finished trials
    stalled: int = 0
    timed_out: int = 0


@dataclass(frozen=True)
class ConditionSummary:
    """Counts of trials with each occurrence, finishers, and control time mean ± sd (s).

    finished: trials that reached the goal (collided or not), the n of the mean; outcomes:
    trials of each of OUTCOMES (they add up to `trials`)."""

    condition: Condition
    trials: int
    collisions: int
    tumbles: int
    slips: int
    finished: int
    mean_time: float | None
    sd_time: float | None
    outcomes: Mapping[Outcome, int] = field(default_factory=lambda: dict.fromkeys(OUTCOMES, 0))


@dataclass(frozen=True)
class Study:
    """Everything the report prints, computed from the rows."""

    rows: tuple[TrialRow, ...]
    operators: tuple[str, ...]
    conditions: tuple[Condition, ...]
    cells: Mapping[tuple[str, Condition], Cell]
    summaries: tuple[ConditionSummary, ...]
    tests: tuple[PairedTest, ...]
    bad: tuple[tuple[str, str], ...] = field(default=())  # (file, reason) skipped


def natural_key(text: str) -> tuple[tuple[int, int | str], ...]:
    """Sort key that puts operator 2 before operator 10."""
    return tuple((0, int(p)) if p.isdigit() else (1, p) for p in re.split(r"(\d+)", text) if p)


def build_study(rows: Iterable[TrialRow], bad: Sequence[tuple[str, str]] = ()) -> Study:
    """Table 2 cells, per-condition summaries and paired tests of `rows`."""
    rows = tuple(rows)
    operators = tuple(sorted({r.operator for r in rows}, key=natural_key))
    conditions = tuple(c for c in CONDITIONS if any(r.condition == c for r in rows))
    cells: dict[tuple[str, Condition], Cell] = {}
    for op in operators:
        for cond in conditions:
            mine = [r.metrics for r in rows if r.operator == op and r.condition == cond]
            if not mine:
                continue
            times = [mt.control_time for mt in mine if mt.control_time is not None]
            cells[(op, cond)] = Cell(
                trials=len(mine),
                collision=any(mt.collision for mt in mine),
                tumble=any(mt.tumble for mt in mine),
                finished=len(times),
                control_time=mean_sd(times)[0],
                stalled=sum(mt.outcome == "stalled" for mt in mine),
                timed_out=sum(mt.outcome == "timed_out" for mt in mine),
            )
    summaries = []
    for cond in conditions:
        mine = [r.metrics for r in rows if r.condition == cond]
        times = [mt.control_time for mt in mine if mt.control_time is not None]
        mean, sd = mean_sd(times)
        summaries.append(
            ConditionSummary(
                condition=cond,
                trials=len(mine),
                collisions=sum(mt.collision for mt in mine),
                tumbles=sum(mt.tumble for mt in mine),
                slips=sum(mt.slip for mt in mine),
                finished=len(times),
                mean_time=mean,
                sd_time=sd,
                outcomes=outcome_counts(mine),
            )
        )
    tests = []
    for a, b in PAIRS:
        if a in conditions and b in conditions:
            tests.append(
                paired_wilcoxon(a, b, _times(cells, operators, a), _times(cells, operators, b))
            )
    return Study(rows, operators, conditions, cells, tuple(summaries), tuple(tests), tuple(bad))


def outcome_counts(metrics: Iterable[TrialMetrics]) -> dict[Outcome, int]:
    """How many of `metrics` had each of OUTCOMES, in that order."""
    counts = dict.fromkeys(OUTCOMES, 0)
    for mt in metrics:
        counts[mt.outcome] += 1
    return counts


def _times(
    cells: Mapping[tuple[str, Condition], Cell], operators: Sequence[str], cond: Condition
) -> dict[str, float]:
    out = {}
    for op in operators:
        cell = cells.get((op, cond))
        if cell is not None and cell.control_time is not None:
            out[op] = cell.control_time
    return out


def operator_name(op: str) -> str:
    """How the tables name an operator: synthetic profiles by number, people by id."""
    return f"{op[len(PERSON) :]} (person)" if op.startswith(PERSON) else op


def _mark(flag: bool) -> str:
    return YES if flag else NO


def cell_marks(cell: Cell) -> list[str]:
    """The collision and tumble marks of a cell, each followed by S / T when any of its
    trials stalled / timed out."""
    tail = (STALLED if cell.stalled else "") + (TIMED_OUT if cell.timed_out else "")
    return [_mark(cell.collision) + tail, _mark(cell.tumble) + tail]


def table2_rows(study: Study) -> list[list[str]]:
    """Table 2 body: operator, then collision and tumble marks per condition."""
    out = []
    for op in study.operators:
        line = [operator_name(op)]
        for cond in study.conditions:
            cell = study.cells.get((op, cond))
            line += [NONE, NONE] if cell is None else cell_marks(cell)
        out.append(line)
    return out


def _time_text(s: ConditionSummary) -> str:
    if s.mean_time is None:
        return NONE
    sd = f" ± {s.sd_time:.2f}" if s.sd_time is not None else ""
    return f"{s.mean_time:.2f}{sd} s"


def _test_text(t: PairedTest) -> str:
    head = f"{t.a} vs {t.b}: n = {t.n}"
    if t.p is None:
        return f"{head}, {t.note}"
    med = f", median {t.b} − {t.a} = {t.median_diff:+.2f} s" if t.median_diff is not None else ""
    return f"{head}, W = {t.statistic:g}, p = {t.p:.4g}{med}"


# "reached goal": the trials behind the control time, collided ones too.
SUMMARY_HEAD = (
    "condition", "trials", "collisions", "tumbles", "slips", "reached goal", "control time",
)  # fmt: skip
OUTCOME_HEAD = ("condition", "trials", "finished", "collided", "stalled", "timed out")


def _summary_cells(s: ConditionSummary) -> list[str]:
    return [
        TITLES[s.condition],
        str(s.trials),
        str(s.collisions),
        str(s.tumbles),
        str(s.slips),
        str(s.finished),
        _time_text(s),
    ]


def _outcome_cells(s: ConditionSummary) -> list[str]:
    return [TITLES[s.condition], str(s.trials), *(str(s.outcomes[o]) for o in OUTCOMES)]


def _text_table(title: str, head: Sequence[str], rows: Iterable[Sequence[str]]) -> Table:
    out = Table(title=title)
    for i, name in enumerate(head):
        out.add_column(name, justify="left" if i == 0 else "right")
    for line in rows:
        out.add_row(*line)
    return out


def _md_table(head: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = [_md_row(head), _md_row(["---"] + ["---:"] * (len(head) - 1))]
    return lines + [_md_row(line) for line in rows]


def render_text(study: Study, width: int = 120) -> str:
    """rich tables, as plain text."""
    buf = io.StringIO()
    console = Console(file=buf, width=width, color_system=None, force_terminal=False)
    t2 = Table(title="Table 2. Collision and tumble per operator and condition",
               caption=LEGEND)  # fmt: skip
    t2.add_column("Operator", justify="right")
    for cond in study.conditions:
        t2.add_column(f"{TITLES[cond]}\nCollision", justify="center")
        t2.add_column("\nTumble", justify="center")
    for line in table2_rows(study):
        t2.add_row(*line)
    console.print(t2)
    console.print(_text_table("Per condition", SUMMARY_HEAD, map(_summary_cells, study.summaries)))
    console.print(
        _text_table("Outcome per condition", OUTCOME_HEAD, map(_outcome_cells, study.summaries))
    )
    console.print("Wilcoxon signed-rank, control time paired by operator:")
    for t in study.tests:
        console.print(f"  {_test_text(t)}")
    for file, reason in study.bad:
        console.print(f"skipped {file}: {reason}")
    return buf.getvalue()


def _md_row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def render_markdown(study: Study) -> str:
    """Table 2, the summaries and the tests as GitHub markdown."""
    head = ["Operator"]
    for cond in study.conditions:
        head += [f"{TITLES[cond]} Collision", f"{cond} Tumble"]
    lines = ["## Table 2", "", _md_row(head), _md_row(["---:"] + [":---:"] * (len(head) - 1))]
    lines += [_md_row(line) for line in table2_rows(study)]
    lines += [
        "",
        LEGEND,
        "",
        "## Per condition",
        "",
    ]
    lines += _md_table(SUMMARY_HEAD, map(_summary_cells, study.summaries))
    lines += ["", "## Outcome per condition", ""]
    lines += _md_table(OUTCOME_HEAD, map(_outcome_cells, study.summaries))
    lines += ["", "## Wilcoxon signed-rank (control time, paired by operator)", ""]
    lines += [f"- {_test_text(t)}" for t in study.tests]
    if study.bad:
        lines += ["", "## Skipped files", ""] + [f"- {f}: {r}" for f, r in study.bad]
    return "\n".join(lines) + "\n"


def _csv_value(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def render_csv(study: Study) -> str:
    """One row per trial (empty control_time when not finished)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(RECORD_FIELDS)
    for row in study.rows:
        rec = row.record()
        w.writerow([_csv_value(rec[n]) for n in RECORD_FIELDS])
    return buf.getvalue()


def summary_data(study: Study) -> dict[str, Any]:
    """The study's summary as JSON-ready data."""
    table2: dict[str, dict[str, Any]] = {}
    for (op, cond), cell in study.cells.items():
        table2.setdefault(op, {})[cond] = {
            "collision": cell.collision,
            "tumble": cell.tumble,
            "trials": cell.trials,
            "finished": cell.finished,
            "control_time": cell.control_time,
            "stalled": cell.stalled,
            "timed_out": cell.timed_out,
        }
    return {
        "operators": list(study.operators),
        "conditions": list(study.conditions),
        "table2": table2,
        "per_condition": {
            s.condition: {
                "trials": s.trials,
                "collisions": s.collisions,
                "tumbles": s.tumbles,
                "slips": s.slips,
                "finished": s.finished,
                "mean_control_time": s.mean_time,
                "sd_control_time": s.sd_time,
                "outcomes": dict(s.outcomes),
            }
            for s in study.summaries
        },
        "tests": [
            {
                "a": t.a,
                "b": t.b,
                "n": t.n,
                "operators": list(t.operators),
                "median_diff": t.median_diff,
                "statistic": t.statistic,
                "p": t.p,
                "note": t.note,
            }
            for t in study.tests
        ],
        "bad": [{"file": f, "reason": r} for f, r in study.bad],
    }


def render_json(study: Study) -> str:
    """{"trials": [...], "summary": {...}}."""
    data = {"trials": [r.record() for r in study.rows], "summary": summary_data(study)}
    return json.dumps(data, indent=2, ensure_ascii=False) + "\n"


def render(study: Study, fmt: Format) -> str:
    """The study in one of FORMATS."""
    if fmt == "text":
        return render_text(study)
    if fmt == "md":
        return render_markdown(study)
    if fmt == "csv":
        return render_csv(study)
    return render_json(study)


def collect_logs(paths: Iterable[Path]) -> list[Path]:
    """The files named, and the trial logs of each directory named, in order.

    A study's folder (`mrc experiment` writes one per study, with a manifest) gives exactly
    the trials its manifest names; a folder of studies gives its `latest` study. In any
    other directory, every log directly inside it but the recorder's files of messages
    outside any trial (`rec-*.mcap`, which can be named explicitly to be read).
    """
    out: list[Path] = []
    for p in paths:
        if p.is_dir():
            study = study_folder(p)
            if study is not None:
                out += trial_files(study)
                continue
            found = sorted(f for f in p.glob("*.mcap") if not f.name.startswith(ROLLING_PREFIX))
            if not found:
                raise LogError(str(p), "no .mcap files in this directory")
            out += found
        elif p.exists():
            out.append(p)
        else:
            raise LogError(str(p), "no such file or directory")
    return out


def load_study(
    files: Iterable[Path], skip_bad: bool = False, kind: str = "all", practice: bool = False
) -> Study:
    """Load each log and compute its metrics; a bad file raises LogError unless `skip_bad`.

    `kind`: all, people (participants' trials) or synthetic; practice trials only when
    `practice`."""
    if kind not in KINDS:
        raise ValueError(f"kind '{kind}' is not one of {', '.join(KINDS)}")
    files = list(files)
    rows: list[TrialRow] = []
    bad: list[tuple[str, str]] = []
    left_out = 0
    for path in files:
        try:
            trial = load_trial(path)
            row = row_of(trial, trial_metrics(trial))
        except LogError as exc:
            if not skip_bad:
                raise
            bad.append((exc.path, exc.reason))
            continue
        if (kind in ("all", row.kind)) and (practice or not row.practice):
            rows.append(row)
        else:
            left_out += 1
    if not rows and left_out:
        what = f"kind {kind}" + ("" if practice else ", practice trials left out")
        raise LogError(", ".join(str(f) for f in files), f"no trial is left ({what})")
    if not rows:
        raise LogError(", ".join(f for f, _ in bad) or "<none>", "no readable trial logs")
    return build_study(rows, bad)
