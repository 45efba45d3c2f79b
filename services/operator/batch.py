"""Synthetic operators as a batch, one per robot, fed the robots' truth (as a person watches
the robot): shared by the stick reader and the in-process runner."""

from __future__ import annotations

import numpy as np

from schemas.config import Config
from schemas.course import Course
from schemas.messages import Condition, TruthState
from services.operator.model import OperatorBatch
from services.operator.profiles import profile
from services.stick.source import StickSourceError


def operator_number(spec: str) -> int | None:
    """3 for 'operator:3' or '3'; 1 for 'operator'; None for other sources."""
    if spec.isdigit():
        return int(spec)
    kind, _, arg = spec.partition(":")
    if kind == "operator":
        if arg and not arg.isdigit():
            raise StickSourceError(f"--source {spec!r}: operator takes a profile number 1-10")
        return int(arg) if arg else 1
    return None


class Operators:
    """A batch of synthetic operators, one per row: (robot index, profile number, seed
    entropy, the condition the operator is told)."""

    def __init__(
        self, cfg: Config, course: Course, rows: list[tuple[int, int, list[int], Condition]]
    ) -> None:
        self.index = [i for i, _, _, _ in rows]
        seeds = [int(np.random.SeedSequence(s).generate_state(1)[0]) for _, _, s, _ in rows]
        self.batch = OperatorBatch(
            [profile(n) for _, n, _, _ in rows], course, cfg, seeds, [c for *_, c in rows]
        )

    def step(self, t: float, truths: list[TruthState | None]) -> tuple[np.ndarray, np.ndarray]:
        obs = np.array(
            [
                (tr.x, tr.y, tr.phi, tr.v, tr.omega) if tr is not None else (np.nan,) * 5
                for tr in truths
            ]
        ).reshape(-1, 5)
        return self.step_arrays(t, obs)

    def step_arrays(self, t: float, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sticks from observations (B, 5): x, y, phi, v, omega."""
        left, right = self.batch.step(t, obs[:, 0], obs[:, 1], obs[:, 2], obs[:, 3], obs[:, 4])
        return np.asarray(left, dtype=np.float64), np.asarray(right, dtype=np.float64)
