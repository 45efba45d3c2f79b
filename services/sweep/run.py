"""Run a sweep into its table, resuming: rows already in the table are not run again.

The thin shell over the pure parts: read the table, plan what is missing, hand the batches
to an executor, write the table (merged, sorted by key) after every batch.
"""

from __future__ import annotations

import fnmatch
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from schemas.errors import LogError
from services.sweep.batch import BatchResult, Row, trial_row
from services.sweep.executors import Executor
from services.sweep.plan import PlannedTrial, SweepPlan, batches, with_die_once
from services.sweep.table import (
    key_of,
    parameter_columns,
    read_table_rows,
    sort_rows,
    write_table,
)

# (trials done, trials to run) after each batch
OnProgress = Callable[[int, int], None]


@dataclass(frozen=True)
class LogChoice:
    """Which trials also get an MCAP: run ids matching `pattern` (fnmatch), into `out`."""

    out: Path
    pattern: str = "*"


@dataclass(frozen=True)
class SweepOptions:
    batch: int = 0  # robots per batch, 0: a point and course each
    logs: LogChoice | None = None
    die_once: str = ""  # test hook: see services.sweep.plan.Batch


@dataclass
class SweepOutcome:
    """What a run did: rows of the whole table, trials it ran now, trials already in the
    table, refused ones added, batches, and batches run again after a worker died."""

    rows: list[Row]
    ran: int = 0
    kept: int = 0
    refused: int = 0
    batches: int = 0
    restarts: int = 0
    seconds: float = 0.0  # summed batch wall time (s)
    logs: list[str] = field(default_factory=list)


def existing_rows(table: Path, paths: tuple[str, ...]) -> list[Row]:
    """The rows already in `table` (none if it does not exist); LogError if its swept
    columns are not this sweep's."""
    if not table.exists():
        return []
    names, rows = read_table_rows(table)
    have = parameter_columns(names)
    if sorted(have) != sorted(paths):
        raise LogError(
            str(table),
            f"holds a sweep over {', '.join(have) or 'no parameter'}, not over "
            f"{', '.join(paths) or 'no parameter'}: write this sweep to another --out",
        )
    return rows


def missing(plan: SweepPlan, rows: list[Row]) -> list[PlannedTrial]:
    """The plan's trials whose key is not in `rows`."""
    have = {key_of(r, plan.paths) for r in rows}
    return [t for t in plan.trials if t.key not in have]


def run_sweep(
    plan: SweepPlan,
    table: Path,
    ex: Executor,
    opts: SweepOptions | None = None,
    on_progress: OnProgress | None = None,
) -> SweepOutcome:
    """Run the trials of `plan` not yet in `table`, writing it after every batch."""
    opts = opts or SweepOptions()
    old = existing_rows(table, plan.paths)
    todo = missing(plan, old)
    refused = [trial_row(t, None) for t in todo if t.status == "refused"]
    log_dir, chosen = "", frozenset[str]()
    if opts.logs is not None:
        log_dir = str(opts.logs.out)
        chosen = frozenset(
            t.run_id for t in todo if fnmatch.fnmatchcase(t.run_id, opts.logs.pattern)
        )
    bs = batches(plan, todo, opts.batch, log_dir, chosen)
    if opts.die_once:
        bs = with_die_once(bs, opts.die_once)
    out = SweepOutcome(rows=[*old, *refused], kept=len(old), refused=len(refused), batches=len(bs))
    total = sum(len(b.trials) for b in bs)
    if refused or not bs:
        write_table(table, sort_rows(out.rows, plan.paths), plan.paths)
    if on_progress is not None:
        on_progress(0, total)

    def done(result: BatchResult) -> None:
        out.rows.extend(result.rows)
        out.ran += len(result.rows)
        out.seconds += result.seconds
        out.logs.extend(result.logs)
        write_table(table, sort_rows(out.rows, plan.paths), plan.paths)
        if on_progress is not None:
            on_progress(out.ran, total)

    ex.run(bs, done)
    out.restarts = ex.restarts
    out.rows = sort_rows(out.rows, plan.paths)
    return out
