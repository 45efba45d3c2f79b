"""Every `mrc` command; importing this package registers each module's commands on the app.

Modules are found by name so that adding a command is adding a file here.
"""

import importlib
import pkgutil

for _info in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_info.name}")
