"""Ten synthetic operator profiles, 1 careful and slow ... 10 fast and sloppy.

Each profile is a frozen dataclass of every parameter of the operator model (units in the
field comments). The table is hand-made so it can be tuned in the closed loop: skill falls
with n overall, but not in every column (a fast driver may react quickly, a slow one late).
A profile's `number` also keys its random stream, with the run's seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

from schemas.errors import MrcError


class OperatorError(MrcError):
    """An operator profile or batch that cannot be used."""


@dataclass(frozen=True)
class OperatorProfile:
    """Parameters of one synthetic driver (SI units; sticks are deflections in [-1, 1])."""

    number: int  # 1..10, also part of the random stream's key
    label: str  # a word for the skill level
    # perception and motor
    delay: float = 0.25  # s: acts on what it saw this long ago (0.15-0.4)
    lag: float = 0.2  # s: neuromuscular first-order time constant of the hands (0.1-0.3)
    anticipation: float = 0.8  # 0..1: share of its own delay it predicts forward (unicycle)
    remnant: float = 0.02  # stick: standard deviation of the remnant (noise) on each stick
    remnant_tau: float = 0.2  # s: correlation time of the remnant (first-order filtered)
    # path following and speed choice
    preferred_speed: float = 0.5  # m/s: cruising speed on a straight
    look_ahead: float = 0.35  # m: pure-pursuit look-ahead at standstill
    look_ahead_time: float = 0.4  # s: look-ahead grows by this times the speed
    preview: float = 2.5  # m: how far ahead it looks for bends when choosing a speed
    bend_window: float = 0.6  # m: a corner of turn θ is seen as an arc θ/window sharp
    bend_margin: float = 0.8  # 0..1: share of its believed turning ability it uses in bends
    decel: float = 0.5  # m/s²: the deceleration it plans with when slowing for a bend
    steer_gain: float = 1.0  # 1 = exact pure pursuit; > 1 steers harder
    speed_gain: float = 3.0  # N per m/s: how hard it pushes on a speed error
    max_deflection: float = 0.6  # 0..1: how far it normally pushes a stick
    # its rough internal model of the robot (factors on Config's C_v, C_φ, stick_force)
    belief_cv: float = 1.0
    belief_cphi: float = 1.0
    belief_force: float = 1.0
    # mistakes
    jab_rate: float = 0.0  # 1/s: brief large deflections (Poisson)
    jab_size: float = 1.0  # stick: deflection of a jab
    jab_duration: float = 0.2  # s: mean length of a jab (uniform 0.5x-1.5x)
    jab_reverse: float = 0.5  # 0..1: share of jabs that pull back instead of pushing
    late_turn_prob: float = 0.0  # 0..1: chance that it notices a given bend late
    late_turn_delay: float = 0.8  # s: how late, at most (uniform 0.5x-1x)
    hard_stop_prob: float = 0.0  # 0..1: chance it slams full reverse when too fast / close
    hard_stop_level: float = 1.0  # stick: reverse deflection of a hard stop
    hard_stop_duration: float = 0.4  # s
    hard_stop_margin: float = 0.3  # fraction over the speed it wants that counts "too fast"
    close_distance: float = 0.12  # m: gap ahead (body to wall) that counts "too close"
    overcorrect_prob: float = 0.0  # 0..1: chance a large heading error is over-corrected
    overcorrect_gain: float = 2.0  # steering multiplier while over-correcting
    overcorrect_duration: float = 0.6  # s
    overcorrect_trigger: float = 0.35  # rad: heading error to the look-ahead point that
    # counts as large
    backup_speed: float = 0.2  # m/s: reverses at this speed after touching a wall
    backup_time: float = 1.2  # s
    shaken_time: float = 5.0  # s: after backing off it drives on slower for this long
    shaken_speed: float = 0.5  # 0..1: share of the speed it wants that it dares while shaken
    stall_time: float = 1.0  # s: wanting to go, robot still this long: it pushes ahead
    push_time: float = 3.0  # s: it pushes both sticks straight ahead at most this long
    push_level: float = 1.0  # stick: how far it pushes them
    # reliance on the assistance (services/operator/reliance.py)
    wall_time: float = 0.5  # s: keeping off the walls itself, it dares clearance / this
    wall_creep: float = 0.1  # m/s: ... plus this, the speed it creeps at however close
    care_accel: float = 0.8  # m/s²: keeping the cup upright itself, it speeds up at most so
    trust_prior: float = 0.6  # 0..1: reliance on an assistance it is told of, at the start
    trust_rate: float = 0.1  # 1/s: uneventful driving with it raises reliance this fast
    trust_loss: float = 0.5  # 0..1: share of its reliance on wall keeping lost at a touch

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise OperatorError(f"operator profile {self.number}: {f.name} is not finite")
        unit = (
            "anticipation",
            "bend_margin",
            "max_deflection",
            "jab_reverse",
            "shaken_speed",
            "push_level",
            "trust_prior",
            "trust_loss",
        )
        prob = ("late_turn_prob", "hard_stop_prob", "overcorrect_prob")
        for name in (*unit, *prob, "jab_size", "hard_stop_level"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise OperatorError(
                    f"operator profile {self.number}: {name} {getattr(self, name)} not in [0, 1]"
                )
        positive = (
            "delay", "lag", "remnant_tau", "preferred_speed", "look_ahead", "preview",
            "bend_window", "decel", "jab_duration", "belief_cv", "belief_cphi", "belief_force",
            "hard_stop_duration", "overcorrect_duration", "backup_time", "shaken_time",
            "stall_time", "push_time", "wall_time", "care_accel",
        )  # fmt: skip
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise OperatorError(f"operator profile {self.number}: {name} must be positive")
        for name in ("wall_creep", "trust_rate"):
            if getattr(self, name) < 0.0:
                raise OperatorError(f"operator profile {self.number}: {name} must be >= 0")
        if self.max_deflection <= 0.0:
            raise OperatorError(f"operator profile {self.number}: max_deflection must be > 0")

    def describe(self) -> str:
        """One line: the skill and the parameters that shape a run most."""
        return (
            f"operator {self.number} ({self.label}): {self.preferred_speed:.2f} m/s, "
            f"stick ≤ {self.max_deflection:.2f}, delay {self.delay:.2f} s, "
            f"lag {self.lag:.2f} s, jabs {self.jab_rate:.2f}/s, "
            f"late turns {self.late_turn_prob:.0%}, hard stops {self.hard_stop_prob:.0%}, "
            f"over-corrections {self.overcorrect_prob:.0%}"
        )

    def with_(self, **changes: Any) -> OperatorProfile:
        """A copy with some parameters changed (for tuning and tests)."""
        return replace(self, **changes)


# Columns: label, delay, lag, anticipation, remnant, preferred_speed, max_deflection,
# speed_gain, jab_rate, late_turn_prob, late_turn_delay, hard_stop_prob, overcorrect_prob.
_TABLE: dict[int, tuple[Any, ...]] = {
    1: ("careful", 0.22, 0.20, 0.9, 0.02, 0.45, 0.55, 3.0, 0.00, 0.0, 0.8, 0.0, 0.0),
    2: ("cautious", 0.30, 0.25, 0.8, 0.03, 0.55, 0.60, 5.0, 0.01, 0.0, 0.8, 0.2, 0.1),
    3: ("steady", 0.18, 0.15, 0.8, 0.03, 0.70, 0.75, 8.0, 0.03, 0.2, 1.0, 0.5, 0.2),
    4: ("hesitant", 0.36, 0.28, 0.6, 0.05, 0.60, 0.70, 6.0, 0.02, 0.3, 1.0, 0.4, 0.3),
    5: ("keen", 0.25, 0.18, 0.7, 0.04, 0.80, 0.85, 12.0, 0.04, 0.3, 1.0, 0.5, 0.3),
    6: ("quick", 0.16, 0.12, 0.7, 0.05, 0.90, 0.90, 15.0, 0.05, 0.3, 1.0, 0.7, 0.3),
    7: ("distracted", 0.38, 0.22, 0.5, 0.06, 0.75, 0.80, 10.0, 0.06, 0.6, 1.3, 0.3, 0.5),
    8: ("bold", 0.28, 0.14, 0.6, 0.05, 0.95, 1.00, 20.0, 0.05, 0.4, 1.1, 0.5, 0.4),
    9: ("erratic", 0.32, 0.30, 0.4, 0.07, 1.00, 0.95, 18.0, 0.08, 0.6, 1.2, 0.4, 0.5),
    10: ("reckless", 0.24, 0.10, 0.5, 0.08, 1.00, 1.00, 30.0, 0.10, 0.6, 1.2, 0.6, 0.6),
}
_COLUMNS = (
    "label", "delay", "lag", "anticipation", "remnant", "preferred_speed", "max_deflection",
    "speed_gain", "jab_rate", "late_turn_prob", "late_turn_delay", "hard_stop_prob",
    "overcorrect_prob",
)  # fmt: skip

# Reliance (services/operator/reliance.py). Columns: wall_time (s), care_accel (m/s²),
# trust_prior, trust_rate (1/s). Careful drivers give themselves more time beside a wall and
# rely less on what they are told; bold ones the reverse (propensity to trust varies between
# people far more than with skill: Lee & See 2004).
_RELIANCE: dict[int, tuple[float, float, float, float]] = {
    1: (0.90, 0.8, 0.40, 0.08),
    2: (0.80, 0.9, 0.35, 0.08),
    3: (0.60, 1.2, 0.60, 0.10),
    4: (0.80, 1.0, 0.40, 0.06),
    5: (0.55, 1.3, 0.60, 0.10),
    6: (0.45, 1.5, 0.70, 0.12),
    7: (0.60, 1.2, 0.50, 0.08),
    8: (0.45, 1.8, 0.75, 0.12),
    9: (0.50, 1.6, 0.60, 0.10),
    10: (0.40, 2.0, 0.80, 0.15),
}
_RELIANCE_COLUMNS = ("wall_time", "care_accel", "trust_prior", "trust_rate")

NUMBERS = tuple(sorted(_TABLE))


def profile(n: int) -> OperatorProfile:
    """Operator profile `n` (1..10)."""
    if isinstance(n, bool) or not isinstance(n, int) or n not in _TABLE:
        raise OperatorError(f"operator: no profile {n!r}; profiles are {NUMBERS[0]}..{NUMBERS[-1]}")
    values = dict(zip(_COLUMNS, _TABLE[n], strict=True))
    values.update(zip(_RELIANCE_COLUMNS, _RELIANCE[n], strict=True))
    return OperatorProfile(number=n, **values)
