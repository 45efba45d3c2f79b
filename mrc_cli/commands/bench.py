"""`mrc bench`: measure the real system (router, services, recorder, report) against
baselines taken in the same run; print a table per benchmark, or JSON."""

from __future__ import annotations

import dataclasses
import json
import shutil
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from mrc_cli.app import app, fail, handles_errors

if TYPE_CHECKING:
    from rich.table import Table

    from services.bench.startup import StartupResult

Which = Annotated[
    str,
    typer.Argument(
        help="startup | latency | loop | lockstep | batch | recorder | study | report | console"
        " | all | sweep (not in all)"
    ),
]


def _cell(v: Any) -> str | None:
    from services.bench.stats import Spread

    if isinstance(v, Spread):
        return v.text()
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, int | str | bool) or v is None:
        return str(v)
    return None


def startup_table(result: StartupResult) -> Table:
    """`mrc bench startup`: a row per command, the ratios against their baselines."""
    from rich.table import Table

    table = Table(title=f"startup ({result.target})", title_justify="left")
    for column in ("", "wall s", "cpu s", "wall ratio", "cpu ratio", "against"):
        table.add_column(column, justify="left" if column in ("", "against") else "right")
    for row in result.rows:
        ratios = [r.text() if r is not None else "" for r in (row.wall_ratio, row.cpu_ratio)]
        table.add_row(row.name, row.wall_s.text(), row.cpu_s.text(), *ratios, row.baseline)
    table.caption = f"median \\[min, max] over {result.repeats} repeats; ratios per repeat"
    return table


def _rows(result: Any) -> list[tuple[str, str]]:
    """(figure, value) of a result's fields; nested results flattened one level."""
    rows: list[tuple[str, str]] = []
    for f in dataclasses.fields(result):
        v = getattr(result, f.name)
        cell = _cell(v)
        if cell is not None:
            rows.append((f.name, cell))
        elif isinstance(v, dict):
            rows += [(f"{f.name}.{k}", _cell(x) or str(x)) for k, x in v.items()]
        elif dataclasses.is_dataclass(v):
            rows += [(f"{f.name}.{n}", c) for n, c in _rows(v)]
        elif isinstance(v, list):
            for i, item in enumerate(v):
                if dataclasses.is_dataclass(item):
                    parts = ", ".join(f"{n} {c}" for n, c in _rows(item))
                    rows.append((f"{f.name}[{i}]", parts))
                else:
                    rows.append((f"{f.name}[{i}]", str(item)))
    return rows


@app.command()
@handles_errors
def bench(
    which: Which = "all",
    as_json: Annotated[bool, typer.Option("--json", help="print JSON instead of tables")] = False,
    repeats: Annotated[
        int | None,
        typer.Option("--repeats", min=1, help="repeats of each (default 3; startup: 5)"),
    ] = None,
    quick: Annotated[
        bool, typer.Option("--quick", help="small sizes; the study as 2 operators × 2")
    ] = False,
    robots: Annotated[str, typer.Option("--robots", help="batch sizes")] = "1,30,1000",
    goal: Annotated[
        float, typer.Option("--goal", min=0.2, help="x (m) of the short course's goal line")
    ] = 2.0,
    logs: Annotated[Path | None, typer.Option("--logs", help="a study's logs for `report`")] = None,
    check: Annotated[
        bool, typer.Option("--check/--no-check", help="batch: compare with a distributed run")
    ] = True,
    out: Annotated[
        Path | None, typer.Option("--out", help="keep the runs' logs here (default: a temp dir)")
    ] = None,
) -> None:
    """Benchmark the system: median [min, max] over repeats, baselines from the same run."""
    from rich.console import Console
    from rich.table import Table

    from services.bench.suite import TARGETS, BenchOptions, plain, run

    if which == "sweep":  # minutes of CPU on every core: run on its own, never in `all`
        _sweep(quick, out, as_json)
        return
    targets = TARGETS if which == "all" else (which,)
    if which != "all" and which not in TARGETS:
        raise fail(f"bench: unknown benchmark '{which}' (use {', '.join(TARGETS)} or all)")
    try:
        sizes = tuple(int(p) for p in robots.replace(",", " ").split())
    except ValueError:
        raise fail(f"--robots: '{robots}' is not a list of robot counts") from None
    if not sizes or min(sizes) < 1:
        raise fail(f"--robots: '{robots}' needs counts of at least 1")
    work = out or Path(tempfile.mkdtemp(prefix="mrc-bench-"))
    console = Console(stderr=as_json)
    opts = BenchOptions(
        workdir=work, repeats=3 if repeats is None else repeats, quick=quick, robots=sizes,
        goal_x=goal, logs=logs, check=check, startup_repeats=5 if repeats is None else repeats,
    )  # fmt: skip

    def show(name: str, result: Any) -> None:
        if as_json:
            console.print(f"{name}: done")
            return
        if name == "startup":
            console.print(startup_table(result))
            return
        table = Table(title=name, title_justify="left")
        table.add_column("figure")
        table.add_column("median \\[min, max]")  # \\[: not rich markup
        for k, v in _rows(result):
            table.add_row(k, v)
        console.print(table)

    try:
        machine, results = run(targets, opts, show)
    finally:
        if out is None:
            shutil.rmtree(work, ignore_errors=True)
    if as_json:
        typer.echo(json.dumps({"machine": plain(machine), "results": plain(results)}, indent=2))
    else:
        console.print(f"machine: {machine.text()}")


def _sweep(quick: bool, out: Path | None, as_json: bool) -> None:
    """`mrc bench sweep`: a figure per row, as the other benchmarks print."""
    from rich.console import Console
    from rich.table import Table

    from services.bench.machine import machine
    from services.bench.suite import plain
    from services.bench.sweep import run_sweep_bench

    work = out or Path(tempfile.mkdtemp(prefix="mrc-bench-"))
    try:
        result = run_sweep_bench(work / "sweep", quick=quick)
    finally:
        if out is None:
            shutil.rmtree(work, ignore_errors=True)
    if as_json:
        typer.echo(json.dumps({"machine": plain(machine()), "results": {"sweep": plain(result)}}))
        return
    table = Table(title="sweep", title_justify="left")
    table.add_column("figure")
    table.add_column("value")
    for k, v in _rows(result):
        table.add_row(k, v)
    Console().print(table)
