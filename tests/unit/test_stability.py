"""Eq. (13)-(15): coefficients by hand, the defaults' Eq. (15), the least C_φ. The paper's
linearisation counts every sensor; here only those that see the walls at the operating point
count, so the tests of Eq. (13)'s algebra use sensors that reach (LONG_RANGE)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.config import Config, ReferenceParams, SensorParams
from schemas.errors import ConfigError
from services.controller.stability import analyse

LONG_RANGE = SensorParams(range_max=10.0)


def test_coefficients_match_eq13_by_hand() -> None:
    ref = ReferenceParams(m=1, sensor_angles_deg=(45.0,), alpha=2.0, n=2)
    cfg = Config(reference=ref, sensors=LONG_RANGE)
    D, v0 = 0.3, 0.5
    r = analyse(cfg, D, v0)
    inertia, C, R = 0.056, 3.0, 0.11
    psi = math.radians(45.0)
    a = D / math.cos(psi) - R
    b = D * math.sin(psi) / math.cos(psi) ** 2
    c = 1 / math.cos(psi)
    p = 0.5 * a**-1.5  # (1/n) a^(−(n+1)/n), n = 2
    expected = [1.0, C / inertia, 2 / inertia * 2.0 * p * b, 2 * v0 / inertia * 2.0 * p * c]
    np.testing.assert_allclose(r.coefficients, expected, rtol=1e-12)
    assert r.p[0] == pytest.approx(p)
    # p is the slope of d^(−1/n) at a (Eq. 8).
    h = 1e-6
    assert -(((a + h) ** -0.5 - (a - h) ** -0.5) / (2 * h)) == pytest.approx(p, rel=1e-6)
    np.testing.assert_allclose(np.poly(np.array(r.roots)).real, expected, rtol=1e-9)
    assert r.eq14 == (C / inertia * 2.0 * p * b - v0 * 2.0 * p * c > 0)


def test_defaults_on_the_shipped_corridor() -> None:
    cfg = Config()
    v0 = 2 * cfg.reference.stick_force / cfg.reference.c_v
    r = analyse(cfg, 0.35, v0)
    assert r.eq15 == (True, True)
    assert r.in_range == (False, False)  # the centreline is blind, as DESIGN §4 asks
    # No sensor sees the walls: no restoring term at all, never "stable".
    assert r.coefficients == (1.0, cfg.reference.c_phi / cfg.robot.inertia, 0.0, 0.0)
    np.testing.assert_allclose(
        np.sort_complex(np.array(r.roots)),
        np.sort_complex(np.array([-cfg.reference.c_phi / cfg.robot.inertia, 0.0, 0.0])),
        atol=1e-12,
    )
    assert not r.eq14
    assert not r.stable
    assert r.verdict.startswith("neutral")
    psi = np.radians(cfg.reference.sensor_angles_deg)
    inertia = cfg.robot.inertia
    expected = float(np.max(inertia * v0 * np.cos(psi) / (0.35 * np.sin(psi))))
    assert r.min_c_phi == pytest.approx(expected)


def test_only_the_sensors_that_see_the_walls_count() -> None:
    """D = 0.2 m: the 40° pair sees the walls (a = 0.151 m), the 70° pair does not (0.475 m):
    Eq. (13) is that of the 40° pair alone."""
    r = analyse(Config(), 0.2, 1.0)
    assert r.in_range == (True, False)
    one = Config(reference=ReferenceParams(m=1, sensor_angles_deg=(40.0,)), sensors=LONG_RANGE)
    alone = analyse(one, 0.2, 1.0)
    np.testing.assert_allclose(r.coefficients, alone.coefficients, rtol=1e-12)
    assert r.verdict == alone.verdict == "stable"


def test_eq15_fails_below_min_c_phi_and_is_sufficient_for_eq14() -> None:
    base = analyse(Config(sensors=LONG_RANGE), 0.2, 3.0)
    just_below = Config(reference=ReferenceParams(c_phi=base.min_c_phi * 0.99), sensors=LONG_RANGE)
    assert not all(analyse(just_below, 0.2, 3.0).eq15)
    above = Config(reference=ReferenceParams(c_phi=base.min_c_phi * 1.01), sensors=LONG_RANGE)
    r = analyse(above, 0.2, 3.0)
    assert all(r.eq15)
    assert r.eq14
    assert r.stable


@pytest.mark.parametrize(
    ("d", "v", "field"),
    [(0.0, 1.0, "half_width"), (0.05, 1.0, "half_width"), (0.35, -1.0, "speed"),
     (0.35, math.nan, "speed")],
)  # fmt: skip
def test_bad_arguments_name_the_field(d: float, v: float, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        analyse(Config(), d, v)


@pytest.mark.parametrize(
    ("angles", "c_phi", "alpha", "n", "d", "v0"),
    [((40.0, 70.0), 3.0, 4.0, 4, 0.35, 1.6), ((30.0, 50.0), 3.0, 4.0, 4, 0.18, 1.0),
     ((30.0, 50.0), 0.2, 4.0, 4, 0.18, 1.0), ((25.0,), 1.0, 2.5, 2, 0.25, 0.4)],
)  # fmt: skip
def test_eq12_eigenvalues_are_the_eq13_roots(
    angles: tuple[float, ...], c_phi: float, alpha: float, n: int, d: float, v0: float
) -> None:
    ref = ReferenceParams(m=len(angles), sensor_angles_deg=angles, c_phi=c_phi, alpha=alpha, n=n)
    r = analyse(Config(reference=ref, sensors=LONG_RANGE), d, v0)
    inertia, radius = 0.056, 0.11
    psi = np.radians(angles)
    a = d / np.cos(psi) - radius  # Eq. (7)
    b = d * np.sin(psi) / np.cos(psi) ** 2
    c = 1 / np.cos(psi)
    p = a ** (-(n + 1) / n) / n  # Eq. (8): −d/dd of d^(−1/n) at a
    big_a = np.array(
        [
            [0.0, 1.0, 0.0],
            [
                -2 / inertia * np.sum(alpha * p * b),
                -c_phi / inertia,
                2 / inertia * np.sum(alpha * p * c),
            ],
            [-v0, 0.0, 0.0],
        ]
    )  # Eq. (12), z = [φ_s, φ̇_s, x_s]
    eig = np.sort_complex(np.linalg.eigvals(big_a))
    np.testing.assert_allclose(eig, np.sort_complex(np.array(r.roots)), rtol=1e-9, atol=1e-9)
    # Eq. (14) is Routh-Hurwitz for the cubic: it holds exactly when every root is stable.
    assert r.eq14 == bool((eig.real < 0).all()) == r.stable
