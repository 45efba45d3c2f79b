"""Centreline geometry for the synthetic operator: arc length, projection, bends, rays.

The centreline is a polyline; beyond its ends it continues straight along the first and
last segments, so a look-ahead point past the end is still defined. Headings are unwrapped
along the path, so a heading difference over a window is the path's turn there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]


@dataclass(frozen=True)
class Track:
    """A centreline: vertices (K, 2), cumulative arc length (K,), unit directions (K-1, 2)."""

    points: FloatArray
    s: FloatArray
    direction: FloatArray
    heading: FloatArray  # (K-1,) rad, unwrapped

    @classmethod
    def from_points(cls, pts: object) -> Track:
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        d = np.diff(p, axis=0)
        seg = np.hypot(d[:, 0], d[:, 1])
        keep = np.concatenate([[True], seg > 1e-9])  # drop repeated vertices
        p = p[keep]
        if len(p) < 2:
            raise ValueError("a centreline needs two distinct points")
        d = np.diff(p, axis=0)
        seg = np.hypot(d[:, 0], d[:, 1])
        s = np.concatenate([[0.0], np.cumsum(seg)])
        heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        return cls(points=p, s=s, direction=d / seg[:, None], heading=heading)

    @cached_property
    def _seg_lo(self) -> FloatArray:
        lo = self.s[:-1].copy()
        lo[0] = -np.inf
        return lo

    @cached_property
    def _seg_hi(self) -> FloatArray:
        hi = self.s[1:].copy()
        hi[-1] = np.inf
        return hi

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def _segment(self, s: FloatArray) -> IntArray:
        i = np.searchsorted(self.s, s, side="right") - 1
        return np.minimum(np.maximum(i, 0), len(self.direction) - 1)

    def point_at(self, s: FloatArray) -> FloatArray:
        """Points (B, 2) at arc lengths `s` (B,), m; straight on beyond either end."""
        i = self._segment(s)
        out: FloatArray = self.points[i] + (s - self.s[i])[:, None] * self.direction[i]
        return out

    def heading_at(self, s: FloatArray) -> FloatArray:
        """Unwrapped path heading (rad) at `s`."""
        out: FloatArray = self.heading[self._segment(s)]
        return out

    def project(
        self, xy: FloatArray, s_lo: FloatArray, s_hi: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Nearest centreline point to each of `xy` (B, 2) with arc length in [s_lo, s_hi].

        Returns (s, lateral): arc length (m) and signed offset (m, + left of the path). The
        window keeps progress from jumping to another part of a path that passes nearby.
        """
        a = self.points[:-1]  # (S, 2)
        # The extensions beyond the ends belong to the end segments.
        lo = np.maximum(self._seg_lo[None, :], s_lo[:, None])
        hi = np.minimum(self._seg_hi[None, :], s_hi[:, None])
        along = _dot(xy, a, self.direction)  # (B, S)
        s_cand = np.minimum(np.maximum(self.s[:-1][None, :] + along, lo), np.maximum(lo, hi))
        foot = a[None] + (s_cand - self.s[:-1][None, :])[..., None] * self.direction[None]
        dist = np.hypot(*(xy[:, None, :] - foot).transpose(2, 0, 1))
        dist = np.where(hi >= lo, dist, np.inf)
        j = np.argmin(dist, axis=1)
        rows = np.arange(len(xy))
        s_best = s_cand[rows, j]
        dvec = self.direction[j]
        r = xy - foot[rows, j]
        lateral = dvec[:, 0] * r[:, 1] - dvec[:, 1] * r[:, 0]
        return s_best, lateral

    def bends(self, min_angle: float) -> tuple[FloatArray, FloatArray]:
        """Vertices where the path turns by at least `min_angle` (rad): (s (J,), turn (J,))."""
        turn = np.diff(self.heading)
        idx = np.nonzero(np.abs(turn) >= min_angle)[0]
        return self.s[idx + 1].copy(), turn[idx].copy()

    def grid(self, ds: float) -> FloatArray:
        """Arc lengths from 0 to the end in steps of about `ds` m."""
        out: FloatArray = np.linspace(0.0, self.length, max(2, math.ceil(self.length / ds) + 1))
        return out

    def curvature(self, s: FloatArray, window: float) -> FloatArray:
        """|curvature| (1/m) at `s`, averaged over `window` m centred there.

        A polyline corner of turn θ reads θ / window over a stretch `window` long around it,
        which is how a driver sees a sharp bend: as a short arc to drive at low speed.
        """
        h = window / 2.0
        out: FloatArray = np.abs(self.heading_at(s + h) - self.heading_at(s - h)) / window
        return out


def _dot(xy: FloatArray, a: FloatArray, e: FloatArray) -> FloatArray:
    """(B, N): (xy[b] − a[n]) · e[n], for points xy (B, 2) and segments a (N, 2), e (N, 2).

    Two products and a sum per entry, not an einsum: einsum picks its inner loop from the
    operands' strides, which follow the batch shape (one robot collapses an axis), and its
    contiguous loops accumulate with a fused multiply-add where the numpy build has one as
    a baseline instruction (e.g. on ARM) while the others round the product first. A robot's
    value would then depend on how many robots share the batch; separate ufuncs round every
    product and the sum on their own, whatever the shape.
    """
    dx = xy[:, 0:1] - a[:, 0]
    dx *= e[:, 0]
    dy = xy[:, 1:2] - a[:, 1]
    dy *= e[:, 1]
    dx += dy
    return dx


def ray_distance(origin: FloatArray, heading: FloatArray, segs: FloatArray) -> FloatArray:
    """Distance (m) from each origin (B, 2) along `heading` (B,) to the first of `segs`
    (N, 2, 2); inf where the ray meets none."""
    d = np.stack([np.cos(heading), np.sin(heading)], axis=1)  # (B, 2)
    a = segs[:, 0, :]
    e = segs[:, 1, :] - a  # (N, 2)
    denom = d[:, 0:1] * e[None, :, 1] - d[:, 1:2] * e[None, :, 0]  # (B, N)
    w = a[None] - origin[:, None, :]  # (B, N, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / denom
        mu = (w[..., 0] * d[:, 1:2] - w[..., 1] * d[:, 0:1]) / denom
    hit = (np.abs(denom) > 1e-12) & (lam >= 0.0) & (mu >= 0.0) & (mu <= 1.0)
    out: FloatArray = np.where(hit, lam, np.inf).min(axis=1)
    return out


def clearance(xy: FloatArray, segs: FloatArray, radius: float) -> FloatArray:
    """Distance (m) from circles of `radius` at `xy` (B, 2) to the nearest of `segs`."""
    a = segs[:, 0, :]
    ab = segs[:, 1, :] - a
    t = np.minimum(np.maximum(_dot(xy, a, ab) / np.einsum("nk,nk->n", ab, ab), 0.0), 1.0)
    foot = a[None] + t[..., None] * ab[None]
    out: FloatArray = np.hypot(*(xy[:, None, :] - foot).transpose(2, 0, 1)).min(axis=1) - radius
    return out
