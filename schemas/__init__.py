"""Wire messages, the topic registry, the codec, courses and configuration of mrc.

The names below are loaded on first use: importing one submodule (`schemas.errors`, say)
does not load the others, so that a command's `--help` does not wait for numpy and pydantic.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from schemas.codec import decode, encode
    from schemas.config import Config, load_config
    from schemas.course import Course, load_course
    from schemas.errors import ConfigError, CourseError, DecodeError, MrcError
    from schemas.topics import TOPICS, key, topic

_WHERE = {
    "decode": "codec",
    "encode": "codec",
    "Config": "config",
    "load_config": "config",
    "Course": "course",
    "load_course": "course",
    "ConfigError": "errors",
    "CourseError": "errors",
    "DecodeError": "errors",
    "MrcError": "errors",
    "TOPICS": "topics",
    "key": "topics",
    "topic": "topics",
}

__all__ = [
    "TOPICS",
    "Config",
    "ConfigError",
    "Course",
    "CourseError",
    "DecodeError",
    "MrcError",
    "decode",
    "encode",
    "key",
    "load_config",
    "load_course",
    "topic",
]


def __getattr__(name: str) -> Any:
    """`schemas.Config` and the other names above, from their submodule on first use."""
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'schemas' has no attribute {name!r}")
    return getattr(importlib.import_module(f"schemas.{module}"), name)
