"""The synthetic operator: a human-like tank-stick driver, batched over robots.

Each step it looks at the robot as it was `delay` ago (predicting part of that delay
forward), finds itself on the course centreline, picks a speed from its preferred speed and
the bends ahead, aims at a look-ahead point (pure pursuit), turns the wanted (v, ω) into
sticks through its rough steady-state model of the robot (v = (u_l+u_r)/C_v,
ω = (u_r−u_l)L/C_φ, u = stick · stick_force), and moves its hands through a first-order
lag. After touching a wall it backs off, then drives on slower for a while (shaken); when
the robot has not moved for a while though it wants to go (in a2-a4 the avoidance can hold
it), it pushes both sticks straight ahead until the robot gets going. Remnant noise and
mistakes (jabs, late turns, hard stops, over-corrections) are drawn at construction from
each robot's own generator, keyed by (seed, profile number), so a robot's sticks depend
only on its own seed, profile and truth (and the condition it is told).

What it keeps itself depends on what the robot does for it (reliance.py): the walls it
still watches cap its speed by the room it has, the cup it still carries limits how fast
it speeds up, and the share of the task it carries scales its remnant and how often it errs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import fields

import numpy as np
import numpy.typing as npt

from schemas.config import Config
from schemas.course import Course
from schemas.messages import Condition
from services.operator.profiles import OperatorError, OperatorProfile
from services.operator.reliance import Reliance
from services.operator.track import FloatArray, Track, clearance, ray_distance

BoolArray = npt.NDArray[np.bool_]

GRID_STEP = 0.05  # m: spacing of the bend-speed grid along the centreline
BEND_MIN_ANGLE = math.radians(15.0)  # a vertex turning less is no bend (no late turn)
TURN_SPEED = 0.2  # m/s: the speed pure pursuit assumes when turning slowly or on the spot
PROGRESS_WINDOW = 1.0  # m: progress may move this far per step (either way)
REFRACTORY = 1.0  # s: no second hard stop / over-correction / back-up this soon after one
STUCK_CLEARANCE = 0.015  # m: a body this close to a wall is stuck against it
SLOW = 0.15  # m/s: below this a hard stop for "too close" makes no sense
STALL_MOVE = 0.05  # m: a robot that has moved less than this since ...
STALL_ANGLE = math.radians(20.0)  # ... and turned less than this looks stuck to the driver
STALL_WANT = 0.05  # m/s: ... if it wants to go at least this fast
# After backing off from a push that did not help, it tries again closer to the path: its
# look-ahead this share of its usual for RETRY_TIME s (cutting a bend of a 0.5 m corridor
# by the usual 0.35 m brought the robot's side onto the inner corner, and a4 held it there).
RETRY_LOOK = 0.3
RETRY_TIME = 8.0  # s
EVENT_DRAWS = 256  # pre-drawn uniforms per robot for hard stops and over-corrections


def ar1(w: FloatArray, pole: FloatArray, gain: FloatArray, state: FloatArray) -> FloatArray:
    """First-order low-pass of white noise along the last axis, row by row:
    y[n] = gain·w[n] + z, z ← pole·y[n], from z = state. The same arithmetic, in the same
    order, as scipy.signal.lfilter([gain], [1, -pole], w, zi=[state]) (bit for bit), without
    its second of import in a stick reader's start-up; the loop runs over time, every
    row at once."""
    wt = np.moveaxis(w, -1, 0)  # (N, ...) view: one time step is a contiguous slice
    out = np.empty(wt.shape)
    z = np.array(state, dtype=np.float64)
    for n in range(wt.shape[0]):
        y = gain * wt[n] + z
        out[n] = y
        z = pole * y
    return np.moveaxis(out, 0, -1)


def _rng(seed: int, number: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(number)]))


def _wrap(a: FloatArray) -> FloatArray:
    out: FloatArray = (a + np.pi) % (2.0 * np.pi) - np.pi
    return out


class _History:
    """What the operator saw: (t, observation (5, B)) samples, oldest first, in a ring."""

    def __init__(self, batch: int, capacity: int) -> None:
        self.t = np.full(capacity, -np.inf)
        self.obs = np.zeros((capacity, 5, batch))
        self.n = 0
        self.head = -1

    def push(self, t: float, obs: FloatArray, keep: float) -> None:
        cap = len(self.t)
        if self.n == cap and self.t[(self.head + 1) % cap] >= t - keep:
            self._grow()  # called faster than planned: keep enough to look `keep` back
            cap = len(self.t)
        self.head = (self.head + 1) % cap
        self.t[self.head] = t
        self.obs[self.head] = obs
        self.n = min(self.n + 1, cap)

    def _grow(self) -> None:
        order = self._order()
        self.t = np.concatenate([self.t[order], np.full(len(self.t), -np.inf)])
        self.obs = np.concatenate([self.obs[order], np.zeros_like(self.obs)])
        self.head = self.n - 1

    def _order(self) -> npt.NDArray[np.intp]:
        cap = len(self.t)
        return (self.head - self.n + 1 + np.arange(self.n)) % cap

    def seen(self, t_seen: FloatArray) -> FloatArray:
        """Per robot, the latest observation made at or before `t_seen` (B,), else the oldest."""
        order = self._order()
        times = self.t[order]
        i = np.searchsorted(times, t_seen + 1e-9, side="right") - 1
        i = np.minimum(np.maximum(i, 0), self.n - 1)
        cols = np.arange(self.obs.shape[2])
        out: FloatArray = self.obs[order[i], :, cols].T  # (5, B)
        return out


class OperatorBatch:
    """B synthetic operators, one per robot; `step` every stick period with the latest truth.

    Until `delay` has passed it acts on the first thing it saw (the robot at its start).
    `progress`, `v_des` and `omega_des` hold what it perceived and wanted at the last step.
    """

    def __init__(
        self,
        profiles: Sequence[OperatorProfile],
        course: Course,
        cfg: Config,
        seeds: Sequence[int],
        conditions: Sequence[Condition] | None = None,
    ) -> None:
        if len(profiles) == 0:
            raise OperatorError("operator batch: no profiles")
        if len(seeds) != len(profiles):
            raise OperatorError(f"operator batch: {len(profiles)} profiles but {len(seeds)} seeds")
        # The condition each operator is told: unknown, it relies on nothing (a1).
        told: list[Condition] = (
            list(conditions) if conditions is not None else ["a1"] * len(profiles)
        )
        if len(told) != len(profiles):
            raise OperatorError(
                f"operator batch: {len(profiles)} profiles but {len(told)} conditions"
            )
        self.profiles = tuple(profiles)
        self.seeds = tuple(int(s) for s in seeds)
        B = len(profiles)
        self.B = B
        self.dt = cfg.timing.stick_period
        self.track = Track.from_points(course.centreline)
        self.segs = course.segments
        self.radius = cfg.robot.body_radius
        # It watches the whole robot: the body and, where they can touch, the wheels.
        self.wheel_circle = cfg.robot.wheel_circle if cfg.robot.footprint == "body+wheels" else 0.0
        self.c_v = cfg.reference.c_v
        self.c_phi = cfg.reference.c_phi
        self.half_track = cfg.robot.half_track
        self.force = cfg.reference.stick_force
        self.p = {
            f.name: np.array([getattr(p, f.name) for p in profiles], dtype=np.float64)
            for f in fields(OperatorProfile)
            if f.name != "label"
        }
        p = self.p
        # The operator's beliefs about the robot.
        self.b_cv = p["belief_cv"] * self.c_v
        self.b_cphi = p["belief_cphi"] * self.c_phi
        self.b_force = p["belief_force"] * self.force

        self.grid, kappa = self._kappa_grid()
        # Bend speed: both sticks within max_deflection while turning at curvature κ.
        cap_force = (p["max_deflection"] * self.b_force)[:, None]
        self.v_bend = (
            p["bend_margin"][:, None]
            * 2.0
            * cap_force
            / (self.b_cv[:, None] + self.b_cphi[:, None] * kappa / self.half_track)
        )
        step = float(self.grid[1] - self.grid[0])
        self.preview_n = int(np.ceil(p["preview"].max() / step)) + 2
        self.bend_s, _ = self.track.bends(BEND_MIN_ANGLE)

        self.n_steps = math.ceil(course.time_limit / self.dt) + 1
        self._draw()
        self.reliance = Reliance(told, p)
        self.v_want = np.zeros(B)  # m/s: the speed it lets itself want, ramped up with care

        self._start(B)

    def _start(self, B: int) -> None:
        """The driver's state before its first step."""
        p = self.p
        self.history = _History(B, math.ceil(p["delay"].max() / self.dt) + 4)
        self.t_prev = math.nan
        self.progress = np.full(B, np.nan)  # m along the centreline (as perceived)
        self.lag_l = np.zeros(B)
        self.lag_r = np.zeros(B)
        self.onset = np.full((B, len(self.bend_s)), np.nan)  # s: when a bend came up
        self.late_now = np.zeros((B, len(self.bend_s)), dtype=np.bool_)  # noticed late
        self.hard_until = np.full(B, -np.inf)
        self.hard_dir = np.ones(B)
        self.hard_prev = np.zeros(B, dtype=bool)
        self.hard_n = np.zeros(B, dtype=np.intp)
        self.over_until = np.full(B, -np.inf)
        self.over_prev = np.zeros(B, dtype=bool)
        self.over_n = np.zeros(B, dtype=np.intp)
        self.backup_until = np.full(B, -np.inf)
        self.shaken_until = np.full(B, -np.inf)
        self.stall_since = np.zeros(B)
        self.anchor = np.full((3, B), np.nan)  # x, y, phi where it last saw the robot move
        self.push_until = np.full(B, -np.inf)
        self.retry_until = np.full(B, -np.inf)  # trying again closer to the path until then
        self.pushed = np.zeros(B, dtype=np.bool_)  # its last stall was answered by a push
        # What it wanted at the last step (for logs and tuning).
        self.v_des = np.zeros(B)
        self.omega_des = np.zeros(B)

    def _kappa_grid(self) -> tuple[FloatArray, FloatArray]:
        grid = self.track.grid(GRID_STEP)
        rows = [self.track.curvature(grid, float(w)) for w in self.p["bend_window"]]
        return grid, np.array(rows)

    def _draw(self) -> None:
        """Every robot's noise and mistake schedule, from its own generator in a fixed order.

        A late turn and a jab each come with a uniform draw that the workload gates when it
        comes up (below prob × workload, resp. workload, it happens); at workload 1 (a1)
        the schedule is the profile's whole one.
        """
        B, N, dt = self.B, self.n_steps, self.dt
        J = len(self.bend_s)
        self.noise = np.zeros((2, B, N))
        self.jab = np.full((2, B, N), np.nan)  # stick override while a jab lasts
        self.jab_u = np.zeros((B, N))  # the gate of the jab under way (0: none gated out)
        self.late = np.zeros((B, J))  # s: extra delay of each bend's onset, if late
        self.late_u = np.ones((B, J))
        self.hard_u = np.zeros((B, EVENT_DRAWS))
        self.over_u = np.zeros((B, EVENT_DRAWS))
        pole, gain, state = np.zeros((2, B)), np.zeros((2, B)), np.zeros((2, B))
        for b, prof in enumerate(self.profiles):
            rng = _rng(self.seeds[b], prof.number)
            a = math.exp(-dt / prof.remnant_tau)
            for side in range(2):
                w = rng.standard_normal(N)
                self.noise[side, b] = w  # filtered below, all robots at once
                pole[side, b] = a
                gain[side, b] = prof.remnant * math.sqrt(1.0 - a * a)
                state[side, b] = a * (prof.remnant * w[0])  # starts in its stationary law
            # Jabs: Poisson arrivals over the time limit; a fixed number of draws each.
            n_jabs = math.ceil(prof.jab_rate * N * dt * 3.0) + 4
            gaps = rng.exponential(1.0, n_jabs)
            kind = rng.random(n_jabs)
            length = rng.uniform(0.5, 1.5, n_jabs) * prof.jab_duration
            which = rng.integers(0, 3, n_jabs)  # 0 both, 1 left, 2 right
            spans: list[tuple[int, int]] = []
            if prof.jab_rate > 0.0:
                starts = np.cumsum(gaps) / prof.jab_rate
                for t0, k, ln, wh in zip(starts, kind, length, which, strict=True):
                    i0 = round(t0 / dt)
                    if i0 >= N:
                        break
                    i1 = min(N, i0 + max(1, round(ln / dt)))
                    spans.append((i0, i1))
                    level = -prof.jab_size if k < prof.jab_reverse else prof.jab_size
                    for side in (0, 1):
                        if wh == 0 or wh == side + 1:
                            self.jab[side, b, i0:i1] = level
            self.late_u[b] = rng.random(J)
            how = rng.uniform(0.5, 1.0, J) * prof.late_turn_delay
            self.late[b] = how
            self.hard_u[b] = rng.random(EVENT_DRAWS)
            self.over_u[b] = rng.random(EVENT_DRAWS)
            # Drawn last, so that everything above is the schedule it was without them.
            for (i0, i1), u in zip(spans, rng.random(len(spans)), strict=True):
                self.jab_u[b, i0:i1] = u
        self.noise = ar1(self.noise, pole, gain, state)

    # PLR0915: one straight-line vectorized tick, stage after stage; left for its owner to split.
    def step(  # noqa: PLR0915
        self,
        t: float,
        x: FloatArray,
        y: FloatArray,
        phi: FloatArray,
        v: FloatArray,
        omega: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """Sticks (left, right), each (B,) in [-1, 1], at run time `t` (s) given the truth
        now: position x, y (m), heading phi (rad), speed v (m/s), turn rate omega (rad/s)."""
        p = self.p
        obs = np.stack(
            [np.asarray(a, dtype=np.float64).reshape(self.B) for a in (x, y, phi, v, omega)]
        )
        if self.history.n:
            last = self.history.obs[self.history.head]
            obs = np.where(np.isfinite(obs), obs, last)  # a broken reading: keep the last
        else:
            obs = np.where(np.isfinite(obs), obs, 0.0)
        self.history.push(t, obs, float(p["delay"].max()) + self.dt)
        dt = self.dt if math.isnan(self.t_prev) else max(0.0, t - self.t_prev)
        self.t_prev = t

        xs, ys, ph, vs, ws = self.history.seen(t - p["delay"])
        # Predict part of the delay forward with what it saw (unicycle).
        tau = p["anticipation"] * p["delay"]
        mid = ph + 0.5 * ws * tau
        xs = xs + vs * tau * np.cos(mid)
        ys = ys + vs * tau * np.sin(mid)
        ph = ph + ws * tau
        xy = np.stack([xs, ys], axis=1)

        # Where on the course it thinks it is.
        first = np.isnan(self.progress)
        lo = np.where(first, -np.inf, self.progress - PROGRESS_WINDOW)
        hi = np.where(first, np.inf, self.progress + PROGRESS_WINDOW)
        s, _ = self.track.project(xy, lo, hi)
        self.progress = s
        look = p["look_ahead"] + p["look_ahead_time"] * np.abs(vs)
        look = np.where(t < self.retry_until, RETRY_LOOK * look, look)

        load = self.reliance.workload()
        # Late turns: a late bend stays unseen for its extra delay after it comes up.
        s_cut = np.full(self.B, np.inf)
        for j, sv in enumerate(self.bend_s):
            came = np.isnan(self.onset[:, j]) & (s + look >= sv)
            self.onset[:, j] = np.where(came, t, self.onset[:, j])
            # Whether it is noticed late is settled when it comes up, by the workload then.
            missed = self.late_u[:, j] < p["late_turn_prob"] * load
            self.late_now[:, j] = np.where(came, missed, self.late_now[:, j])
            late = self.late_now[:, j]
            seen = ~late | (t >= self.onset[:, j] + self.late[:, j])  # nan onset: not seen
            hidden = ~seen & (sv > s - PROGRESS_WINDOW)
            s_cut = np.where(hidden & (sv < s_cut), sv, s_cut)

        # Speed: the slowest of preferred, bends ahead (with room to brake), end of the path.
        v_allow = self._bend_speed(s, s_cut)
        v_end = np.sqrt(2.0 * p["decel"] * np.maximum(self.track.length - s, 0.0))
        v_des = np.minimum(p["preferred_speed"], np.minimum(v_allow, v_end))
        # What it still keeps itself: the walls cap its speed by the room it has, the cup
        # how fast it lets that speed rise (reliance.py).
        room = self._room(xy, ph)
        v_des = np.minimum(v_des, self.reliance.wall_speed(room))
        rise = self.v_want + self.reliance.speed_up() * dt
        self.v_want = np.where(v_des > self.v_want, np.minimum(v_des, rise), v_des)
        v_des = self.v_want

        # Pure pursuit on the path as perceived (straight on past an unseen bend).
        s_t = s + look
        cut = np.isfinite(s_cut) & (s_t > s_cut)
        s_c = np.where(np.isfinite(s_cut), s_cut, 0.0)
        h_in = self.track.heading_at(s_c - 1e-6)  # the way in to the unseen bend
        straight = self.track.point_at(s_c) + (s_t - s_c)[:, None] * np.stack(
            [np.cos(h_in), np.sin(h_in)], axis=1
        )
        target = np.where(cut[:, None], straight, self.track.point_at(s_t))
        d = target - xy
        alpha = _wrap(np.arctan2(d[:, 1], d[:, 0]) - ph)
        dist = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-3)

        # Over-corrections: a large heading error is sometimes answered too hard.
        big = np.abs(alpha) > p["overcorrect_trigger"]
        rise = big & ~self.over_prev & (t >= self.over_until + REFRACTORY)
        self.over_prev = big
        u = self.over_u[np.arange(self.B), np.minimum(self.over_n, EVENT_DRAWS - 1)]
        over = rise & (u < p["overcorrect_prob"])
        self.over_until = np.where(over, t + p["overcorrect_duration"], self.over_until)
        self.over_n = self.over_n + rise
        steer = p["steer_gain"] * np.where(t < self.over_until, p["overcorrect_gain"], 1.0)

        v_cmd = v_des * np.maximum(np.cos(alpha), 0.0)  # turn towards the point first
        omega_des = steer * 2.0 * np.sin(alpha) / dist * np.maximum(v_cmd, TURN_SPEED)

        # Touching a wall: back off for a moment, then go on shaken (slower) for a while.
        stuck = room < STUCK_CLEARANCE
        self.reliance.update(dt, vs, stuck)
        start_backup = stuck & (t >= self.backup_until + REFRACTORY)
        self.backup_until = np.where(start_backup, t + p["backup_time"], self.backup_until)
        self.shaken_until = np.where(
            start_backup, t + p["backup_time"] + p["shaken_time"], self.shaken_until
        )
        backing = t < self.backup_until
        shaken = ~backing & (t < self.shaken_until)
        v_cmd = np.where(shaken, np.minimum(v_cmd, p["shaken_speed"] * v_des), v_cmd)
        v_cmd = np.where(backing, -p["backup_speed"], v_cmd)
        omega_des = np.where(backing, 0.0, omega_des)

        # Hard stops: too fast for what is ahead, or too close to a wall ahead.
        gap = ray_distance(xy, np.where(vs >= 0.0, ph, ph + np.pi), self.segs) - self.radius
        fast = vs > v_allow * (1.0 + p["hard_stop_margin"]) + 0.05
        close = (gap < p["close_distance"]) & (np.abs(vs) > SLOW) & ~backing
        alarm = fast | close
        rise = alarm & ~self.hard_prev & (t >= self.hard_until + REFRACTORY)
        self.hard_prev = alarm
        u = self.hard_u[np.arange(self.B), np.minimum(self.hard_n, EVENT_DRAWS - 1)]
        # Slamming the brakes is a mistake like the others: likelier the more it carries;
        # and a wall it has handed to the robot is no reason for it (reliance.py).
        fear = np.where(fast, load, self.reliance.carried("walls"))
        go = rise & (u < p["hard_stop_prob"] * fear)
        self.hard_n = self.hard_n + rise
        self.hard_until = np.where(go, t + p["hard_stop_duration"], self.hard_until)
        self.hard_dir = np.where(go, np.where(vs >= 0.0, 1.0, -1.0), self.hard_dir)

        # Internal model: wanted (v, ω) to sticks, turning first when the sticks run out.
        u_sum = self.b_cv * v_cmd + p["speed_gain"] * (v_cmd - vs)
        u_diff = self.b_cphi * omega_des / self.half_track
        cap = p["max_deflection"]
        c_diff = _clamp(u_diff / self.b_force, -2.0 * cap, 2.0 * cap)
        room = 2.0 * cap - np.abs(c_diff)
        c_sum = _clamp(u_sum / self.b_force, -room, room)
        cmd_l = 0.5 * (c_sum - c_diff)
        cmd_r = 0.5 * (c_sum + c_diff)

        # Stalled: it wants to go but the robot has not moved (or turned) for a while, so it
        # stops steering and pushes both sticks ahead, harder, and lets the robot find a way.
        moved = np.hypot(xs - self.anchor[0], ys - self.anchor[1]) > STALL_MOVE
        known = np.isfinite(self.anchor[2])
        turned = ~known | (np.abs(_wrap(np.where(known, ph - self.anchor[2], 0.0))) > STALL_ANGLE)
        wants = (v_des > STALL_WANT) & ~backing & (t >= self.hard_until)
        reset = moved | turned | ~wants
        self.anchor = np.where(reset, np.stack([xs, ys, ph]), self.anchor)
        self.stall_since = np.where(reset, t, self.stall_since)
        stalled = (t - self.stall_since >= p["stall_time"]) & (t >= self.push_until)
        # A push that did not get it going is followed by backing off and trying again.
        retreat = stalled & self.pushed
        start_push = stalled & ~self.pushed
        self.pushed = np.where(reset, False, np.where(stalled, ~self.pushed, self.pushed))
        self.backup_until = np.where(retreat, t + p["backup_time"], self.backup_until)
        self.stall_since = np.where(retreat, t + p["backup_time"], self.stall_since)
        self.retry_until = np.where(retreat, t + p["backup_time"] + RETRY_TIME, self.retry_until)
        self.push_until = np.where(start_push, t + p["push_time"], self.push_until)
        self.stall_since = np.where(start_push, t + p["push_time"], self.stall_since)
        # ... until the robot gets going: then it drives as usual again.
        self.push_until = np.where(np.abs(vs) >= v_des, -np.inf, self.push_until)
        pushing = t < self.push_until
        cmd_l = np.where(pushing, p["push_level"], cmd_l)
        cmd_r = np.where(pushing, p["push_level"], cmd_r)

        # Hands: first-order lag, then remnant; jabs and hard stops override.
        a = 1.0 - np.exp(-dt / p["lag"])
        self.lag_l = self.lag_l + a * (cmd_l - self.lag_l)
        self.lag_r = self.lag_r + a * (cmd_r - self.lag_r)
        k = min(max(round(t / self.dt), 0), self.n_steps - 1)
        # The remnant and the jabs shrink with the share of the task it carries.
        left = self.lag_l + load * self.noise[0, :, k]
        right = self.lag_r + load * self.noise[1, :, k]
        jabs = self.jab_u[:, k] < load
        left = np.where(np.isnan(self.jab[0, :, k]) | ~jabs, left, self.jab[0, :, k])
        right = np.where(np.isnan(self.jab[1, :, k]) | ~jabs, right, self.jab[1, :, k])
        stopping = t < self.hard_until
        slam = -p["hard_stop_level"] * self.hard_dir
        left = np.where(stopping, slam, left)
        right = np.where(stopping, slam, right)

        self.v_des = v_cmd
        self.omega_des = omega_des
        return _stick(left), _stick(right)

    def _room(self, xy: FloatArray, ph: FloatArray) -> FloatArray:
        """Distance (m) from the robot's outline, where it sees it, to the nearest wall."""
        room = clearance(xy, self.segs, self.radius)
        if self.wheel_circle > 0.0:
            off = self.half_track * np.stack([-np.sin(ph), np.cos(ph)], axis=1)
            for side in (off, -off):
                room = np.minimum(room, clearance(xy + side, self.segs, self.wheel_circle))
        return room

    def _bend_speed(self, s: FloatArray, s_cut: FloatArray) -> FloatArray:
        """The highest speed from which each robot can still slow, at its planning
        deceleration, to the bend speed of every grid point within its preview."""
        p = self.p
        k0 = np.maximum(np.searchsorted(self.grid, s, side="right") - 1, 0)  # grid point <= s
        idx = np.minimum(k0[:, None] + np.arange(self.preview_n)[None, :], len(self.grid) - 1)
        sk = self.grid[idx]
        ahead = np.maximum(sk - s[:, None], 0.0)
        half = 0.5 * p["bend_window"][:, None]
        visible = (ahead <= p["preview"][:, None]) & (sk < s_cut[:, None] - half)
        vb = np.take_along_axis(self.v_bend, idx, axis=1)
        reach = np.sqrt(vb * vb + 2.0 * p["decel"][:, None] * ahead)
        out: FloatArray = np.where(visible, reach, np.inf).min(axis=1)
        return out


def _stick(x: FloatArray) -> FloatArray:
    return _clamp(np.where(np.isnan(x), 0.0, x), -1.0, 1.0)


def _clamp(x: FloatArray, lo: FloatArray | float, hi: FloatArray | float) -> FloatArray:
    out: FloatArray = np.minimum(np.maximum(x, lo), hi)
    return out
