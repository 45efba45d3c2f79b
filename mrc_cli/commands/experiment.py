"""`mrc experiment`: every trial (operator × condition) through the distributed system."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mrc_cli.app import app, handles_errors
from mrc_cli.options import RtPriorityOpt
from schemas.config import load_config
from schemas.course import course_path, load_course


@app.command()
@handles_errors
def experiment(
    course: Annotated[str, typer.Option("--course", help="course name or file")] = "corridor",
    operators: Annotated[
        str,
        typer.Option(
            "--operators", help="how many synthetic operators (1-10), a list, or script:FILE"
        ),
    ] = "10",
    conditions: Annotated[
        str, typer.Option("--conditions", help="conditions to run")
    ] = "a1,a2,a3,a4",
    seed: Annotated[int, typer.Option("--seed", help="seed of sensors and operators")] = 1,
    out: Annotated[Path, typer.Option("--out", help="directory for the trial logs")] = Path(
        "runs/study"
    ),
    realtime: Annotated[
        bool, typer.Option("--realtime", help="run on the wall clock instead of lockstep")
    ] = False,
    rt_priority: RtPriorityOpt = 0,
    side_by_side: Annotated[
        int | None,
        typer.Option(
            "--side-by-side",
            min=1,
            help="robots per round (default: lockstep every trial at once; real time one "
            "trial at a time)",
        ),
    ] = None,
    config: Annotated[Path | None, typer.Option("--config", help="configuration file")] = None,
    force: Annotated[
        bool, typer.Option("--force", help="run even if Eq. (15) fails for the course")
    ] = False,
    fig10: Annotated[
        Path | None, typer.Option("--fig10", help="Fig. 10 PNG (default OUT/fig10.png)")
    ] = None,
) -> None:
    """Run the study through router and services as processes, one MCAP per trial, then
    print Table 2 and the summaries (and write Fig. 10)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from services.analysis.figures import fig10 as draw_fig10
    from services.analysis.table import collect_logs, load_study, render_text
    from services.experiment.driver import Study, StudySettings, TrialEnd
    from services.experiment.plan import make_plan, parse_conditions, parse_operators

    cfg = load_config(config)
    conds = parse_conditions(conditions)
    ops = parse_operators(operators)
    from services.controller.guard import check_eq15

    check_eq15(cfg, load_course(course, cfg.robot.body_radius), force=force)
    text = course_path(course).read_text(encoding="utf-8")
    name = Path(course).stem if course.endswith((".yaml", ".yml", ".json", ".toml")) else course
    # Lockstep: one round for every trial, as a tick costs a round trip whatever it carries.
    # Real time: each robot needs its own share of the machine every millisecond; on two
    # cores ten robots at 1 kHz fall so far behind that every object topples.
    default = 1 if realtime else len(ops) * len(conds)
    batch = default if side_by_side is None else side_by_side
    plan = make_plan(ops, conds, name, text, seed, cfg, side_by_side=batch)
    out.mkdir(parents=True, exist_ok=True)
    console = Console(stderr=True)
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
    ) as progress:
        task = progress.add_task("trials", total=len(plan.trials))

        def ended(e: TrialEnd) -> None:
            progress.advance(task)
            progress.console.log(f"{e.spec.run_id}: {e.kind} at t = {e.t:.2f} s")

        def status(s: str) -> None:
            progress.update(task, description=s)

        study = Study(
            plan,
            cfg,
            StudySettings(
                out_dir=out,
                config_path=config,
                lockstep=not realtime,
                course=course,
                force=force,
                rt_priority=rt_priority,
            ),
            on_trial_end=ended,
            on_status=status,
        )
        study.run()
    files = [out / f"{t.run_id}.mcap" for t in plan.trials]
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        console.print(f"[yellow]missing logs: {', '.join(missing)}")
    result = load_study(collect_logs([f for f in files if f.exists()]), skip_bad=True)
    typer.echo(render_text(result), nl=False)
    fig = fig10 or out / "fig10.png"
    draw_fig10(result, fig)
    typer.echo(f"logs in {out}; Fig. 10 in {fig}")
