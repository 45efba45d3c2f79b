"""`mrc sweep`: a parameter study on the in-process runner (docs/sweep.md)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from mrc_cli.app import app, handles_errors
from mrc_cli.options import ConfigOpt

if TYPE_CHECKING:
    from services.sweep.spec import SweepArgs

sweep_app = typer.Typer(
    name="sweep",
    help="Parameter studies: vary Config fields over operators × conditions × courses × seeds.",
    add_completion=False,
    invoke_without_command=True,
    no_args_is_help=True,
)
app.add_typer(sweep_app, name="sweep")

SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        help="PATH=START:STOP:COUNT (inclusive range) or PATH=V1,V2,... for a Config field, "
        "e.g. reference.alpha=2:8:7 (repeat for more axes)",
    ),
]
RandomOpt = Annotated[
    int | None,
    typer.Option("--random", min=0, help="sample K points of the ranges' box, not the grid"),
]
RandomSeedOpt = Annotated[int | None, typer.Option("--random-seed", help="seed of --random")]
OperatorsOpt = Annotated[
    str | None,
    typer.Option("--operators", help="as mrc experiment: 10, 1,4,7 or script:FILE (default 10)"),
]
ConditionsOpt = Annotated[str | None, typer.Option("--conditions", help="default a1,a2,a3,a4")]
CourseOpt = Annotated[
    list[str] | None,
    typer.Option("--course", help="course name or file (repeatable; default corridor)"),
]
SeedsOpt = Annotated[str | None, typer.Option("--seeds", help="1,2,5 or 1-4 (default 1)")]
FileOpt = Annotated[
    Path | None, typer.Option("--file", help="sweep file (TOML or YAML, docs/sweep.md)")
]
OutOpt = Annotated[
    Path | None,
    typer.Option("--out", help="the table, .parquet or .csv (default runs/sweep.parquet)"),
]
WorkersOpt = Annotated[
    int | None, typer.Option("--workers", min=1, help="local worker processes (default: cores)")
]
DaskOpt = Annotated[
    str | None,
    typer.Option("--dask", help="tcp://HOST:8786 (a running scheduler) or local:N (LocalCluster)"),
]
BatchOpt = Annotated[
    int | None,
    typer.Option("--batch", min=0, help="robots per task (default 0: a point and course each)"),
]
LogsOpt = Annotated[
    Path | None, typer.Option("--logs", help="also write the MCAP of chosen trials here")
]
LogTrialsOpt = Annotated[
    str,
    typer.Option("--log-trials", help="run ids to log with --logs, a glob (e.g. '*-op01-a2')"),
]
ForceOpt = Annotated[
    bool,
    typer.Option("--force", help="run points that fail Eq. (15) or passability (marked forced)"),
]
DryRunOpt = Annotated[
    bool, typer.Option("--dry-run", help="check the sweep and print its plan; run nothing")
]


@sweep_app.callback()
@handles_errors
def sweep(
    ctx: typer.Context,
    sets: SetOpt = None,
    random: RandomOpt = None,
    random_seed: RandomSeedOpt = None,
    operators: OperatorsOpt = None,
    conditions: ConditionsOpt = None,
    course: CourseOpt = None,
    seeds: SeedsOpt = None,
    file: FileOpt = None,
    out: OutOpt = None,
    workers: WorkersOpt = None,
    dask: DaskOpt = None,
    batch: BatchOpt = None,
    logs: LogsOpt = None,
    log_trials: LogTrialsOpt = "*",
    config: ConfigOpt = None,
    force: ForceOpt = False,
    dry_run: DryRunOpt = False,
) -> None:
    """Run a sweep (or `mrc sweep run FILE`, `mrc sweep report TABLE`): a row per trial in
    --out; rerun the same sweep into the same table to run only its missing rows."""
    if ctx.invoked_subcommand is not None:
        return
    args = _args(sets, random, random_seed, operators, conditions, course, seeds, batch)
    _run(args, file, out, workers, dask, logs, log_trials, config, force, dry_run)


@sweep_app.command("run")
@handles_errors
def run(
    file: Annotated[Path, typer.Argument(help="sweep file (TOML or YAML)")],
    sets: SetOpt = None,
    random: RandomOpt = None,
    random_seed: RandomSeedOpt = None,
    operators: OperatorsOpt = None,
    conditions: ConditionsOpt = None,
    course: CourseOpt = None,
    seeds: SeedsOpt = None,
    out: OutOpt = None,
    workers: WorkersOpt = None,
    dask: DaskOpt = None,
    batch: BatchOpt = None,
    logs: LogsOpt = None,
    log_trials: LogTrialsOpt = "*",
    config: ConfigOpt = None,
    force: ForceOpt = False,
    dry_run: DryRunOpt = False,
) -> None:
    """Run the sweep of a file; options given here override its keys."""
    args = _args(sets, random, random_seed, operators, conditions, course, seeds, batch)
    _run(args, file, out, workers, dask, logs, log_trials, config, force, dry_run)


@sweep_app.command("report")
@handles_errors
def report(
    table: Annotated[Path, typer.Argument(help="a sweep's table (.parquet or .csv)")],
    plots: Annotated[
        Path | None,
        typer.Option("--plots", help="folder of the PNGs (default: beside the table)"),
    ] = None,
) -> None:
    """Counts per parameter value and condition (Table 2 style), and PNG plots.

    The plots: collision and tumble rate over one or two swept parameters, control time."""
    from rich.console import Console

    from services.sweep.report import plot_all, summarise, summary_tables

    summary = summarise(table)
    console = Console()
    for t in summary_tables(summary):
        console.print(t)
    folder = plots or table.parent
    for png in plot_all(summary, folder, table.stem):
        typer.echo(f"wrote {png}", err=True)


def _args(
    sets: list[str] | None,
    random: int | None,
    random_seed: int | None,
    operators: str | None,
    conditions: str | None,
    course: list[str] | None,
    seeds: str | None,
    batch: int | None,
) -> SweepArgs:
    from services.sweep.spec import SweepArgs

    return SweepArgs(
        sets=tuple(sets or ()), random=random, random_seed=random_seed, operators=operators,
        conditions=conditions, courses=tuple(course or ()), seeds=seeds, batch=batch,
    )  # fmt: skip


def _run(
    args: SweepArgs,
    file: Path | None,
    out: Path | None,
    workers: int | None,
    dask: str | None,
    logs: Path | None,
    log_trials: str,
    config: Path | None,
    force: bool,
    dry_run: bool,
) -> None:
    import time

    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from schemas.config import load_config
    from services.sweep.executors import executor
    from services.sweep.plan import make_plan
    from services.sweep.run import LogChoice, SweepOptions, run_sweep
    from services.sweep.spec import build_spec, read_sweep_file
    from services.sweep.table import check_suffix

    sweep_file = read_sweep_file(file) if file is not None else None
    here = file.parent if file is not None else Path()
    if config is None and sweep_file is not None and sweep_file.config:
        config = here / sweep_file.config
    if out is None:
        out = here / sweep_file.out if sweep_file is not None and sweep_file.out else None
    table = out or Path("runs/sweep.parquet")
    check_suffix(table)
    source = str(file) if file is not None else "--set"
    spec = build_spec(args, sweep_file, source, load_config(config))
    ex = executor(workers, dask)  # refuses a bad --dask / --workers before the checks run
    plan = make_plan(spec, source, force)
    console = Console(stderr=True)
    refused = sum(t.status == "refused" for t in plan.trials)
    forced = sum(t.status == "forced" for t in plan.trials)
    console.print(
        f"sweep: {len({t.point for t in plan.trials})} points × {len(spec.courses)} course(s) "
        f"× {len(spec.seeds)} seed(s) × {len(spec.operators)} operators × "
        f"{len(spec.conditions)} conditions = {len(plan.trials)} trials; {refused} refused, "
        f"{forced} forced by a failed check; into {table} on {ex.name}"
    )
    for reason in sorted({t.reason for t in plan.trials if t.reason}):
        console.print(f"[yellow]{reason}", markup=True, highlight=False)
    if dry_run:
        return
    opts = SweepOptions(
        batch=spec.batch, logs=LogChoice(logs, log_trials) if logs is not None else None
    )
    with Progress(
        TextColumn("trials"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
        console=console,
    ) as progress:
        task = progress.add_task("trials", total=None, rate="")
        t0 = time.monotonic()

        def advance(done: int, total: int) -> None:
            rate = done / max(time.monotonic() - t0, 1e-9)
            progress.update(task, completed=done, total=total, rate=f"{rate:.2f} trials/s")

        result = run_sweep(plan, table, ex, opts, advance)
    console.print(
        f"ran {result.ran} trials in {result.batches} batches ({result.kept} already in the "
        f"table, {result.refused} refused rows added, {result.restarts} batches rerun after "
        f"a worker died); table {table} has {len(result.rows)} rows"
    )
    if result.logs:
        console.print(f"{len(result.logs)} trial logs in {logs}")
