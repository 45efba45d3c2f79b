"""Where the recorder splits its rolling file by default: the standard library only, since
`mrc record --help` shows these without loading the recorder."""

from __future__ import annotations

MIB = 1024 * 1024
DEFAULT_MAX_BYTES = 256 * MIB
DEFAULT_MAX_SECONDS = 600.0
