"""The default router endpoint, and free local ports for routers started by tools and tests.

Nothing but the standard library here: the command line names the endpoint in its help.
"""

from __future__ import annotations

import socket

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
