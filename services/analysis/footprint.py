"""The wheels' outline against the walls: how close each wheel comes to a wall.

The wheels sit at ±L = ±0.17 m from the centre, outside the 0.11 m body circle, so a wheel
can touch a wall while the body circle stays clear. Pure numpy: each wheel is a rectangle
2·R_w long (the tyre seen from above) and `wheel_width` wide, centred at (0, ±L) in the
robot frame; its distance to a wall segment is 0 where they cross, else the least of its
corners' distances to the segment and the segment's ends' distances to its edges.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

_CORNERS = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])  # around the outline


def wheel_corners(
    x: FloatArray,
    y: FloatArray,
    phi: FloatArray,
    half_track: float,
    wheel_radius: float,
    wheel_width: float,
) -> FloatArray:
    """(N, 2, 4, 2): for each pose, the left (0) and right (1) wheel's corners, world frame."""
    half = np.array([wheel_radius, wheel_width / 2.0])
    out = np.empty((x.size, 2, 4, 2))
    c, s = np.cos(phi)[:, None], np.sin(phi)[:, None]
    for w, side in enumerate((1.0, -1.0)):
        local = _CORNERS * half + np.array([0.0, side * half_track])  # (4, 2)
        out[:, w, :, 0] = x[:, None] + c * local[:, 0] - s * local[:, 1]
        out[:, w, :, 1] = y[:, None] + s * local[:, 0] + c * local[:, 1]
    return out


def _point_segment(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distances from points p (..., 2) to segments a→b (broadcast)."""
    ab = b - a
    denom = np.maximum(np.sum(ab * ab, axis=-1), 1e-18)
    t = np.clip(np.sum((p - a) * ab, axis=-1) / denom, 0.0, 1.0)
    d: FloatArray = np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)
    return d


def _cross(o: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    r: FloatArray = (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (
        b[..., 0] - o[..., 0]
    )
    return r


def pair_distance(corners: FloatArray, segs: FloatArray) -> FloatArray:
    """(P,) distance from each convex polygon `corners` (P, K, 2) to its own segment `segs`
    (P, 2, 2); 0 where they cross or the segment lies inside."""
    a, b = segs[:, None, 0, :], segs[:, None, 1, :]  # (P, 1, 2)
    e0, e1 = corners, np.roll(corners, -1, axis=1)  # the polygon's edges (P, K, 2)
    corner_d = _point_segment(corners, a, b).min(axis=1)  # corners to the segment
    end_d = np.minimum(_point_segment(a, e0, e1), _point_segment(b, e0, e1)).min(axis=1)
    d1, d2 = _cross(a, b, e0), _cross(a, b, e1)
    d3, d4 = _cross(e0, e1, a), _cross(e0, e1, b)
    crosses = (((d1 * d2) <= 0.0) & ((d3 * d4) <= 0.0)).any(axis=1)
    side = _cross(e0, e1, a)  # one segment end inside: the same side of every edge
    inside = np.all(side >= 0.0, axis=1) | np.all(side <= 0.0, axis=1)
    dist: FloatArray = np.where(crosses | inside, 0.0, np.minimum(corner_d, end_d))
    return dist


def polygon_segment_distance(corners: FloatArray, segs: FloatArray) -> FloatArray:
    """(M,) least distance from each convex polygon `corners` (M, K, 2) to any of the
    segments `segs` (S, 2, 2); 0 where one crosses or lies inside a polygon."""
    m, s = corners.shape[0], segs.shape[0]
    pairs = pair_distance(np.repeat(corners, s, axis=0), np.tile(segs, (m, 1, 1)))
    out: FloatArray = pairs.reshape(m, s).min(axis=1)
    return out


def least_wheel_clearances(
    x: FloatArray,
    y: FloatArray,
    phi: FloatArray,
    segs: FloatArray,
    half_track: float,
    wheel_radius: float,
    wheel_width: float,
) -> tuple[float, float]:
    """The least distance of the left and the right wheel to any segment over the poses.

    Exact, but only at the poses that can matter: a wheel lies within `reach` of the centre,
    so at a pose whose centre is d from the walls it is at least d − reach away; poses whose
    bound cannot beat the best exact value found are skipped (most of a trial is far from
    every wall)."""
    if x.size == 0:
        return math.inf, math.inf
    reach = half_track + math.hypot(wheel_radius, wheel_width / 2.0)
    centres = np.stack([x, y], axis=-1)[:, None, :]
    d_seg = _point_segment(centres, segs[None, :, 0, :], segs[None, :, 1, :])  # (N, S)
    d_centre = d_seg.min(axis=1)
    order = np.argsort(d_centre)

    def exact(idx: npt.NDArray[np.intp]) -> list[float]:
        # Only the segments that can be a wheel's nearest at each pose: no wheel is nearer
        # a segment than its centre distance less `reach`, nor farther from the centre's
        # nearest segment than that distance plus `reach`.
        near = d_seg[idx] <= d_centre[idx, None] + 2.0 * reach
        pose, seg = np.nonzero(near)
        corners = wheel_corners(x[idx], y[idx], phi[idx], half_track, wheel_radius, wheel_width)
        return [float(pair_distance(corners[pose, w], segs[seg]).min()) for w in (0, 1)]

    # The nearest poses give a first answer; then, at once, every pose that could beat it.
    best = exact(order[:128])
    rest = order[128:]
    rest = rest[d_centre[rest] - reach < max(best)]
    if rest.size:
        best = [min(a, b) for a, b in zip(best, exact(rest), strict=True)]
    return best[0], best[1]
