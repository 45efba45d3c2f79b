"""JSON Schema export of every topic's model (the MCAP channel schemas use the same)."""

from __future__ import annotations

from functools import cache
from typing import Any

from schemas import messages as m
from schemas.topics import TOPICS


@cache
def model_schema(model: type[m.Message]) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of `model`, titled with its name."""
    s = model.model_json_schema(mode="serialization")
    s["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return s


def all_schemas() -> dict[str, dict[str, Any]]:
    """Topic name -> JSON Schema of its model."""
    return {name: model_schema(t.model) for name, t in TOPICS.items()}
