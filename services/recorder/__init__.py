"""The recorder: every `mrc/**` message into MCAP logs, one file per trial; log tools."""

from services.recorder.gaps import SeqEvent, SeqTracker, count_gaps
from services.recorder.routing import Routing, RoutingOptions
from services.recorder.writer import LIBRARY, FileStats, LogWriter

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
