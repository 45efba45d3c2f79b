"""Refuse a configuration whose Eq. (15) fails in the narrowest corridor of its course."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from schemas.config import Config
from schemas.course import Course
from schemas.errors import ConfigError, CourseError
from services.controller.stability import StabilityReport, analyse

FloatArray = npt.NDArray[np.float64]
SAMPLE_STEP = 0.01  # m between centreline samples: finer than any wall detail we ship


@dataclass(frozen=True)
class Eq15Check:
    """Eq. (15) for a course: D (m, inf when the centreline is never between two walls),
    v0 (m/s), the analysis (None without a corridor or a body that does not fit), the ψ_i
    (deg) that fail it, and whether it was let through by force."""

    course: str
    half_width: float
    speed: float
    report: StabilityReport | None
    failing: tuple[float, ...]
    forced: bool

    @property
    def ok(self) -> bool:
        """Eq. (15) holds (or there is no corridor for it to fail in)."""
        return math.isinf(self.half_width) or (self.report is not None and not self.failing)


def top_speed(cfg: Config) -> float:
    """2·u_max/C_v, m/s: the steady speed of full sticks (the default v0 of `mrc stability`)."""
    return 2.0 * cfg.reference.stick_force / cfg.reference.c_v


def corridor_half_width(course: Course, step: float = SAMPLE_STEP) -> float:
    """D, m: half the least distance between walls across the centreline.

    At points `step` apart along the centreline, a ray each way along the normal finds the
    nearest wall or obstacle edge; the width there is the sum of the two. Points with a side
    open to infinity are no corridor and skipped; inf if there is none at all.
    """
    points, normals = _samples(np.asarray(course.centreline, dtype=np.float64), step)
    segs = course.segments
    left = _ray_distances(points, normals, segs)
    right = _ray_distances(points, -normals, segs)
    width = left + right
    width = width[np.isfinite(width)]
    return float(width.min()) / 2.0 if width.size else math.inf


def check_eq15(
    cfg: Config, course: Course, force: bool = False, speed: float | None = None
) -> Eq15Check:
    """Eq. (15), C_φ D sin ψ_i − I v0 cos ψ_i > 0 for every ψ_i, at the course's half width D
    and v0 = `speed` (default the top speed). Raises ConfigError naming reference.c_phi (or
    CourseError if the body does not fit) unless `force`; the check either way."""
    d = corridor_half_width(course)
    v0 = top_speed(cfg) if speed is None else speed
    if math.isinf(d):
        return Eq15Check(course.name, d, v0, None, (), force)
    try:
        report = analyse(cfg, d, v0)
    except ConfigError as exc:
        if force:
            return Eq15Check(course.name, d, v0, None, tuple(cfg.reference.sensor_angles_deg), True)
        raise CourseError(
            course.name,
            "walls",
            f"the narrowest corridor (half width D = {d:.3f} m) leaves no room for the "
            f"robot's sensors: {exc.reason}; pass --force to run anyway",
        ) from exc
    failing = tuple(
        psi for psi, holds in zip(report.psi_deg, report.eq15, strict=True) if not holds
    )
    if failing and not force:
        raise ConfigError(
            "config",
            "reference.c_phi",
            f"Eq. (15) fails in course '{course.name}' (half width D = {d:.3f} m, "
            f"v0 = {v0:.3g} m/s) for ψ = {', '.join(f'{p:g}' for p in failing)} deg: "
            f"C_φ = {report.c_phi:g} N m s/rad, it needs more than {report.min_c_phi:.3g}; "
            "pass --force to run anyway",
        )
    return Eq15Check(course.name, d, v0, report, failing, force and bool(failing))


def _samples(line: FloatArray, step: float) -> tuple[FloatArray, FloatArray]:
    """Points along polyline `line` (N, 2), at most `step` apart, and the unit left normal of
    the segment each lies on; zero-length segments are skipped."""
    pts: list[FloatArray] = []
    nrm: list[FloatArray] = []
    for a, b in itertools.pairwise(line):
        length = float(np.hypot(*(b - a)))
        if length == 0.0:
            continue
        n = max(1, math.ceil(length / step))
        t = np.linspace(0.0, 1.0, n + 1)[:, None]
        tangent = (b - a) / length
        pts.append(a + t * (b - a))
        nrm.append(np.tile([-tangent[1], tangent[0]], (n + 1, 1)))
    if not pts:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.concatenate(pts), np.concatenate(nrm)


def _ray_distances(points: FloatArray, dirs: FloatArray, segs: FloatArray) -> FloatArray:
    """Distance from each point along its unit direction to the first segment hit (inf: none).

    Ray p + s·d meets segment a + u·e where s = (q × e)/(d × e), u = (q × d)/(d × e), q = a − p.
    """
    a = segs[None, :, 0, :]
    e = segs[None, :, 1, :] - a
    q = a - points[:, None, :]
    d = dirs[:, None, :]
    denom = _cross(d, e)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = _cross(q, e) / denom
        u = _cross(q, d) / denom
    hit = (np.abs(denom) > 1e-12) & (s >= -1e-9) & (u >= -1e-9) & (u <= 1.0 + 1e-9)
    dist: FloatArray = np.where(hit, np.maximum(s, 0.0), np.inf).min(axis=1, initial=np.inf)
    return dist


def _cross(x: FloatArray, y: FloatArray) -> FloatArray:
    out: FloatArray = x[..., 0] * y[..., 1] - x[..., 1] * y[..., 0]
    return out
