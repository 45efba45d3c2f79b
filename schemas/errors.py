"""Error types of mrc: one root, each naming the thing at fault."""

from __future__ import annotations


class MrcError(Exception):
    """Root of every error mrc raises on purpose; the CLI turns it into `error: ...`, exit 1."""


class DecodeError(MrcError):
    """A payload on a topic failed to decode or validate."""

    def __init__(self, topic: str, field: str, reason: str) -> None:
        self.topic = topic
        self.field = field
        self.reason = reason
        super().__init__(f"{topic}: field '{field}': {reason}")


class UnknownTopicError(MrcError):
    """A key expression or topic name that the registry does not know."""


class ConfigError(MrcError):
    """A configuration file or value that cannot be used."""

    def __init__(self, source: str, field: str, reason: str) -> None:
        self.source = source
        self.field = field
        self.reason = reason
        super().__init__(f"{source}: field '{field}': {reason}")


class CourseError(MrcError):
    """A course file that cannot be used."""

    def __init__(self, source: str, field: str, reason: str) -> None:
        self.source = source
        self.field = field
        self.reason = reason
        super().__init__(f"{source}: field '{field}': {reason}")


class BusError(MrcError):
    """The message bus could not be opened or used."""


class LogError(MrcError):
    """A log file that cannot be read or written."""

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f"{path}: {reason}")
