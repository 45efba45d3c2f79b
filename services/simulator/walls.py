"""Walls and obstacles of a course as arrays: clearance, contact normals, segment culling."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from schemas.course import MIN_SEGMENT, Course
from schemas.errors import CourseError
from services import fastnp as _umath
from services.fastnp import count_nonzero as _count

FloatArray = npt.NDArray[np.float64]
# np.clip's ufunc and np.count_nonzero's C function, without their Python wrappers (the
# same numbers; a wrapper costs more than the work on a few dozen robots).
_clip: np.ufunc = _umath.clip
IntArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]

MAX_GRID_CELLS = 250_000  # the culling grid coarsens its cells rather than grow past this
_TINY = 1e-12  # m: below this a centre counts as lying on the segment (normal from the segment)


@dataclass(frozen=True)
class Contact:
    """Per robot: clearance (m, < 0 when overlapping), nearest wall point, outward unit normal.

    The normal points from the wall towards the free side, so moving the centre along it
    increases the clearance.
    """

    clearance: FloatArray  # (B,)
    point: FloatArray  # (B, 2)
    normal: FloatArray  # (B, 2)


@dataclass(frozen=True)
class SegmentGrid:
    """A uniform grid whose cells list every segment that may lie within `radius` of a point
    in the cell (a superset: the ray and contact code still test each candidate exactly)."""

    radius: float  # m
    origin: FloatArray  # (2,) lower-left corner of cell (0, 0)
    cell: float  # m, side of a square cell
    shape: tuple[int, int]  # (nx, ny)
    cells: IntArray  # (nx * ny, K) segment indices, padded with -1

    def near(self, x: FloatArray, y: FloatArray) -> tuple[IntArray, BoolArray]:
        """Candidate segment indices (B, K) and their validity mask (B, K)."""
        nx, ny = self.shape
        ix = np.floor((np.asarray(x, dtype=np.float64) - self.origin[0]) / self.cell)
        iy = np.floor((np.asarray(y, dtype=np.float64) - self.origin[1]) / self.cell)
        # Outside the grid (or NaN) no segment is within `radius`: the grid spans them all ± radius.
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        flat = np.where(inside, ix * ny + iy, 0).astype(np.intp)
        idx = self.cells[flat]
        valid = (idx >= 0) & inside[:, None]
        return np.where(valid, idx, 0), valid


@dataclass(frozen=True, eq=False)
class Walls:
    """Every wall and obstacle edge as segments start[i] → end[i]; obstacles also as polygons.

    Walls are two-sided lines; obstacles are closed polygons, and a centre inside one has
    negative clearance.
    """

    start: FloatArray  # (N, 2)
    end: FloatArray  # (N, 2)
    poly_start: FloatArray  # (P, 2) edges of the obstacle polygons
    poly_end: FloatArray  # (P, 2)
    poly_onehot: FloatArray  # (P, n_poly): which polygon each edge belongs to
    is_edge: BoolArray  # (N,) the segment is an obstacle edge (else part of a wall)
    _grids: dict[float, SegmentGrid] = field(default_factory=dict, repr=False)
    _inv_len2: FloatArray = field(init=False, repr=False)
    _perp: FloatArray = field(init=False, repr=False)
    _sx: FloatArray = field(init=False, repr=False)
    _sy: FloatArray = field(init=False, repr=False)
    _ex: FloatArray = field(init=False, repr=False)
    _ey: FloatArray = field(init=False, repr=False)
    _offsets: dict[int, IntArray] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        seg = self.end - self.start
        length = np.linalg.norm(seg, axis=1)
        if seg.shape[0] == 0:
            raise CourseError("<segments>", "walls", "a course needs at least one wall segment")
        if not np.all(length >= MIN_SEGMENT):
            bad = int(np.argmin(length >= MIN_SEGMENT))
            raise CourseError("<segments>", f"segments.{bad}", "zero length or not finite")
        # Frozen: derived arrays are set once here.
        object.__setattr__(self, "_inv_len2", 1.0 / (length * length))
        object.__setattr__(
            self, "_perp", np.stack([-seg[:, 1], seg[:, 0]], axis=-1) / length[:, None]
        )
        # Per-axis copies for `clearance` (the same values `contact` derives each call).
        sx, sy = self.start[:, 0].copy(), self.start[:, 1].copy()
        object.__setattr__(self, "_sx", sx)
        object.__setattr__(self, "_sy", sy)
        object.__setattr__(self, "_ex", self.end[:, 0] - sx)
        object.__setattr__(self, "_ey", self.end[:, 1] - sy)
        object.__setattr__(self, "_offsets", {})

    @classmethod
    def from_course(cls, course: Course) -> Walls:
        """The walls and obstacles of `course` (segments from `course.segments`)."""
        return cls.from_segments(course.segments, course.obstacles)

    @classmethod
    def from_segments(
        cls,
        segments: npt.ArrayLike,
        obstacles: Sequence[Sequence[tuple[float, float]]] = (),
    ) -> Walls:
        """Walls from (N, 2, 2) segments; `obstacles` are polygons whose edges are already
        among `segments` (as in `Course.segments`) and only add the inside test."""
        segs = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2)
        edges: list[tuple[tuple[float, float], tuple[float, float], int]] = []
        for k, poly in enumerate(obstacles):
            pts = [(float(px), float(py)) for px, py in poly]
            edges.extend((a, b, k) for a, b in zip(pts, pts[1:] + pts[:1], strict=True))
        onehot = np.zeros((len(edges), len(obstacles)), dtype=np.float64)
        for i, (_, _, k) in enumerate(edges):
            onehot[i, k] = 1.0
        seg_set = [((float(a[0]), float(a[1])), (float(b[0]), float(b[1]))) for a, b in segs]
        edge_set = {(a, b) for a, b, _ in edges}
        if not edge_set <= set(seg_set):
            raise CourseError(
                "<segments>", "obstacles", "an obstacle edge is not among the segments"
            )
        is_edge = np.array([ab in edge_set for ab in seg_set], dtype=np.bool_)
        return cls(
            start=segs[:, 0, :].copy(),
            end=segs[:, 1, :].copy(),
            poly_start=np.array([e[0] for e in edges], dtype=np.float64).reshape(-1, 2),
            poly_end=np.array([e[1] for e in edges], dtype=np.float64).reshape(-1, 2),
            poly_onehot=onehot,
            is_edge=is_edge.reshape(-1),
        )

    @property
    def count(self) -> int:
        """Number of segments N."""
        return int(self.start.shape[0])

    def inside(self, x: FloatArray, y: FloatArray) -> BoolArray:
        """(B,) whether each point is strictly inside an obstacle polygon (even-odd rule)."""
        px = np.asarray(x, dtype=np.float64)[:, None]
        py = np.asarray(y, dtype=np.float64)[:, None]
        if self.poly_onehot.shape[1] == 0:
            return np.zeros(px.shape[0], dtype=np.bool_)
        x1, y1 = self.poly_start[:, 0], self.poly_start[:, 1]
        x2, y2 = self.poly_end[:, 0], self.poly_end[:, 1]
        straddles = (y1 > py) != (y2 > py)
        dy = np.where(y2 == y1, 1.0, y2 - y1)  # horizontal edges never straddle
        crosses = straddles & (px < x1 + (py - y1) * (x2 - x1) / dy)
        counts = crosses.astype(np.float64) @ self.poly_onehot  # (B, n_poly)
        result: BoolArray = np.any(np.mod(counts, 2.0) == 1.0, axis=1)
        return result

    def contact(self, x: FloatArray, y: FloatArray, radius: float) -> Contact:
        """Clearance of circles of `radius` at (x, y), nearest wall point and outward normal.

        Clearance is the distance from the circle to the nearest segment (negative when the
        circle overlaps it); for a centre inside an obstacle it is −(distance + radius), the
        distance the circle must move along the normal to get clear.
        """
        px = np.asarray(x, dtype=np.float64)
        py = np.asarray(y, dtype=np.float64)
        sx, sy = self.start[:, 0], self.start[:, 1]
        ex, ey = self.end[:, 0] - sx, self.end[:, 1] - sy
        rx = px[:, None] - sx  # (B, N)
        ry = py[:, None] - sy
        t = np.clip((rx * ex + ry * ey) * self._inv_len2, 0.0, 1.0)
        rx -= t * ex  # now centre minus closest point
        ry -= t * ey
        dist2 = rx * rx + ry * ry
        inside = self.inside(px, py)
        if inside.any():
            # The way out of an obstacle is through one of its own edges.
            dist2 = np.where(inside[:, None] & ~self.is_edge[None, :], np.inf, dist2)
        j = np.argmin(dist2, axis=1)  # (B,) nearest segment
        rows = np.arange(px.shape[0])
        dx, dy = rx[rows, j], ry[rows, j]
        dist = np.sqrt(dist2[rows, j])
        on_line = dist <= _TINY
        safe = np.where(on_line, 1.0, dist)
        # A centre on the segment itself has no direction to it: use the segment's normal.
        nx = np.where(on_line, self._perp[j, 0], dx / safe)
        ny = np.where(on_line, self._perp[j, 1], dy / safe)
        sign = np.where(inside, -1.0, 1.0)
        clearance = np.where(inside, -(dist + radius), dist - radius)
        return Contact(
            clearance=clearance,
            point=np.stack([px - dx, py - dy], axis=-1),
            normal=np.stack([sign * nx, sign * ny], axis=-1),
        )

    def clearance(self, x: FloatArray, y: FloatArray, radius: float) -> FloatArray:
        """(B,) distance from each body circle to the nearest wall or obstacle edge (m).

        The same numbers as `contact(...).clearance`, without the point and normal.
        """
        px = np.asarray(x, dtype=np.float64)
        py = np.asarray(y, dtype=np.float64)
        if self.poly_onehot.shape[1] > 0 and _count(self.inside(px, py)):
            return self.contact(px, py, radius).clearance
        # The same operations as `contact`, in the same order, into reused buffers.
        sx, sy, ex, ey = self._sx, self._sy, self._ex, self._ey
        b = px.shape[0]
        rx = np.subtract(px[:, None], sx)
        ry = np.subtract(py[:, None], sy)
        t = np.multiply(rx, ex)
        tmp = np.multiply(ry, ey)
        t += tmp
        t *= self._inv_len2
        _clip(t, 0.0, 1.0, out=t)
        np.multiply(t, ex, out=tmp)
        rx -= tmp
        np.multiply(t, ey, out=tmp)
        ry -= tmp
        rx *= rx
        ry *= ry
        rx += ry  # dist2
        j = rx.argmin(axis=1)
        d2: FloatArray = rx.ravel().take(j + self._row_offsets(b))
        np.sqrt(d2, out=d2)
        d2 -= radius
        return d2

    def _row_offsets(self, b: int) -> IntArray:
        """[0, N, 2N, ...] for B rows: flat indices of row starts in a (B, N) array."""
        found = self._offsets.get(b)
        if found is None:
            found = np.arange(b, dtype=np.intp) * self.count
            self._offsets[b] = found
        return found

    def grid(self, radius: float) -> SegmentGrid:
        """The culling grid for query `radius` (m), built once per radius and kept."""
        key = float(radius)
        found = self._grids.get(key)
        if found is None:
            found = _build_grid(self.start, self.end, key)
            self._grids[key] = found
        return found

    def near(self, x: FloatArray, y: FloatArray, radius: float) -> tuple[IntArray, BoolArray]:
        """Per robot, indices (B, K) of a superset of the segments within `radius` of (x, y)
        and their validity mask (B, K)."""
        return self.grid(radius).near(x, y)


def _segment_distances(points: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distances from points (C, 2) to one segment a→b."""
    ab = b - a
    t = np.clip(((points - a) @ ab) / float(ab @ ab), 0.0, 1.0)
    closest = a + t[:, None] * ab
    d: FloatArray = np.linalg.norm(points - closest, axis=1)
    return d


def _build_grid(start: FloatArray, end: FloatArray, radius: float) -> SegmentGrid:
    if not (radius > 0.0 and math.isfinite(radius)):
        raise ValueError(f"culling radius must be positive and finite, got {radius}")
    lo = np.minimum(start.min(axis=0), end.min(axis=0)) - radius
    hi = np.maximum(start.max(axis=0), end.max(axis=0)) + radius
    extent = hi - lo
    cell = radius / 2.0
    # Coarser cells for a huge course, so the grid stays a bounded table.
    cell = max(cell, math.sqrt(float(extent[0] * extent[1]) / MAX_GRID_CELLS))
    nx = max(1, math.ceil(float(extent[0]) / cell))
    ny = max(1, math.ceil(float(extent[1]) / cell))
    # A point in a cell is within cell·√2/2 of its centre, so this reach keeps every segment
    # that can be within `radius` of any point of the cell.
    reach = radius + cell * math.sqrt(0.5)
    lists: list[list[int]] = [[] for _ in range(nx * ny)]
    for i in range(start.shape[0]):
        s_lo = np.minimum(start[i], end[i]) - reach
        s_hi = np.maximum(start[i], end[i]) + reach
        ix0, iy0 = np.maximum(np.floor((s_lo - lo) / cell).astype(int), 0)
        ix1 = min(nx - 1, int(np.floor((s_hi[0] - lo[0]) / cell)))
        iy1 = min(ny - 1, int(np.floor((s_hi[1] - lo[1]) / cell)))
        mx, my = np.meshgrid(np.arange(ix0, ix1 + 1), np.arange(iy0, iy1 + 1), indexing="ij")
        gx, gy = mx.ravel(), my.ravel()
        centres = lo + (np.stack([gx, gy], axis=-1) + 0.5) * cell
        keep = _segment_distances(centres, start[i], end[i]) <= reach
        for cx, cy in zip(gx[keep], gy[keep], strict=True):
            lists[int(cx) * ny + int(cy)].append(i)
    width = max(1, *(len(c) for c in lists))
    cells = np.full((nx * ny, width), -1, dtype=np.intp)
    for k, c in enumerate(lists):
        cells[k, : len(c)] = c
    return SegmentGrid(radius=radius, origin=lo, cell=cell, shape=(nx, ny), cells=cells)
