"""Every `mrc` command; importing this package registers each module's commands on the app.

Modules are found by name so that adding a command is adding a file here. Each imports at
its top only what its commands' signatures need (typer, the shared options, cheap constants)
and what a command runs in its body: every command is imported for any of them, and `mrc
--help` or a service's start-up must not wait for scipy, matplotlib or the recorder
(tests/unit/test_startup_imports.py).
"""

import importlib
import pkgutil

for _info in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_info.name}")
