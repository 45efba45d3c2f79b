"""The recorder: every `mrc/**` message into MCAP logs, one file per trial; log tools.

The names below are loaded on first use, so that importing one submodule (the defaults
`mrc record --help` shows, say) does not load mcap and the rest.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from services.recorder.gaps import SeqEvent, SeqTracker, count_gaps
    from services.recorder.routing import Routing, RoutingOptions
    from services.recorder.writer import LIBRARY, FileStats, LogWriter

_WHERE = {
    "SeqEvent": "gaps",
    "SeqTracker": "gaps",
    "count_gaps": "gaps",
    "Routing": "routing",
    "RoutingOptions": "routing",
    "LIBRARY": "writer",
    "FileStats": "writer",
    "LogWriter": "writer",
}

__all__ = [
    "LIBRARY",
    "FileStats",
    "LogWriter",
    "Routing",
    "RoutingOptions",
    "SeqEvent",
    "SeqTracker",
    "count_gaps",
]


def __getattr__(name: str) -> Any:
    """`services.recorder.Routing` and the other names above, from their submodule."""
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'services.recorder' has no attribute {name!r}")
    return getattr(importlib.import_module(f"services.recorder.{module}"), name)
