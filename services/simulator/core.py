"""The simulator's whole per-tick work for B robots on one course, without any I/O.

The simulator node and the in-process runner both drive this, so a distributed trial and an
in-process one step the same code in the same order: physics, encoders, IR when due, truth.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from schemas.config import Config
from schemas.course import Course
from services.safety.rules import GoalLine, GoalWatch
from services.simulator.carried_object import ObjectParams, ObjectState, object_step
from services.simulator.ir import IrParams, SampleHold, cast, measure
from services.simulator.plant import PlantParams, PlantState, encoder_counts, plant_step
from services.simulator.walls import Walls

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class TruthRows:
    """Ground truth of B robots at one instant, with aggregates since the previous rows."""

    x: FloatArray
    y: FloatArray
    phi: FloatArray
    v: FloatArray
    omega: FloatArray
    accel: FloatArray
    lat_accel: FloatArray
    tilt: FloatArray
    slide: FloatArray
    toppled: BoolArray
    contact: BoolArray
    clearance: FloatArray
    peak_accel: FloatArray
    min_clearance: FloatArray
    sliding: BoolArray

    def fields(self, i: int) -> dict[str, Any]:
        """Robot i's row as the fields of a TruthState (Python floats and bools)."""
        return {
            "x": float(self.x[i]),
            "y": float(self.y[i]),
            "phi": float(self.phi[i]),
            "v": float(self.v[i]),
            "omega": float(self.omega[i]),
            "accel": float(self.accel[i]),
            "lat_accel": float(self.lat_accel[i]),
            "tilt": float(self.tilt[i]),
            "slide": float(self.slide[i]),
            "toppled": bool(self.toppled[i]),
            "contact": bool(self.contact[i]),
            "clearance": float(self.clearance[i]),
            "peak_accel": float(self.peak_accel[i]),
            "min_clearance": float(self.min_clearance[i]),
            "sliding": bool(self.sliding[i]),
        }


class SimulatorBatch:
    """Plant, carried object and IR sensors of B robots; one random stream per robot."""

    def __init__(self, cfg: Config, course: Course, seeds: Sequence[Sequence[int]]) -> None:
        self.cfg = cfg
        self.course = course
        self.b = len(seeds)
        self.plant = PlantParams.from_config(cfg)
        self.obj_params = ObjectParams.from_config(cfg)
        self.ir_params = IrParams.from_config(cfg)
        self.walls = Walls.from_course(course)
        self.radius = cfg.robot.body_radius
        self.dt = cfg.plant.dt
        self.state = PlantState.at(
            [course.start] * self.b, self.walls, self.radius, params=self.plant
        )
        self.obj = ObjectState.rest(self.b)
        self.rngs = [np.random.default_rng(list(s)) for s in seeds]
        self.ir_hold: SampleHold[FloatArray] = SampleHold(cfg.sensors.period)
        self.goal_line = GoalLine(course)
        self.goals = [GoalWatch(self.goal_line) for _ in range(self.b)]
        self.steps = 0
        self._reset_aggregates()

    def _reset_aggregates(self) -> None:
        self._peak = self._felt()
        self._min_clear = self.state.clearance.copy()
        self._sliding = self.obj.sliding.copy()
        self._contact = self.state.contact.copy()

    def physics(self, torque: npt.ArrayLike, brake: npt.ArrayLike, duration: float) -> None:
        """Advance by `duration` s (whole physics steps) with torques (B, 2) and brakes (B,)."""
        steps = max(1, round(duration / self.dt))
        tq = np.asarray(torque, dtype=np.float64).reshape(self.b, 2)
        br = np.asarray(brake, dtype=np.bool_).reshape(self.b)
        for _ in range(steps):
            self.state = plant_step(self.plant, self.state, tq, br, self.walls, self.dt)
            self.obj = object_step(
                self.obj_params, self.obj, self.state.accel, self.dt, self._lat()
            )
            np.maximum(self._peak, self._felt(), out=self._peak)
            np.minimum(self._min_clear, self.state.clearance, out=self._min_clear)
            self._sliding |= self.obj.sliding
            self._contact |= self.state.contact
        self.steps += steps

    def _felt(self) -> FloatArray:
        """|the acceleration the object feels|: the peak the truth reports and the safety
        monitor's tumble onset is judged on."""
        if self.cfg.object.planar:
            return np.hypot(self.state.accel, self.state.lat_accel)
        return np.abs(self.state.accel)

    def _lat(self) -> FloatArray | None:
        """The sideways acceleration the object feels (None: the paper's fore-aft only)."""
        return self.state.lat_accel if self.cfg.object.planar else None

    @property
    def t(self) -> float:
        """Simulated time (s), counted in whole steps so that it never drifts."""
        return self.steps * self.dt

    def encoders(self) -> IntArray:
        """(B, 2) encoder counts [left, right]."""
        return encoder_counts(self.plant, self.state)

    def ir_due(self) -> bool:
        return self.ir_hold.due(self.t)

    def ir(self) -> FloatArray:
        """A new (B, 4m) IR scan at the current time (call when `ir_due`)."""
        s = self.state
        true = cast(self.ir_params, self.walls, s.x, s.y, s.phi)
        # Each robot's noise from its own generator, so a robot's readings do not depend on
        # which robots share the batch.
        rows = [measure(self.ir_params, true[i : i + 1], self.rngs[i]) for i in range(self.b)]
        return self.ir_hold.hold(self.t, np.concatenate(rows, axis=0))

    def truth(self) -> TruthRows:
        """Ground truth now, with peak |accel|, least clearance, sliding and contact since the
        previous call; resets those aggregates."""
        s, o = self.state, self.obj
        rows = TruthRows(
            x=s.x.copy(),
            y=s.y.copy(),
            phi=s.phi.copy(),
            v=s.v.copy(),
            omega=s.omega.copy(),
            accel=s.accel.copy(),
            lat_accel=s.lat_accel.copy(),
            tilt=o.tilt.copy(),
            slide=o.slide.copy(),
            toppled=o.toppled.copy(),
            contact=self._contact.copy(),
            clearance=s.clearance.copy(),
            peak_accel=self._peak.copy(),
            min_clearance=self._min_clear.copy(),
            sliding=self._sliding.copy(),
        )
        self._reset_aggregates()
        return rows

    def goal_time(self, i: int, t: float, x: float, y: float) -> float | None:
        """Feed robot i's published position; the goal-crossing time once it crosses."""
        return self.goals[i].feed(t, x, y)
