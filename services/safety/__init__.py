"""Safety rules shared by the online monitor and the offline report: one implementation."""

from services.safety.rules import (
    GoalLine,
    GoalWatch,
    Occurrence,
    RulesSummary,
    SafetyRules,
    StaleWatch,
)

__all__ = ["GoalLine", "GoalWatch", "Occurrence", "RulesSummary", "SafetyRules", "StaleWatch"]
