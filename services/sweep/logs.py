"""MCAP logs of chosen sweep trials, through the recorder's own routing (same files, same
format as `mrc experiment`'s, so `mrc report` and `mrc plot` read them).

The in-process runner has no bus: this writes what the services would have published for
a trial, from the runner's hooks. Run events `start`, then `goal` or `timeout`, then `end`;
truth at every truth tick up to the trial's end; sticks at every stick tick (the deflection
the controller applied, u / stick force, deadman held); reference at its period.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from schemas import messages as m
from schemas.codec import encode
from schemas.config import Config
from schemas.topics import key
from services.controller.core import ControlStep
from services.inprocess import TrialOutcome
from services.recorder.routing import Routing, RoutingOptions, publish_ns
from services.simulator.carried_object import ObjectState
from services.simulator.core import TruthRows
from services.simulator.plant import PlantState
from services.trial import TrialSpec, software_version


class TrialLogs:
    """The logs of `chosen` (indices into the batch's specs), written into `out`."""

    def __init__(
        self, out: Path, cfg: Config, specs: Sequence[TrialSpec], chosen: Sequence[int]
    ) -> None:
        self.cfg = cfg
        self.specs = specs
        self.chosen = list(chosen)
        self.routing = Routing(RoutingOptions(out=out))
        self.open = dict.fromkeys(self.chosen, True)
        self.seqs: dict[tuple[int, str], int] = {}
        dt = cfg.timing.control_period
        self.stick_every = max(1, round(cfg.timing.stick_period / dt))
        self.ref_every = max(1, round(cfg.timing.reference_period / dt))
        soft = software_version()
        for i in self.chosen:
            self._put(i, "run", specs[i].start_event(self._seq(i, "run"), 0.0, cfg, soft))

    def _seq(self, i: int, name: str) -> int:
        n = self.seqs.get((i, name), 0)
        self.seqs[(i, name)] = n + 1
        return n

    def _put(self, i: int, name: str, msg: m.Message) -> None:
        self.routing.handle(publish_ns(msg.t), key(name, self.specs[i].robot), encode(msg))

    def truth(self, k: int, t: float, rows: TruthRows, done: np.ndarray) -> None:
        """Truth of the open trials; a trial closes after the row of its goal crossing
        (`done`) or of the time limit."""
        limit = self.specs[0].course.time_limit
        for i in self.chosen:
            if not self.open[i]:
                continue
            seq = self._seq(i, "truth")
            self._put(i, "truth", m.TruthState.model_construct(seq=seq, t=t, **rows.fields(i)))
            if done[i] or t >= limit - 1e-9:
                self.open[i] = False

    def tick(
        self, k: int, t: float, plant: PlantState, obj: ObjectState, step: ControlStep
    ) -> None:
        """Sticks and reference of the open trials, at their periods."""
        if k % self.stick_every and k % self.ref_every:
            return
        ref, force = step.ref, self.cfg.reference.stick_force
        for i in self.chosen:
            if not self.open[i]:
                continue
            cond = self.specs[i].condition
            if k % self.stick_every == 0:
                left = float(np.clip(ref.u_l[i] / force, -1.0, 1.0))
                right = float(np.clip(ref.u_r[i] / force, -1.0, 1.0))
                seq = self._seq(i, "stick")
                self._put(i, "stick", m.StickInput(seq=seq, t=t, left=left, right=right,
                                                   deadman=True, source="operator"))  # fmt: skip
            if k % self.ref_every == 0:
                self._put(i, "reference", _reference(self._seq(i, "reference"), t, ref, i, cond))

    def close(self, outcomes: Sequence[TrialOutcome]) -> list[Path]:
        """End events from the runner's outcomes; close every file; the files written."""
        written: list[Path] = []
        self.routing.on_file = lambda e: written.append(e.path) if e.kind == "closed" else None
        for i in self.chosen:
            o, spec = outcomes[i], self.specs[i]
            end_t = o.end_t if o.end_t is not None else 0.0
            kind: m.RunKind = "goal" if o.ended == "goal" else "timeout"
            detail = f"crossed at {o.goal_t:.4f} s" if o.goal_t is not None else ""
            self._put(i, "run", spec.event(kind, self._seq(i, "run"), end_t, detail))
            self._put(i, "run", spec.event("end", self._seq(i, "run"), end_t))
        self.routing.close_all("sweep done")
        return written


def _reference(seq: int, t: float, ref: object, i: int, cond: m.Condition) -> m.ReferenceState:
    def f(name: str) -> float:
        return float(getattr(ref, name)[i])

    d_l, d_r = f("d_l"), f("d_r")
    return m.ReferenceState(
        seq=seq, t=t, u_l=f("u_l"), u_r=f("u_r"), v=f("v"), omega=f("omega"),
        v_dot=f("v_dot"), omega_dot=f("omega_dot"), mass=f("mass"), steer=f("steer"),
        brake=f("brake"), governor=f("governor"),
        d_l=None if np.isnan(d_l) else d_l, d_r=None if np.isnan(d_r) else d_r,
        wheel_l=f("wheel_l"), wheel_r=f("wheel_r"),
        avoidance=cond != "a1", tumble_limit=cond in ("a3", "a4"), condition=cond,
    )  # fmt: skip
