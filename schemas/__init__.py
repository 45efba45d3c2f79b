"""Wire messages, the topic registry, the codec, courses and configuration of mrc."""

from schemas.codec import decode, encode
from schemas.config import Config, load_config
from schemas.course import Course, load_course
from schemas.errors import ConfigError, CourseError, DecodeError, MrcError
from schemas.topics import TOPICS, key, topic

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
