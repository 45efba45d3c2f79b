"""a4's short memory of what the IR sensors saw, for its turning guard and its room ahead.

The sensors look ahead and behind (±20°, ±50° from the line of travel), the tyres sit at
±90°: turning on the spot, a tyre sweeps into a wall that no sensor sees at that moment,
but that the front sensors swept over a moment before. So a4 keeps the points seen over
the last MEMORY_PATH of its own travel in the odometry frame (as a costmap's obstacle
layer does) and checks the tyres' sweep and its path against them. Forgetting goes by the
centre's travel, not time nor turning: a robot that stands still does not drift, and one
that turns to and fro in a bend must not forget the corner it is turning round.
Pure numpy; the batch owns the state.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from services.controller.reference import RefParams, path_gaps, scan_changed, sweep_bounds

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]

MEMORY_PATH = 2.5  # m the centre travelled (|v| integrated): what it saw longer ago is forgotten
MEMORY_STEP = 0.02  # m of motion (|v| + L|ω|) between two remembered scans (at rest: none)
MEMORY_SPIN = 2  # scans kept: this many times MEMORY_PATH / MEMORY_STEP
MEMORY_RADIUS = 0.45  # m: only points this near the centre when seen are kept
MEMORY_EVAL = 0.005  # m of motion after which what it remembers is looked at again
# m: beyond this from the centre a point can bound no turn (the tyres' ring reaches 0.22 m)
# and leaves more room ahead or behind (>= 0.32 m) than the sensors' edge (0.28 m), which
# caps the room the governor uses: it is left out of the evaluation.
MEMORY_NEAR = 0.5


class PointMemory:
    """The points B robots saw over their last MEMORY_PATH of motion, in the odometry frame."""

    def __init__(self, p: RefParams, rows: IntArray, b: int) -> None:
        self.p = p
        self.rows = rows  # the robots (of b) that run a4
        # Turning adds scans without travel: room for MEMORY_SPIN times the path's worth.
        self.slots = MEMORY_SPIN * math.ceil(MEMORY_PATH / MEMORY_STEP) + 2
        n, k = p.layout.count, len(rows)
        self.x = np.full((k, self.slots, n), np.nan)
        self.y = np.full((k, self.slots, n), np.nan)
        self.stamp = np.full((k, self.slots), -np.inf)  # the travel (m) when each was seen
        self.head = np.full(k, -1, dtype=np.intp)
        self.last = np.full(k, -np.inf)  # motion at the last scan remembered
        self._seen = np.full((k, n), np.nan)  # the scan each last looked at
        self._evaluated = np.full(b, -np.inf)  # motion at the last evaluation
        self.bounds = (np.full(b, -np.inf), np.full(b, np.inf))
        self.gaps = (np.full(b, np.inf), np.full(b, np.inf), np.full(b, np.inf))

    def update(
        self,
        motion: FloatArray,
        travel: FloatArray,
        ranges: FloatArray,
        x: FloatArray,
        y: FloatArray,
        phi: FloatArray,
        active: BoolArray | None = None,
    ) -> None:
        """Take a new scan (if `ranges` changed) seen from pose (x, y, phi) after `motion` m
        of motion (|v| + L|ω|) and `travel` m of the centre's travel (|v|), and from
        everything remembered set `bounds`, a4's bounds on ω (rad/s, (B,) each), and
        `gaps`, its room ahead, behind, and ahead of what lies across its path (m,
        `path_gaps`); between scans they stay until the robot has moved MEMORY_EVAL.
        `active` (B,): robots whose pose and scan are real this step (default all); the
        others are left as they are."""
        p = self.p
        r = np.asarray(ranges, dtype=np.float64)[self.rows]
        # Each robot on its own scan and its own motion: a robot's bounds must not depend on
        # what the others in its batch do (a distributed controller runs one robot alone).
        due = scan_changed(self._seen, r)
        due |= motion[self.rows] - self._evaluated[self.rows] >= MEMORY_EVAL
        if active is not None:
            due &= np.asarray(active, dtype=np.bool_)[self.rows]
        if not due.any():
            return
        j = np.flatnonzero(due)  # rows of the memory (of k) looked at now
        i = self.rows[j]  # the same robots, rows of the batch (of b)
        self._seen[j] = r[j]
        self._evaluated[i] = motion[i]
        r, x, y, phi, motion, travel = r[j], x[i], y[i], phi[i], motion[i], travel[i]
        cx, cy = p.sensor_xy
        seen = np.isfinite(r)
        reach = p.body_radius + np.where(seen, np.maximum(r, p.range_min), np.nan)
        keep = seen & (reach <= MEMORY_RADIUS)
        lx, ly = reach * cx, reach * cy  # robot frame, (k, 4m)
        c, s = np.cos(phi)[:, None], np.sin(phi)[:, None]
        # This scan in the odometry frame, once: remembered, and looked at now.
        wx = np.where(keep, x[:, None] + c * lx - s * ly, np.nan)
        wy = np.where(keep, y[:, None] + s * lx + c * ly, np.nan)
        new = motion - self.last[j] >= MEMORY_STEP
        if new.any():
            add = j[new]
            self.head[add] = (self.head[add] + 1) % self.slots
            h = self.head[add]
            self.x[add, h] = wx[new]
            self.y[add, h] = wy[new]
            self.stamp[add, h] = travel[new]
            self.last[add] = motion[new]
        # What it remembers and what it sees now (a scan not kept still counts this once):
        # what it saw within MEMORY_PATH of travel, and anything older it is still beside
        # (a robot backing and filling at a corner travels metres there, and must not
        # forget the corner it has not left).
        whole = j.size == len(self.rows)  # all of them: views, not copies
        mx = self.x if whole else self.x[j]
        my = self.y if whole else self.y[j]
        stamp = self.stamp if whole else self.stamp[j]
        fresh = (stamp >= travel[:, None] - MEMORY_PATH)[:, :, None]
        px = np.concatenate([mx.reshape(len(x), -1), wx], axis=1)
        py = np.concatenate([my.reshape(len(x), -1), wy], axis=1)
        dx, dy = px - x[:, None], py - y[:, None]
        dist = np.hypot(dx, dy)
        recent = np.concatenate(
            [np.broadcast_to(fresh, mx.shape).reshape(len(x), -1), np.ones_like(keep)], axis=1
        )
        known = np.isfinite(dx) & (recent | (dist <= MEMORY_RADIUS))
        # Only the points within MEMORY_NEAR, packed to the left (most of the 2.5 m lie
        # behind): the rest can change neither the bounds nor a room the governor uses.
        known, dx, dy, dist = _pack(known & (dist <= MEMORY_NEAR), dx, dy, dist)
        # Back to the robot frame now: range and bearing, and the coordinates along travel.
        rho = np.where(known, dist, np.inf)
        theta = np.arctan2(dy, dx) - phi[:, None]
        lo, hi = sweep_bounds(p, rho, np.where(known, theta, 0.0), known)
        self.bounds[0][i], self.bounds[1][i] = lo, hi
        rx = np.where(known, dx * c + dy * s, 0.0)
        ry = np.where(known, -dx * s + dy * c, 0.0)
        front, rear, across = path_gaps(p, rx, ry, known)
        self.gaps[0][i], self.gaps[1][i], self.gaps[2][i] = front, rear, across


def _pack(
    keep: BoolArray, *arrays: FloatArray
) -> tuple[BoolArray, FloatArray, FloatArray, FloatArray]:
    """Each row's `keep` entries of `arrays` (B, N), in order, at the left of (B, W) arrays,
    W the most any row keeps; the mask of those entries first. The rest: 0, False."""
    row, col = np.nonzero(keep)  # row-major: each row's entries in order
    count = np.bincount(row, minlength=keep.shape[0])
    width = int(count.max(initial=0))
    first = np.cumsum(count) - count
    slot = np.arange(row.size) - first[row]
    mask = np.zeros((keep.shape[0], width), dtype=np.bool_)
    mask[row, slot] = True
    out = []
    for a in arrays:
        packed = np.zeros((keep.shape[0], width))
        packed[row, slot] = a[row, col]
        out.append(packed)
    return mask, out[0], out[1], out[2]
