"""Synthetic operators: human-like tank-stick drivers for studies (DESIGN.md §7)."""

from services.operator.model import OperatorBatch
from services.operator.profiles import NUMBERS, OperatorError, OperatorProfile, profile
from services.operator.track import Track

__all__ = ["NUMBERS", "OperatorBatch", "OperatorError", "OperatorProfile", "Track", "profile"]
