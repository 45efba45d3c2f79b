"""`mrc up`: the services of deploy/compose.yaml as supervised local processes."""

from services.launch.child import Child, child_env, mrc_command
from services.launch.compose_file import load_compose, parse_compose, parse_restart
from services.launch.interpolation import compose_variables, interpolate
from services.launch.plan import (
    Backoff,
    ComposeSpec,
    LaunchPlan,
    Mount,
    ProcessSpec,
    Readiness,
    RestartPolicy,
    ServiceSpec,
    plan_launch,
    start_order,
)
from services.launch.readiness import AliveWatcher
from services.launch.supervisor import LaunchError, Output, PrefixedOutput, Supervisor

__all__ = [
    "AliveWatcher",
    "Backoff",
    "Child",
    "ComposeSpec",
    "LaunchError",
    "LaunchPlan",
    "Mount",
    "Output",
    "PrefixedOutput",
    "ProcessSpec",
    "Readiness",
    "RestartPolicy",
    "ServiceSpec",
    "Supervisor",
    "child_env",
    "compose_variables",
    "interpolate",
    "load_compose",
    "mrc_command",
    "parse_compose",
    "parse_restart",
    "plan_launch",
    "start_order",
]
