"""The `mrc` command line: thin commands over library functions; MrcError -> exit 1."""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from functools import wraps
from typing import ParamSpec, TypeVar

import typer

from schemas.errors import MrcError

P = ParamSpec("P")
R = TypeVar("R")

app = typer.Typer(
    name="mrc",
    help="Model reference control of a human-operated, object-carrying mobile robot.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def fail(message: str) -> typer.Exit:
    """Print `error: message` on stderr and give the exit to raise."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code=1)


def handles_errors(fn: Callable[P, R]) -> Callable[P, R]:
    """Turn MrcError into `error: <what>: <why>` and exit code 1."""

    @wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return fn(*args, **kwargs)
        except MrcError as exc:
            raise fail(str(exc)) from None

    return wrapper


def setup_logging(verbose: bool = False) -> None:
    """Standard logging to stderr, one line per record."""
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def main() -> None:
    """Console entry point."""
    from mrc_cli import commands  # noqa: F401  (registers the commands)

    app()
