"""The one codec: messages to JSON bytes and back, with typed errors naming topic and field."""

from __future__ import annotations

from typing import TypeVar

from pydantic import ValidationError

from schemas import messages as m
from schemas.errors import DecodeError, UnknownTopicError
from schemas.topics import TOPICS, Topic, parse_key

M = TypeVar("M", bound=m.Message)


def encode(msg: m.Message) -> bytes:
    """JSON bytes of `msg`."""
    return msg.__pydantic_serializer__.to_json(msg)


def _resolve(topic_or_key: str) -> Topic:
    found = TOPICS.get(topic_or_key)
    if found is not None:
        return found
    return parse_key(topic_or_key)[1]


def field_of(err: ValidationError) -> tuple[str, str]:
    """(field path, reason) of the first error of a pydantic ValidationError."""
    first = err.errors(include_url=False)[0]
    loc = ".".join(str(p) for p in first["loc"]) or "<payload>"
    return loc, first["msg"]


def decode(topic_or_key: str, payload: bytes | bytearray | memoryview | str) -> m.Message:
    """Validate `payload` as the model of a topic name (`stick`) or key (`mrc/r1/stick`).

    Raises DecodeError naming the topic and the field at fault, or UnknownTopicError.
    """
    try:
        topic = _resolve(topic_or_key)
    except UnknownTopicError:
        raise
    return decode_as(topic.model, payload, topic_or_key)


def decode_as(model: type[M], payload: bytes | bytearray | memoryview | str, where: str) -> M:
    """Validate `payload` as `model`; errors name `where` (a topic or key) and the field."""
    data = bytes(payload) if isinstance(payload, memoryview | bytearray) else payload
    try:
        return model.model_validate_json(data)
    except ValidationError as err:
        field, reason = field_of(err)
        raise DecodeError(where, field, reason) from err
