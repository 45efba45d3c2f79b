"""Linear stability of the reference model between two parallel walls: Eq. (6)-(15)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from schemas.config import Config
from schemas.errors import ConfigError


@dataclass(frozen=True)
class StabilityReport:
    """Eq. (13)'s polynomial, its roots and which of Eq. (14)/(15) hold, for D and v0."""

    half_width: float  # D, m
    speed: float  # v0, m/s
    c_phi: float  # C_φ configured, N m s/rad
    psi_deg: tuple[float, ...]  # ψ_i, deg from the wheel axis
    a: tuple[float, ...]  # a_i of Eq. (7), m: sensor-to-wall distance on the centreline
    b: tuple[float, ...]
    c: tuple[float, ...]
    p: tuple[float, ...]  # p_i of Eq. (8): slope of d^(−1/n) at a_i
    in_range: tuple[bool, ...]  # a_i <= range_max: the sensor sees the wall on the centreline
    coefficients: tuple[float, float, float, float]  # s³, s², s, 1
    roots: tuple[complex, ...]
    eq14: bool
    eq15: tuple[bool, ...]
    min_c_phi: float  # least C_φ for which Eq. (15) holds for every ψ_i

    @property
    def stable(self) -> bool:
        """All roots in the open left half plane (and some sensor sees the walls)."""
        return any(self.in_range) and all(r.real < 0.0 for r in self.roots)

    @property
    def verdict(self) -> str:
        """'stable', 'NOT stable', or 'neutral' when no sensor sees the walls: the heading
        then has no restoring term at all (roots 0, 0, −C_φ/I)."""
        if not any(self.in_range):
            return "neutral: no sensor sees the walls"
        return "stable" if self.stable else "NOT stable"

    def as_dict(self) -> dict[str, object]:
        return {
            "half_width": self.half_width,
            "speed": self.speed,
            "c_phi": self.c_phi,
            "psi_deg": list(self.psi_deg),
            "a": list(self.a),
            "b": list(self.b),
            "c": list(self.c),
            "p": list(self.p),
            "in_range": list(self.in_range),
            "coefficients": list(self.coefficients),
            "roots": [[r.real, r.imag] for r in self.roots],
            "stable": self.stable,
            "verdict": self.verdict,
            "eq14": self.eq14,
            "eq15": list(self.eq15),
            "min_c_phi": self.min_c_phi,
        }


def analyse(cfg: Config, half_width: float, speed: float) -> StabilityReport:
    """Eq. (13)-(15) for the configured ψ_i, α, n, I, C_φ, R at half width D and speed v0."""
    if not (math.isfinite(half_width) and half_width > 0.0):
        raise ConfigError("stability", "half_width", f"must be a positive length, got {half_width}")
    if not (math.isfinite(speed) and speed > 0.0):
        raise ConfigError("stability", "speed", f"must be a positive speed, got {speed}")
    ref = cfg.reference
    inertia, radius, c_phi, alpha, n = (
        cfg.robot.inertia,
        cfg.robot.body_radius,
        ref.c_phi,
        ref.alpha,
        ref.n,
    )
    psi = np.radians(np.array(ref.sensor_angles_deg, dtype=np.float64))
    a = half_width / np.cos(psi) - radius
    if (a <= 0.0).any():
        bad = [d for d, ai in zip(ref.sensor_angles_deg, a, strict=True) if ai <= 0.0]
        raise ConfigError(
            "stability",
            "half_width",
            f"D = {half_width} m puts the wall inside the body for ψ = {bad} deg (a_i <= 0)",
        )
    b = half_width * np.sin(psi) / np.cos(psi) ** 2
    c = 1.0 / np.cos(psi)
    p = (1.0 / n) * a ** (-(n + 1.0) / n)
    # Only the sensors that see the walls at this operating point act in the linearisation:
    # one beyond its range reads nothing, so its term is zero, not Eq. (8)'s slope.
    seen = a <= cfg.sensors.range_max
    sum_b = float(np.sum(np.where(seen, alpha * p * b, 0.0)))
    sum_c = float(np.sum(np.where(seen, alpha * p * c, 0.0)))
    coefficients = (1.0, c_phi / inertia, 2.0 * sum_b / inertia, 2.0 * speed * sum_c / inertia)
    roots = tuple(complex(r) for r in np.roots(coefficients))
    eq14 = c_phi / inertia * sum_b - speed * sum_c > 0.0
    eq15 = tuple(
        bool(v) for v in c_phi * half_width * np.sin(psi) - inertia * speed * np.cos(psi) > 0.0
    )
    min_c_phi = float(np.max(inertia * speed * np.cos(psi) / (half_width * np.sin(psi))))
    return StabilityReport(
        half_width=half_width,
        speed=speed,
        c_phi=c_phi,
        psi_deg=tuple(ref.sensor_angles_deg),
        a=tuple(float(x) for x in a),
        b=tuple(float(x) for x in b),
        c=tuple(float(x) for x in c),
        p=tuple(float(x) for x in p),
        in_range=tuple(bool(x) for x in seen),
        coefficients=coefficients,
        roots=roots,
        eq14=bool(eq14),
        eq15=eq15,
        min_c_phi=min_c_phi,
    )
