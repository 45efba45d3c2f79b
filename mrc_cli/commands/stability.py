"""`mrc stability`: Eq. (13)-(15) for a corridor of half width D at speed v0."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from mrc_cli.app import app, handles_errors

if TYPE_CHECKING:
    from services.controller.stability import StabilityReport

DEFAULT_HALF_WIDTH = 0.35  # m, the shipped corridor's half width


@app.command()
@handles_errors
def stability(
    config: Annotated[
        Path | None, typer.Option("--config", help="configuration file (TOML/YAML)")
    ] = None,
    half_width: Annotated[
        float, typer.Option("--half-width", help="D, m: half the distance between the walls")
    ] = DEFAULT_HALF_WIDTH,
    speed: Annotated[
        float | None, typer.Option("--speed", help="v0, m/s (default: top speed 2·u_max/C_v)")
    ] = None,
    course: Annotated[
        str,
        typer.Option("--course", help="course whose passability per condition is summed up too"),
    ] = "corridor",
    as_json: Annotated[bool, typer.Option("--json", help="print the report as JSON")] = False,
) -> None:
    """Characteristic polynomial (Eq. 13), its roots, and which of Eq. (14)/(15) hold; and
    whether each condition can pass the course (as `mrc course check`)."""
    from dataclasses import asdict

    from schemas.config import load_config
    from schemas.course import load_course
    from schemas.messages import CONDITIONS
    from services.controller.passability import check_all, summary
    from services.controller.stability import analyse

    cfg = load_config(config)
    v0 = speed if speed is not None else 2.0 * cfg.reference.stick_force / cfg.reference.c_v
    report = analyse(cfg, half_width, v0)
    verdicts = check_all(cfg, load_course(course, cfg.robot.body_radius), CONDITIONS)
    if as_json:
        data = report.as_dict()
        data["passability"] = {v.condition: asdict(v) for v in verdicts}
        typer.echo(json.dumps(data, indent=2))
        return
    _print(report)
    typer.echo("passability (full sticks along the centreline to the goal line):")
    for line in summary(verdicts):
        typer.echo(f"  {line}")


def _print(r: StabilityReport) -> None:
    from rich.console import Console
    from rich.table import Table

    out = Console(highlight=False)
    out.print(f"corridor half width D = {r.half_width:g} m, speed v0 = {r.speed:g} m/s")
    _, c2, c1, c0 = r.coefficients
    out.print(f"Eq. (13): s³ + {c2:.6g} s² + {c1:.6g} s + {c0:.6g}")
    roots = ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" for z in r.roots)
    out.print(f"roots: {roots}  ({r.verdict})")
    seeing = [f"{psi:g}°" for psi, seen in zip(r.psi_deg, r.in_range, strict=True) if seen]
    out.print(
        "sensors that see the walls at this D and v0: "
        + (", ".join(seeing) if seeing else "none (the roots are those of C_φ alone)")
    )
    out.print(f"Eq. (14): {'holds' if r.eq14 else 'fails'}")
    table = Table("ψ_i (deg)", "a_i (m)", "sees wall", "Eq. (15)")
    for psi, a, seen, ok in zip(r.psi_deg, r.a, r.in_range, r.eq15, strict=True):
        table.add_row(f"{psi:g}", f"{a:.3f}", "yes" if seen else "no", "holds" if ok else "fails")
    out.print(table)
    if not all(r.in_range):
        out.print(
            "note: a sensor that does not see the wall contributes nothing on the centreline;"
            " Eq. (13) above takes only those that do"
        )
    out.print(f"C_φ = {r.c_phi:g} N m s/rad; Eq. (15) needs C_φ > {r.min_c_phi:.4g}")
