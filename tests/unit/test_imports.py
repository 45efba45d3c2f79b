"""The import graph of schemas, services and mrc_cli: no cycles, and the pure cores stay pure.

The graph is built statically (ast over every .py file): every `import x` and `from x import y`
anywhere in a module (top level, inside functions, under `if`/`try`) is an edge, relative imports
are resolved, and `from pkg import submodule` is an edge to the submodule. A package's
`__init__` importing its own submodules is an edge like any other.

A core must not reach the bus, the runner, a service's node, the lockstep clock or the CLI,
directly or through other modules. Reachability also follows the packages Python runs on the
way: importing `a.b.c` runs `a/__init__` and `a/b/__init__` first, so those are reached too.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("schemas", "services", "mrc_cli")

Graph = dict[str, set[str]]


# --- building the graph ---------------------------------------------------------------------


def module_files(root: Path, packages: Iterable[str]) -> dict[str, Path]:
    """Every module of `packages` under `root`, by dotted name (a package is its `__init__`)."""
    modules: dict[str, Path] = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


def _relative_base(module: str, is_package: bool, level: int, name: str | None) -> str:
    """The absolute module `from <level dots><name> import ...` names, inside `module`."""
    parts = module.split(".")
    # A package's `.` is the package itself; a plain module's `.` is the package it is in.
    drop = level - 1 if is_package else level
    if drop >= len(parts):
        raise ValueError(f"{module}: relative import beyond the top-level package")
    base = parts[: len(parts) - drop]
    return ".".join([*base, name] if name else base)


def imports_of(module: str, path: Path, known: Iterable[str]) -> set[str]:
    """The modules `module` imports anywhere in its body, by dotted name."""
    known = set(known)
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_package = path.name == "__init__.py"
    targets: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = _relative_base(module, is_package, node.level, node.module)
            else:
                assert node.module is not None
                base = node.module
            # `from pkg import submodule` is an edge to the submodule; any other name is the
            # package's own (its `__init__` runs and provides it).
            names_base = False
            for alias in node.names:
                candidate = f"{base}.{alias.name}"
                if alias.name != "*" and candidate in known:
                    targets.add(candidate)
                else:
                    names_base = True
            if names_base:
                targets.add(base)
    targets.discard(module)
    return targets


def build_graph(root: Path, packages: Iterable[str] = PACKAGES) -> Graph:
    """Module → the modules it imports (internal ones by their module name, others as written)."""
    files = module_files(root, packages)
    return {module: imports_of(module, path, files) for module, path in files.items()}


def ancestors(module: str) -> list[str]:
    """The packages Python imports before `module`: `a.b.c` → `a`, `a.b`."""
    parts = module.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def loads(graph: Mapping[str, set[str]], module: str) -> list[str]:
    """What importing `module` runs directly: its imports, then the packages above them."""
    direct = sorted(graph.get(module, ()))
    above = {package for target in direct for package in ancestors(target)}
    return direct + sorted(above - set(direct))


# --- checks ---------------------------------------------------------------------------------


def find_cycles(graph: Mapping[str, set[str]]) -> list[list[str]]:
    """One cycle (as a closed path a → … → a) for every strongly connected group of modules."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[set[str]] = []
    counter = 0

    def strong(start: str) -> None:  # Tarjan, iteratively (no recursion limit)
        nonlocal counter
        work: list[tuple[str, list[str]]] = [(start, sorted(t for t in graph[start] if t in graph))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, todo = work[-1]
            if todo:
                nxt = todo.pop(0)
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, sorted(t for t in graph[nxt] if t in graph)))
                elif nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                group: set[str] = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    group.add(member)
                    if member == node:
                        break
                if len(group) > 1 or node in graph[node]:
                    groups.append(group)

    for module in sorted(graph):
        if module not in index:
            strong(module)
    return [_cycle_in(graph, group) for group in groups]


def _cycle_in(graph: Mapping[str, set[str]], group: set[str]) -> list[str]:
    """A closed path inside one strongly connected group, from its first module back to it."""
    start = min(group)
    path = _path(
        lambda m: sorted(t for t in graph[m] if t in group), start, lambda m: start in graph[m]
    )
    assert path is not None
    return [*path, start]


def _path(
    step: Callable[[str], Iterable[str]], start: str, is_goal: Callable[[str], bool]
) -> list[str] | None:
    """The shortest path from `start` to a module where `is_goal` holds (breadth first)."""
    came_from: dict[str, str | None] = {start: None}
    queue = [start]
    while queue:
        module = queue.pop(0)
        if is_goal(module):
            path = [module]
            while (prev := came_from[path[-1]]) is not None:
                path.append(prev)
            return path[::-1]
        for nxt in step(module):
            if nxt not in came_from:
                came_from[nxt] = module
                queue.append(nxt)
    return None


def _under(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def is_forbidden_for_core(module: str) -> bool:
    """The bus, the runner, a node, the lockstep clock, zenoh and the CLI."""
    return (
        any(_under(module, prefix) for prefix in ("zenoh", "services.bus", "mrc_cli"))
        or module in ("services.runner", "services.lockstep_clock")
        or module.endswith(".node")
    )


CORE_PACKAGES = ("controller", "simulator", "operator", "safety")  # each but its node.py
CORE_MODULES = ("services.inprocess", "services.trial", "services.fastnp", "services.layout")
CORE_TREES = ("services.analysis", "schemas")  # every module in them


def is_core(module: str) -> bool:
    """The pure cores: the models of the four services (not their nodes), and what they share."""
    if any(_under(module, f"services.{name}") for name in CORE_PACKAGES):
        return not module.endswith(".node")
    return module in CORE_MODULES or any(_under(module, tree) for tree in CORE_TREES)


def core_violations(
    graph: Mapping[str, set[str]],
    is_core: Callable[[str], bool] = is_core,
    is_forbidden: Callable[[str], bool] = is_forbidden_for_core,
) -> list[list[str]]:
    """For every core that reaches a forbidden module, the shortest import chain to one."""
    found = []
    for module in sorted(m for m in graph if is_core(m)):
        # Importing the core runs its packages first, so they count as reached.
        def step(m: str, _root: str = module) -> list[str]:
            nxt = loads(graph, m)
            return nxt + [p for p in ancestors(m) if p not in nxt] if m == _root else nxt

        chain = _path(step, module, is_forbidden)
        if chain is not None:
            found.append(chain)
    return found


def cli_imports(graph: Mapping[str, set[str]]) -> list[tuple[str, str]]:
    """(module, target) for every module of services/ or schemas/ that imports mrc_cli."""
    return sorted(
        (module, target)
        for module, targets in graph.items()
        if module.split(".")[0] in ("services", "schemas")
        for target in targets
        if _under(target, "mrc_cli")
    )


def _edges(chain: list[str]) -> str:
    return " -> ".join(chain)


# --- the real tree --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def graph() -> Graph:
    return build_graph(ROOT)


def test_graph_sees_the_whole_tree(graph: Graph) -> None:
    """A sanity check that the walk found the packages and reads their imports."""
    assert "services.controller.reference" in graph
    assert "mrc_cli.app" in graph
    assert "services.bus.zenoh_bus" in graph["services.bus"]
    assert "zenoh" in graph["services.bus.zenoh_bus"]


def test_no_import_cycles(graph: Graph) -> None:
    cycles = find_cycles(graph)
    assert not cycles, "import cycles:\n" + "\n".join(_edges(c) for c in cycles)


def test_cores_do_not_reach_the_bus_nodes_or_cli(graph: Graph) -> None:
    chains = core_violations(graph)
    assert not chains, "a core reaches the bus, a node or the CLI:\n" + "\n".join(
        _edges(c) for c in chains
    )


def test_zenoh_in_the_reference_would_be_caught(graph: Graph) -> None:
    """The real graph, as if `import zenoh` were added to services/controller/reference.py."""
    edited = {module: set(targets) for module, targets in graph.items()}
    edited["services.controller.reference"].add("zenoh")
    chains = core_violations(edited)
    assert ["services.controller.reference", "zenoh"] in chains
    # ... and everything that imports the reference, such as the controller's core, is caught.
    assert any(c[0] == "services.controller.core" and c[-1] == "zenoh" for c in chains)


def test_services_and_schemas_never_import_the_cli(graph: Graph) -> None:
    edges = cli_imports(graph)
    assert not edges, "imports of mrc_cli from services/schemas:\n" + "\n".join(
        f"{a} -> {b}" for a, b in edges
    )


def test_importing_cores_loads_no_bus_at_run_time() -> None:
    code = (
        "import services.inprocess, services.operator.calibrate, services.analysis.table; "
        "import sys; print(sorted(m for m in sys.modules if m.split('.')[0] in ('zenoh',) "
        "or m.startswith(('services.bus','services.runner','mrc_cli'))))"
    )
    result = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]", result.stdout


# --- the graph functions, on a synthetic package --------------------------------------------


def _write(root: Path, files: Mapping[str, str]) -> None:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")


def test_imports_are_resolved(tmp_path: Path) -> None:
    _write(
        tmp_path,
        {
            "pkg/__init__.py": "from pkg.a import A\nfrom . import b\n",
            "pkg/a.py": "import os.path\nA = 1\n",
            "pkg/b.py": "def f():\n    from .sub import c\n    from . import a, A\n",
            "pkg/sub/__init__.py": "from . import c\nfrom .c import C\nfrom .. import a\n",
            "pkg/sub/c.py": "try:\n    from pkg.sub import C2\nexcept ImportError:\n    pass\n"
            "from pkg import *\nfrom ..a import A\n",
        },
    )
    graph = build_graph(tmp_path, ["pkg"])
    assert graph == {
        "pkg": {"pkg.a", "pkg.b"},
        "pkg.a": {"os.path"},
        "pkg.b": {"pkg.sub.c", "pkg.a", "pkg"},
        "pkg.sub": {"pkg.sub.c", "pkg.a"},
        "pkg.sub.c": {"pkg.sub", "pkg", "pkg.a"},
    }


def test_cycles_are_found_and_named(tmp_path: Path) -> None:
    _write(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/a.py": "from pkg import b\n",
            "pkg/b.py": "def later():\n    import pkg.c\n",
            "pkg/c.py": "from pkg.a import x\n",
            "pkg/d.py": "import pkg.a\n",
            "pkg/e/__init__.py": "from pkg.e import f\n",
            "pkg/e/f.py": "from pkg.e import THING\n",
        },
    )
    cycles = find_cycles(build_graph(tmp_path, ["pkg"]))
    assert sorted(cycles) == [
        ["pkg.a", "pkg.b", "pkg.c", "pkg.a"],
        ["pkg.e", "pkg.e.f", "pkg.e"],
    ]
    assert find_cycles({"x": {"y"}, "y": set()}) == []


def test_a_core_importing_zenoh_is_caught(tmp_path: Path) -> None:
    """As if someone added `import zenoh` to services/controller/reference.py, or reached it."""
    _write(
        tmp_path,
        {
            "services/__init__.py": "",
            "services/controller/__init__.py": "",
            "services/controller/reference.py": "import numpy\n",
            "services/controller/core.py": "from services.controller import reference\n",
            "services/controller/node.py": "import zenoh\nfrom services.bus import Bus\n",
            "services/bus/__init__.py": "from services.bus.zenoh_bus import Bus\n",
            "services/bus/zenoh_bus.py": "import zenoh\n",
            "services/bus/settings.py": "X = 1\n",
            "services/trial.py": "def f():\n    from services.bus.settings import X\n",
            "schemas/__init__.py": "",
            "schemas/topics.py": "",
        },
    )
    graph = build_graph(tmp_path, ["services", "schemas"])
    # The node and the bus may use zenoh; the cores do not, so far.
    assert core_violations(graph) == [["services.trial", "services.bus.settings"]]

    reference = tmp_path / "services/controller/reference.py"
    reference.write_text("import numpy\nimport zenoh\n", encoding="utf-8")
    graph = build_graph(tmp_path, ["services", "schemas"])
    assert core_violations(graph) == [
        ["services.controller.core", "services.controller.reference", "zenoh"],
        ["services.controller.reference", "zenoh"],
        ["services.trial", "services.bus.settings"],
    ]

    # A package's __init__ runs on the way to its submodules: a bus-importing schemas/__init__
    # taints every schemas module.
    reference.write_text("import numpy\n", encoding="utf-8")
    (tmp_path / "schemas/__init__.py").write_text("import services.runner\n", encoding="utf-8")
    graph = build_graph(tmp_path, ["services", "schemas"])
    assert ["schemas.topics", "schemas", "services.runner"] in core_violations(graph)

    (tmp_path / "schemas/topics.py").write_text("import mrc_cli.app\n", encoding="utf-8")
    graph = build_graph(tmp_path, ["services", "schemas"])
    assert cli_imports(graph) == [("schemas.topics", "mrc_cli.app")]
