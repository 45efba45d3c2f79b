"""The names of the shipped courses (the files in the package's `courses/` folder).

The standard library only: the command line names them in its help, which must not wait
for numpy and pydantic (schemas.course, which loads them, takes SHIPPED from here).
"""

from __future__ import annotations

from importlib import resources


def _shipped() -> tuple[str, ...]:
    """The courses in the package's `courses/` folder, by name (a file there is shipped)."""
    folder = resources.files("schemas") / "courses"
    names = [f.name.removesuffix(".yaml") for f in folder.iterdir() if f.name.endswith(".yaml")]
    # corridor first: the default, as the help texts name it
    return tuple(sorted(names, key=lambda n: (n != "corridor", n)))


SHIPPED = _shipped()
