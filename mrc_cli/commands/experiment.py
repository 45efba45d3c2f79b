"""`mrc experiment`: every trial (operator × condition) through the distributed system."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from mrc_cli.app import app, fail, handles_errors
from mrc_cli.options import ConfigOpt, RtPriorityOpt

if TYPE_CHECKING:
    from services.experiment.driver import TrialResult


@app.command()
@handles_errors
def experiment(
    course: Annotated[str, typer.Option("--course", help="course name or file")] = "corridor",
    operators: Annotated[
        str,
        typer.Option(
            "--operators",
            help="how many synthetic operators (1-10), a list, script:FILE, or people at the "
            "console: participant:P07[,participant:P08]",
        ),
    ] = "10",
    conditions: Annotated[
        str, typer.Option("--conditions", help="conditions to run")
    ] = "a1,a2,a3,a4",
    seed: Annotated[int, typer.Option("--seed", help="seed of sensors and operators")] = 1,
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            help="folder of studies: each study goes into its own OUT/<UTC stamp>/, and "
            "OUT/latest points at the newest",
        ),
    ] = Path("runs/study"),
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
    config: ConfigOpt = None,
    force: Annotated[
        bool,
        typer.Option(
            "--force",
            help="run even if Eq. (15) fails for the course or a condition cannot pass it",
        ),
    ] = False,
    fig10: Annotated[
        Path | None,
        typer.Option("--fig10", help="Fig. 10 PNG (default: fig10.png in the study's folder)"),
    ] = None,
    practice: Annotated[
        int,
        typer.Option(
            "--practice",
            min=0,
            help="practice trials before a participant's first (logged, left out of Table 2)",
        ),
    ] = 0,
    hide_condition: Annotated[
        bool,
        typer.Option("--hide-condition", help="the participant's console does not name it"),
    ] = False,
    console_port: Annotated[
        int,
        typer.Option("--console-port", min=0, max=65535, help="the first participant's console"),
    ] = 8090,
) -> None:
    """Run the study through router and services as processes, one MCAP per trial, then
    print Table 2 and the summaries (and write Fig. 10)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from schemas.config import load_config
    from schemas.course import course_path, load_course
    from services.analysis.figures import fig10 as draw_fig10
    from services.analysis.table import load_study, render_text
    from services.experiment.driver import Study, StudySettings, TrialEnd
    from services.experiment.folder import new_study_dir, point_latest
    from services.experiment.plan import (
        make_plan,
        parse_conditions,
        parse_operators,
        participant_id,
    )

    cfg = load_config(config)
    conds = parse_conditions(conditions)
    ops = parse_operators(operators)
    people = [op for op in ops if participant_id(op) is not None]
    if people and not realtime:
        raise fail(f"--operators {people[0]}: a person's trials run in real time: add --realtime")
    from services.controller.guard import check_eq15
    from services.controller.passability import refuse

    track = load_course(course, cfg.robot.body_radius)
    check_eq15(cfg, track, force=force)
    # Before anything starts: a condition that cannot leave the start line would only time out.
    forced = [
        v for v in refuse(cfg, track, conds, str(course_path(course)), force) if not v.passable
    ]
    text = course_path(course).read_text(encoding="utf-8")
    name = Path(course).stem if course.endswith((".yaml", ".yml", ".json", ".toml")) else course
    # Lockstep: one round for every trial, as a tick costs a round trip whatever it carries.
    # Real time: each robot needs its own share of the machine every millisecond; on two
    # cores ten robots at 1 kHz fall so far behind that every object topples.
    default = 1 if realtime else len(ops) * len(conds)
    batch = default if side_by_side is None else side_by_side
    plan = make_plan(ops, conds, name, text, seed, cfg, side_by_side=batch, practice=practice)
    study_dir = new_study_dir(out)
    console = Console(stderr=True)
    console.print(f"study folder {study_dir}")
    for v in forced:
        console.print(f"[yellow]running anyway (--force): {v.describe()}", markup=True)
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
                out_dir=study_dir,
                lockstep=not realtime,
                course=course,
                force=force,
                rt_priority=rt_priority,
                console_port=console_port,
                hide_condition=hide_condition,
            ),
            on_trial_end=ended,
            on_status=status,
            on_notice=progress.console.print,
        )
        results = study.run()
    write_study_manifest(study_dir, results, name, seed)
    latest = point_latest(out, study_dir)
    result = load_study([r.file for r in results], skip_bad=True)
    for file, reason in result.bad:
        console.print(f"[yellow]unreadable log {file}: {reason}")
    typer.echo(render_text(result), nl=False)
    fig = fig10 or study_dir / "fig10.png"
    draw_fig10(result, fig)
    typer.echo(f"study's logs in {study_dir} ({latest} points there); Fig. 10 in {fig}")


def write_study_manifest(
    study_dir: Path, results: list[TrialResult], course: str, seed: int
) -> None:
    """The manifest of a finished study: each trial with the file the recorder wrote."""
    from datetime import UTC, datetime

    from services.experiment.folder import CONFIG, Manifest, TrialFile, write_manifest
    from services.trial import software_version

    trials = [
        TrialFile(
            run_id=r.end.spec.run_id,
            operator=r.end.spec.operator,
            condition=r.end.spec.condition,
            file=_relative(r.file, study_dir),
            ended=r.end.kind,
        )
        for r in results
    ]
    write_manifest(
        study_dir,
        Manifest(
            study=study_dir.name,
            created=datetime.now(UTC).isoformat(timespec="seconds"),
            course=course,
            seed=seed,
            config=CONFIG,
            software=software_version(),
            trials=trials,
        ),
    )


def _relative(file: Path, folder: Path) -> str:
    try:
        return str(file.resolve().relative_to(folder.resolve()))
    except ValueError:  # written elsewhere (a recorder of its own): keep where it is
        return str(file.resolve())
