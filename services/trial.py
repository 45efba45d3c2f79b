"""What one trial is: robot, operator, condition, course, seed, and the seeds derived from it.

Services learn a trial from the `run` start event (so one set of processes can run many
trials, side by side on different robot ids); the in-process runner builds the same specs.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from functools import cached_property

from schemas.config import Config
from schemas.course import Course, load_course_text
from schemas.messages import Condition, RunEvent, RunKind

_PURPOSES = {"ir": 1, "operator": 2, "plant": 3}


def _crc(text: str) -> int:
    return zlib.crc32(text.encode("utf-8"))


@dataclass(frozen=True)
class TrialSpec:
    """One trial. `operator` is a profile number ("3"), a source spec ("script:FILE") or a
    person ("participant:P07")."""

    run_id: str
    robot: str
    operator: str
    condition: Condition
    course_name: str
    course_text: str
    seed: int
    body_radius: float = 0.11
    practice: bool = False  # logged, left out of Table 2 and Fig. 10

    @cached_property
    def course(self) -> Course:
        return load_course_text(self.course_text, f"course of run {self.run_id}", self.body_radius)

    def seed_for(self, purpose: str) -> list[int]:
        """Entropy for `purpose`'s generator. The operator's noise depends on (seed, operator)
        only, so one operator makes the same mistakes in every condition (paired design)."""
        if purpose == "operator":
            return [self.seed, _crc(self.operator), _PURPOSES[purpose]]
        return [self.seed, _crc(self.operator), _crc(self.condition), _PURPOSES[purpose]]

    def event(self, kind: RunKind, seq: int, t: float, detail: str = "") -> RunEvent:
        """This trial's `run` event of `kind` (ready, goal, timeout, abort, end)."""
        return RunEvent(
            seq=seq,
            t=t,
            run_id=self.run_id,
            operator=self.operator,
            condition=self.condition,
            course=self.course_name,
            seed=self.seed,
            kind=kind,
            detail=detail,
            practice=self.practice,
        )

    def start_event(self, seq: int, t: float, cfg: Config, software: str) -> RunEvent:
        """The `start` event, with what makes a log self-contained: course text, the whole
        configuration and the software version."""
        return self.event("start", seq, t).model_copy(
            update={
                "course_text": self.course_text,
                "config_json": cfg.model_dump_json(),
                "software": software,
            }
        )

    @classmethod
    def from_event(cls, robot: str, ev: RunEvent, body_radius: float) -> TrialSpec:
        return cls(
            run_id=ev.run_id,
            robot=robot,
            operator=ev.operator,
            condition=ev.condition,
            course_name=ev.course,
            course_text=ev.course_text,
            seed=ev.seed,
            body_radius=body_radius,
            practice=ev.practice,
        )


def software_version() -> str:
    """The installed mrc version (for logs)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"mrc {version('mrc')}"
    except PackageNotFoundError:
        return "mrc (not installed)"
