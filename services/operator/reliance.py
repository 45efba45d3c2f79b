"""What an operator attends to, given what the robot does for them: reliance on assistance.

A person drives within the attention they have (task-difficulty homeostasis, Fuller 2005):
every subtask they carry themselves costs speed. Two subtasks can be handed to the robot:

- **walls**: keeping the outline off the walls. Carried, it caps the speed they dare at
  `wall_time` seconds of clearance (the steering law, Accot & Zhai 1997: the speed a
  person holds in a tunnel grows with its width), so they creep beside a wall and slow
  where a bend's end wall comes up. Handed over, the cap is divided by the share they
  still carry, and vanishes as that share goes to zero.
- **cup**: keeping the carried object upright. Carried, they raise their speed at most at
  `care_accel` (a person carrying a full cup speeds up gently). Handed over, the ramp
  steepens the same way.

What they carry is their workload, (1 + walls carried + cup carried) / 3 of the whole task
(driving the path is always theirs). With attention to spare a person errs less (Wickens'
multiple resources): the chance of noticing a bend late, of a jab, and the size of the
remnant all scale with it, so a1 (workload 1) keeps the profile's calibrated values.

How much they hand over is their reliance on the assistance, 0..1 (Lee & See 2004): it
starts at `trust_prior` for an assistance they are told of (the paper's participants knew
the condition; an assistance they are not told of starts at 0 and is never relied on),
grows towards 1 at `trust_rate` while they drive and the robot keeps off the walls (the
experience of it working), and loses `trust_loss` of itself at each touch they see
(Lee & Moray 1992: trust falls at a failure, recovers with uneventful use). The condition
enters only as the set of assistances it provides; nothing here depends on its name.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from schemas.messages import Condition
from services.operator.track import FloatArray

# What each condition does for the operator, as participants are told (DESIGN §2): a2 keeps
# the robot off the walls (Eq. 3-5); a3 also keeps the object upright (Eq. 16-20); a4 is a3
# with the stopping-distance governor.
ASSISTANCE: dict[Condition, frozenset[str]] = {
    "a1": frozenset(),
    "a2": frozenset({"walls"}),
    "a3": frozenset({"walls", "cup"}),
    "a4": frozenset({"walls", "cup"}),
}
TASKS = ("walls", "cup")
CARRY_FLOOR = 1e-3  # a share carried below this counts as fully handed over
MOVING = 0.05  # m/s: slower than this the operator sees nothing of the assistance working


class Reliance:
    """Per robot, the reliance on each assistance and the share of each subtask still carried."""

    def __init__(self, conditions: Sequence[Condition], p: dict[str, FloatArray]) -> None:
        self.p = p
        told = {task: np.array([task in ASSISTANCE[c] for c in conditions]) for task in TASKS}
        self.offered = told
        self.trust = {task: np.where(told[task], p["trust_prior"], 0.0) for task in TASKS}
        self._touching = np.zeros(len(conditions), dtype=np.bool_)

    def carried(self, task: str) -> FloatArray:
        """Share of `task` the operator still does themselves (1: all of it)."""
        out: FloatArray = 1.0 - self.trust[task]
        return out

    def update(self, dt: float, speed: FloatArray, touching: npt.NDArray[np.bool_]) -> None:
        """Experience over `dt` s: driving at `speed` (m/s) with the outline touching a wall
        (bool per robot) or not."""
        p = self.p
        onset = touching & ~self._touching
        self._touching = touching.astype(np.bool_)
        uneventful = (np.abs(speed) > MOVING) & ~self._touching
        grow = 1.0 - np.exp(-p["trust_rate"] * dt)
        for task in TASKS:
            t = self.trust[task]
            t = np.where(self.offered[task] & uneventful, t + grow * (1.0 - t), t)
            if task == "walls":  # a touch is the wall assistance failing before their eyes
                t = np.where(self.offered[task] & onset, t * (1.0 - p["trust_loss"]), t)
            self.trust[task] = t

    def workload(self) -> FloatArray:
        """Share of the whole task they still carry, 1/3..1 (the path is always theirs)."""
        out: FloatArray = (1.0 + self.carried("walls") + self.carried("cup")) / 3.0
        return out

    def wall_speed(self, room: FloatArray) -> FloatArray:
        """The speed (m/s) they dare with `room` (m) between the outline and the nearest
        wall, for the share of wall keeping they carry; inf when they carry none."""
        carry = self.carried("walls")
        cap = np.maximum(room, 0.0) / (self.p["wall_time"] * np.maximum(carry, CARRY_FLOOR))
        out: FloatArray = np.where(carry > CARRY_FLOOR, self.p["wall_creep"] + cap, np.inf)
        return out

    def speed_up(self) -> FloatArray:
        """The acceleration (m/s²) at which they let their wanted speed rise; inf when they
        carry none of the cup."""
        carry = self.carried("cup")
        out: FloatArray = np.where(
            carry > CARRY_FLOOR,
            self.p["care_accel"] / np.maximum(carry, CARRY_FLOOR),
            np.inf,
        )
        return out
