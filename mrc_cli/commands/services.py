"""`mrc simulator`, `mrc controller`, `mrc stick`: the services, each its own process."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Annotated

import typer

from mrc_cli.app import app, handles_errors, setup_logging
from mrc_cli.options import (
    ConfigOpt,
    ConnectOpt,
    GroupOpt,
    LockstepOpt,
    PasswordOpt,
    RobotsOpt,
    RtPriorityOpt,
    UserOpt,
    VerboseOpt,
)
from mrc_cli.serve import serve_node
from services.priority import normal, realtime

if TYPE_CHECKING:
    from schemas.messages import Condition

CourseOpt = Annotated[
    str, typer.Option("--course", envvar="MRC_COURSE", help="course name or file")
]
SeedOpt = Annotated[int, typer.Option("--seed", envvar="MRC_SEED", help="random seed")]
AwaitOpt = Annotated[
    bool,
    typer.Option("--await-runs", help="act only on robots whose `run` start event has come"),
]


def _robots(robots: list[str] | None) -> tuple[str, ...]:
    out: list[str] = []
    for r in robots or ["r1"]:
        out.extend(p for p in r.replace(",", " ").split() if p)
    return tuple(dict.fromkeys(out))


@app.command()
@handles_errors
def simulator(
    robot: RobotsOpt = None,
    group: GroupOpt = None,
    course: CourseOpt = "corridor",
    seed: SeedOpt = 0,
    lockstep: LockstepOpt = False,
    await_runs: AwaitOpt = False,
    exit_when_done: Annotated[
        bool, typer.Option("--exit-when-done", help="exit once every robot's trial has ended")
    ] = False,
    config: ConfigOpt = None,
    connect: ConnectOpt = None,
    user: UserOpt = None,
    password: PasswordOpt = None,
    rt_priority: RtPriorityOpt = 0,
    verbose: VerboseOpt = False,
) -> None:
    """Simulate the robot: plant, motors, encoders, IR sensors, carried object (and the
    lockstep clock)."""
    setup_logging(verbose)
    realtime(rt_priority, "simulator")  # before anything else: see services.priority
    from schemas.config import load_config
    from services.simulator.node import SimulatorService, SimulatorSettings

    robots = _robots(robot)
    g = group or robots[0]
    svc = SimulatorService(
        SimulatorSettings(
            robots=robots,
            group=g,
            lockstep=lockstep,
            course=course,
            seed=seed,
            await_runs=await_runs or lockstep,
            exit_when_done=exit_when_done,
        ),
        load_config(config),
    )
    serve_node(svc, g, connect, user, password, robots, rt_priority)


@app.command()
@handles_errors
def controller(
    robot: RobotsOpt = None,
    group: GroupOpt = None,
    condition: Annotated[
        str, typer.Option("--condition", envvar="MRC_CONDITION", help="a1, a2, a3 or a4")
    ] = "a3",
    course: Annotated[
        str,
        typer.Option(
            "--course",
            envvar="MRC_COURSE",
            help="course checked before running: Eq. (15) in its corridor, and whether "
            "--condition can pass it (see `mrc course check`)",
        ),
    ] = "corridor",
    force: Annotated[
        bool,
        typer.Option(
            "--force",
            help="run even if Eq. (15) fails for the course or the condition cannot pass it",
        ),
    ] = False,
    lockstep: LockstepOpt = False,
    await_runs: AwaitOpt = False,
    config: ConfigOpt = None,
    connect: ConnectOpt = None,
    user: UserOpt = None,
    password: PasswordOpt = None,
    rt_priority: RtPriorityOpt = 0,
    verbose: VerboseOpt = False,
) -> None:
    """Run the reference model and wheel servo: stick, encoders, IR in; motor out."""
    setup_logging(verbose)
    realtime(rt_priority, "controller")  # before anything else: see services.priority
    from schemas.config import load_config
    from schemas.course import course_path, load_course
    from schemas.errors import ConfigError
    from schemas.messages import CONDITIONS
    from services.controller.guard import check_eq15
    from services.controller.node import ControllerService, ControllerSettings
    from services.controller.passability import refuse

    cfg = load_config(config)
    if condition not in CONDITIONS:
        raise ConfigError(
            "--condition", condition, f"unknown condition (use {', '.join(CONDITIONS)})"
        )
    cond: Condition = condition
    track = load_course(course, cfg.robot.body_radius)
    check_eq15(cfg, track, force=force)
    # With --await-runs each robot's condition comes with its run: whoever starts the runs
    # checks those (as `mrc experiment` does); --condition never acts.
    checked = [] if await_runs else [cond]
    for v in refuse(cfg, track, checked, str(course_path(course)), force=force):
        if not v.passable:
            logging.getLogger("mrc.controller").warning(
                "running anyway (--force): %s", v.describe()
            )
    robots = _robots(robot)
    g = group or robots[0]
    svc = ControllerService(
        ControllerSettings(
            robots=robots, group=g, lockstep=lockstep, condition=cond, await_runs=await_runs
        ),
        cfg,
    )
    serve_node(svc, g, connect, user, password, robots, rt_priority)


@app.command()
@handles_errors
def stick(
    source: Annotated[
        str,
        typer.Option(
            "--source",
            envvar="MRC_STICK_SOURCE",
            help="operator[:N] | script:FILE | keyboard | gamepad[:DEVICE] | console | run",
        ),
    ] = "operator:1",
    robot: RobotsOpt = None,
    group: GroupOpt = None,
    course: CourseOpt = "corridor",
    seed: SeedOpt = 0,
    condition: Annotated[
        str,
        typer.Option(
            "--condition",
            envvar="MRC_CONDITION",
            help="the condition a synthetic operator is told (what it relies on), a1-a4",
        ),
    ] = "a3",
    lockstep: LockstepOpt = False,
    config: ConfigOpt = None,
    connect: ConnectOpt = None,
    user: UserOpt = None,
    password: PasswordOpt = None,
    rt_priority: RtPriorityOpt = 0,
    verbose: VerboseOpt = False,
) -> None:
    """Read the sticks (gamepad, keyboard, script, a synthetic operator, or a person at the
    web console) and publish them."""
    setup_logging(verbose)
    # Before anything else (see services.priority); the console page runs at normal priority.
    if source == "console":
        normal("stick")
    else:
        realtime(rt_priority, "stick")
    robots = _robots(robot)
    if source == "console":
        from mrc_cli.commands.console import console_from_env
        from schemas.errors import ConfigError

        if lockstep or len(robots) != 1:
            raise ConfigError(
                "stick", "--source console", "drives one robot in real time (no --lockstep)"
            )
        # At normal priority: under SCHED_FIFO its 60 Hz frames took the CPU a browser on
        # the same machine needs (mrc bench console: key -> stick p50 201 -> 68 ms, the
        # page 26 -> 60 fps beside the real-time services on two cores).
        console_from_env(robots[0], course, config, connect, user, password, rt_priority=0)
        return
    from schemas.config import load_config
    from schemas.errors import ConfigError
    from schemas.messages import CONDITIONS
    from services.stick.node import StickService, StickSettings

    if condition not in CONDITIONS:
        raise ConfigError(
            "--condition", condition, f"unknown condition (use {', '.join(CONDITIONS)})"
        )
    told: Condition = condition
    g = group or robots[0]
    svc = StickService(
        StickSettings(
            robots=robots,
            group=g,
            lockstep=lockstep,
            source=source,
            course=course,
            seed=seed,
            condition=told,
        ),
        load_config(config),
    )
    serve_node(svc, g, connect, user, password, robots, rt_priority)


@app.command()
@handles_errors
def safety(
    robot: Annotated[
        list[str] | None,
        typer.Option("--robot", envvar="MRC_ROBOT", help="robots to watch (default: every robot)"),
    ] = None,
    group: GroupOpt = None,
    stale_timeout: Annotated[
        float | None, typer.Option("--stale-timeout", help="s of silence that makes a topic stale")
    ] = None,
    stale: Annotated[
        bool,
        typer.Option(
            "--stale/--no-stale",
            help="watch topics for silence on the wall clock (off in lockstep studies)",
        ),
    ] = True,
    config: ConfigOpt = None,
    connect: ConnectOpt = None,
    user: UserOpt = None,
    password: PasswordOpt = None,
    rt_priority: RtPriorityOpt = 0,
    verbose: VerboseOpt = False,
) -> None:
    """Watch every robot: collisions, tumbles, slips, stale topics, lost services; e-stop."""
    setup_logging(verbose)
    realtime(rt_priority, "safety")  # before anything else: see services.priority
    from schemas.config import load_config
    from services.safety.node import SafetyMonitor, SafetySettings

    robots = _robots(robot) if robot else ()
    g = group or (robots[0] if robots else "r1")
    svc = SafetyMonitor(
        SafetySettings(robots=robots, stale_timeout=stale_timeout, stale=stale), load_config(config)
    )
    serve_node(svc, g, connect, user, password, robots, rt_priority)
