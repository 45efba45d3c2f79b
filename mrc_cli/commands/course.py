"""`mrc course check`: can each condition pass a course at all, before anything runs."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated

import typer

from mrc_cli.app import app, handles_errors
from mrc_cli.options import ConfigOpt
from schemas.errors import ConfigError
from schemas.shipped import SHIPPED

if TYPE_CHECKING:
    from schemas.messages import Condition

course_app = typer.Typer(
    name="course", help="Look into courses.", no_args_is_help=True, add_completion=False
)
app.add_typer(course_app, name="course")


def parse_condition_options(values: list[str] | None) -> list[Condition]:
    """Repeated --condition values (each may be a comma list); all four when none."""
    from schemas.messages import CONDITIONS

    out: list[Condition] = []
    for value in values or list(CONDITIONS):
        for part in (p.strip() for p in value.split(",")):
            if not part:
                continue
            if part not in CONDITIONS:
                raise ConfigError(
                    "--condition", part, f"unknown condition (use {', '.join(CONDITIONS)})"
                )
            if part not in out:
                out.append(part)
    return out


@course_app.command("check")
@handles_errors
def check(
    course: Annotated[str, typer.Argument(help=f"course name ({', '.join(SHIPPED)}) or file")],
    condition: Annotated[
        list[str] | None,
        typer.Option("--condition", help="a1, a2, a3 or a4 (repeatable; default all four)"),
    ] = None,
    config: ConfigOpt = None,
) -> None:
    """Whether each condition can pass the course at full sticks (exit code 1 if not).

    Along the centreline from the start to the goal line: the place and numbers of each
    refusal (Eq. (4) brake against the full-stick drive, full-stick speed, free width
    against what the outline needs), and the narrowest gap."""
    from schemas.config import load_config
    from schemas.course import load_course
    from services.controller.passability import check_all, summary

    cfg = load_config(config)
    conds = parse_condition_options(condition)
    verdicts = check_all(cfg, load_course(course, cfg.robot.body_radius), conds)
    for line in summary(verdicts):
        typer.echo(line)
    if not all(v.passable for v in verdicts):
        raise typer.Exit(code=1)
