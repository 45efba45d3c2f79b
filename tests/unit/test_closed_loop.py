"""The reference model driven in a corridor with ideal IR ranges (reference-only kinematics).

Eq. (9)-(15): with both walls in sight the linearised model is Eq. (12); an offset from the
centreline decays when Eq. (14) holds and grows when it fails. a4: whatever the sticks do in a
corridor with a dead end, the reference never touches a wall and never exceeds v̇max.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from schemas.config import Config, ReferenceParams
from services.controller.reference import (
    Modes,
    RefParams,
    RefState,
    condition_modes,
    reference_step,
)
from services.controller.stability import StabilityReport, analyse

FloatArray = npt.NDArray[np.float64]
DT = Config().timing.control_period

# Both walls in sight on the centreline: a_i = D / cos ψ_i − R = 0.098 and 0.170 m (< 0.30).
# β = 0: Eq. (11) does not couple to φ_s, x_s, and without it the speed stays v0 exactly.
HALF = 0.18
V0 = 1.0
SEEN = ReferenceParams(sensor_angles_deg=(30.0, 50.0), beta=0.0)


def seen_config(c_phi: float) -> Config:
    return Config(reference=SEEN.model_copy(update={"c_phi": c_phi}))


def ranges(
    p: RefParams, x: FloatArray, y: FloatArray, phi: FloatArray, half: float, end: float
) -> FloatArray:
    """Ideal readings (B, 4m) of walls y = ±half and x = end; NaN beyond range_max."""
    a = phi[:, None] + p.layout.angles[None, :]
    cx, cy = np.cos(a), np.sin(a)
    sx = x[:, None] + p.body_radius * cx
    sy = y[:, None] + p.body_radius * cy
    with np.errstate(divide="ignore", invalid="ignore"):
        side = np.where(cy > 0, (half - sy) / cy, np.where(cy < 0, (-half - sy) / cy, np.inf))
        ahead = np.where(cx > 0, (end - sx) / cx, np.inf)
    d = np.minimum(side, ahead)
    return np.where(d <= p.range_max, d, np.nan)


def cruise(cfg: Config) -> tuple[RefParams, float]:
    """Params and the stick that holds v0 on the centreline: u_l = u_r = C_v v0 / 2."""
    p = RefParams.from_config(cfg)
    return p, p.c_v * V0 / 2 / p.stick_force


def steer_at(p: RefParams, stick: float, x_s: float, phi_s: float) -> float:
    """Eq. (3)'s steering torque (N m) at the paper's offset x_s (= −y here) and angle φ_s."""
    one = np.ones(1)
    r = ranges(p, np.zeros(1), np.array([-x_s]), np.array([phi_s]), HALF, math.inf)
    state = RefState(v=np.array([V0]), omega=np.zeros(1))
    _, out = reference_step(p, condition_modes(["a2"]), state, one * stick, one * stick, r, DT)
    return float(out.steer[0])


def eq12(r: StabilityReport, cfg: Config) -> FloatArray:
    alpha, inertia = cfg.reference.alpha, cfg.robot.inertia
    pb = alpha * float(np.dot(r.p, r.b))
    pc = alpha * float(np.dot(r.p, r.c))
    return np.array(
        [[0.0, 1.0, 0.0], [-2 * pb / inertia, -r.c_phi / inertia, 2 * pc / inertia], [-V0, 0, 0]]
    )


def test_the_reference_model_linearises_to_eq12() -> None:
    cfg = seen_config(3.0)
    p, stick = cruise(cfg)
    r = analyse(cfg, HALF, V0)
    assert all(a < cfg.sensors.range_max for a in r.a)
    h = 1e-6
    d_phi = (steer_at(p, stick, 0.0, h) - steer_at(p, stick, 0.0, -h)) / (2 * h)
    d_x = (steer_at(p, stick, h, 0.0) - steer_at(p, stick, -h, 0.0)) / (2 * h)
    assert steer_at(p, stick, 0.0, 0.0) == 0.0
    big_a = eq12(r, cfg)
    inertia = cfg.robot.inertia
    np.testing.assert_allclose([d_phi / inertia, d_x / inertia], big_a[1, [0, 2]], rtol=1e-5)


def drive(
    cfg: Config, y0: FloatArray, steps: int, stop_beyond: float = math.inf
) -> tuple[FloatArray, FloatArray]:
    """Robots at v0 from offsets y0 (heading 0), ideal ranges every period: y (steps, B), φ."""
    p, stick = cruise(cfg)
    b = y0.shape[0]
    modes = condition_modes(["a2"] * b)
    s = RefState(v=np.full(b, V0), omega=np.zeros(b))
    sticks = np.full(b, stick)
    x, y, phi = np.zeros(b), y0.astype(np.float64).copy(), np.zeros(b)
    ys, phis = [], []
    for _ in range(steps):
        r = ranges(p, x, y, phi, HALF, math.inf)
        v0, w0 = s.v, s.omega
        s, _ = reference_step(p, modes, s, sticks, sticks, r, DT)
        vm, wm = 0.5 * (v0 + s.v), 0.5 * (w0 + s.omega)
        heading = phi + 0.5 * wm * DT
        x, y, phi = x + vm * np.cos(heading) * DT, y + vm * np.sin(heading) * DT, phi + wm * DT
        assert (np.abs(s.v - V0) < 1e-9).all()  # Eq. (11) with β = 0: v stays v0
        assert (HALF - np.abs(y) - p.body_radius > 0.0).all()  # never touches a wall
        ys.append(y)
        phis.append(phi)
        if np.abs(y).max() > stop_beyond:
            break
    return np.array(ys), np.array(phis)


def linear_offsets(big_a: FloatArray, y0: float, steps: int) -> FloatArray:
    """y(t) = −x_s(t) of Eq. (12) from x_s = −y0 at rest, at t = DT, 2 DT, ..."""
    step = expm(big_a * DT)
    z = np.array([0.0, 0.0, -y0])
    out = []
    for _ in range(steps):
        z = step @ z
        out.append(-z[2])
    return np.array(out)


def test_offset_decays_when_eq14_holds() -> None:
    cfg = seen_config(3.0)
    r = analyse(cfg, HALF, V0)
    assert r.eq14
    assert r.stable
    y0 = np.array([0.002, 0.03])
    ys, phis = drive(cfg, y0, 4000)
    # Small offsets follow Eq. (12) itself.
    lin = linear_offsets(eq12(r, cfg), y0[0], 2000)
    assert np.abs(ys[:2000, 0] - lin).max() < 0.05 * y0[0]
    # Large or small, the offset dies out: the slowest pole, Re s = −1.6 /s, over 3 s.
    late = np.abs(ys[3000:]).max(axis=0)
    print(f"Eq. (14) holds: |y| after 3 s {late.round(5).tolist()} m from {y0.tolist()} m")
    assert (late < 0.05 * y0).all()
    assert np.abs(phis[3000:]).max() < 0.01


def test_offset_grows_when_eq14_fails() -> None:
    base = analyse(seen_config(3.0), HALF, V0)
    # Eq. (14) is linear in C_φ: it fails below I v0 Σpc / Σpb.
    threshold = 0.056 * V0 * float(np.dot(base.p, base.c)) / float(np.dot(base.p, base.b))
    cfg = seen_config(0.5 * threshold)
    r = analyse(cfg, HALF, V0)
    assert not r.eq14
    assert not r.stable
    growth = max(z.real for z in r.roots)
    y0 = np.array([0.001, 0.005])
    ys, _ = drive(cfg, y0, 4000, stop_beyond=0.04)
    lin = linear_offsets(eq12(r, cfg), y0[0], 1000)
    assert np.abs(ys[:1000, 0] - lin).max() < 0.05 * np.abs(lin).max()
    # Envelope over the first second against e^(Re s · t) of the unstable pair.
    first, second = np.abs(ys[:500, 0]).max(), np.abs(ys[500:1000, 0]).max()
    assert second / first > 0.5 * math.exp(growth * 0.5)
    grown = np.abs(ys[:, 1]).max()
    print(f"Eq. (14) fails (C_φ {cfg.reference.c_phi:.3f}): |y| {y0[1]} -> {grown:.3f} m")
    assert grown > 0.04  # grown eightfold (then stopped short of the wall)


# --- a4 in a dead-end corridor, any sticks -------------------------------------------------------

A4 = Config()
A4P = RefParams.from_config(A4)
CORRIDOR = 0.35  # the shipped corridor's half width
DEAD_END = 2.0  # m ahead of the start
ROBOTS = 24  # stick sequences per example, run as one batch
TICKS = 3000

stick_value = st.one_of(st.sampled_from([-1.0, -0.5, 0.0, 0.5, 1.0]), st.floats(-1.0, 1.0))
segment = st.tuples(stick_value, stick_value, st.integers(50, 1200))  # left, right, ticks held
sequence = st.lists(segment, min_size=1, max_size=6)
start = st.tuples(st.floats(-0.1, 0.1), st.floats(-0.6, 0.6))  # lateral offset m, heading rad


def held(seqs: list[list[tuple[float, float, int]]]) -> FloatArray:
    """(TICKS, B, 2) sticks; each sequence's last segment is held to the end."""
    out = np.zeros((TICKS, len(seqs), 2))
    for i, seq in enumerate(seqs):
        k = 0
        for left, right, n in seq:
            out[k : k + n, i] = (left, right)
            k += n
            if k >= TICKS:
                break
        out[k:, i] = seq[-1][:2]
    return out


@settings(max_examples=4, deadline=None)
@given(
    seqs=st.lists(sequence, min_size=ROBOTS, max_size=ROBOTS),
    starts=st.lists(start, min_size=ROBOTS, max_size=ROBOTS),
)
def test_a4_never_touches_a_wall_nor_exceeds_the_tumble_limit(
    seqs: list[list[tuple[float, float, int]]], starts: list[tuple[float, float]]
) -> None:
    p = A4P
    sticks = held(seqs)
    modes: Modes = condition_modes(["a4"] * ROBOTS)
    s = RefState.zeros(ROBOTS)
    x = np.zeros(ROBOTS)
    y = np.array([a for a, _ in starts])
    phi = np.array([b for _, b in starts])
    r = ranges(p, x, y, phi, CORRIDOR, DEAD_END)
    next_ir = 0.0
    least = np.inf
    for k in range(TICKS):
        if k * DT >= next_ir - 1e-12:  # new readings every sensors.period, as the robot's
            r = ranges(p, x, y, phi, CORRIDOR, DEAD_END)
            next_ir += A4.sensors.period
        v0, w0 = s.v, s.omega
        s, out = reference_step(p, modes, s, sticks[k, :, 0], sticks[k, :, 1], r, DT)
        assert (np.abs(out.v_dot) <= p.accel_limit * (1 + 1e-9)).all()
        vm, wm = 0.5 * (v0 + s.v), 0.5 * (w0 + s.omega)
        heading = phi + 0.5 * wm * DT
        x, y, phi = x + vm * np.cos(heading) * DT, y + vm * np.sin(heading) * DT, phi + wm * DT
        clear = np.minimum(CORRIDOR - np.abs(y), DEAD_END - x) - p.body_radius
        least = min(least, float(clear.min()))
        assert least > 0.0, f"robot {int(np.argmin(clear))} touched a wall at tick {k}"
    print(f"a4, {ROBOTS} stick sequences: least clearance {least:.3f} m")
