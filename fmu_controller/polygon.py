"""Closed polygons in the output plane (CA50, IMEP): membership and the weighted-L1 closest boundary point.

Used for two sets of steady outputs: the design model's admissible polygon (pssc.py
``admissible_target``, convex) and the plant's reachable outputs on its steady-state map
(steady_map.py ``reachable_polygon``, the image of the input box, not necessarily convex).

Closest point: the weighted L1 distance ``w'|p - y|`` along one edge is piecewise linear in the
position on the edge, with breakpoints where the edge crosses the horizontal or the vertical line
through ``y``; its minimum over the boundary is therefore at a vertex or at such a crossing, and
comparing all of them is exact, for convex and non-convex polygons alike.

Membership (``contains``): even-odd rule (a ray from ``y`` towards +x crosses the boundary an odd
number of times).  The edges crossing each band between consecutive vertex heights are listed
once, so one query bisects the band and tests only those edges (a handful, not all of them).
"""
from __future__ import annotations

import math
from bisect import bisect_left, bisect_right

import numpy as np

__all__ = ["Polygon"]


class Polygon:
    """A closed polygon from its vertices in boundary order (shape (k, 2), k >= 3; consecutive
    duplicates within 1e-9 are dropped, the last vertex joins the first)."""

    def __init__(self, vertices) -> None:
        V = np.asarray(vertices, float)
        if V.ndim != 2 or V.shape[1] != 2 or not np.all(np.isfinite(V)):
            raise ValueError(f"polygon vertices must be finite points in the plane, got shape {V.shape}")
        keep = np.r_[True, np.linalg.norm(np.diff(V, axis=0), axis=1) > 1e-9]
        V = V[keep]
        if len(V) > 1 and np.linalg.norm(V[-1] - V[0]) <= 1e-9:
            V = V[:-1]
        if len(V) < 3:
            raise ValueError(f"a polygon needs at least 3 distinct vertices, got {len(V)}")
        self.vertices = V
        W = np.roll(V, -1, axis=0) - V                  # edge i: V[i] -> V[i+1]
        invW = np.full_like(W, np.nan)
        nz = np.abs(W) > 1e-12
        invW[nz] = 1.0 / W[nz]
        self._W, self._invW = W, invW
        # closest point, as Python floats: the vertices sorted by coordinate 0 (with their index), and per
        # axis the edges crossing each band between their (widened) end points along it
        Vl, Wl, iWl = V.tolist(), W.tolist(), invW.tolist()
        order = sorted(range(len(Vl)), key=lambda i: (Vl[i][0], i))
        self._vertex_x = [Vl[i][0] for i in order]
        self._vertex_sorted = [(Vl[i][0], Vl[i][1], i) for i in order]
        self._crossing_bands = [_crossing_bands(Vl, Wl, iWl, ax) for ax in (0, 1)]
        # membership: for each band between consecutive vertex heights, the edges spanning it
        x0, y0 = V[:, 0].tolist(), V[:, 1].tolist()
        x1, y1 = np.roll(V[:, 0], -1).tolist(), np.roll(V[:, 1], -1).tolist()
        self._heights = sorted(set(y0))
        bands = [[] for _ in range(len(self._heights) + 1)]
        for i in range(len(V)):
            lo, hi = min(y0[i], y1[i]), max(y0[i], y1[i])
            if lo == hi:
                continue                                 # horizontal: never crossed by the ray's rule
            slope = (x1[i] - x0[i]) / (y1[i] - y0[i])
            for b in range(bisect_right(self._heights, lo), bisect_right(self._heights, hi)):
                bands[b].append((x0[i], y0[i], slope))
        self._bands = bands

    @property
    def edges(self) -> tuple:
        """(W, invW): the edges V[i] -> V[i+1] and the reciprocals of their components (NaN where 0)."""
        return self._W, self._invW

    def contains(self, y) -> bool:
        """Whether the point ``y`` lies inside (even-odd rule; a point on the boundary may fall either way)."""
        a, b = float(y[0]), float(y[1])
        n = 0
        for x0, y0, slope in self._bands[bisect_right(self._heights, b)]:
            if x0 + (b - y0) * slope > a:
                n += 1
        return bool(n & 1)

    def closest_on_boundary(self, y, weights) -> np.ndarray:
        """The boundary point minimising ``weights' |p - y|`` (module docstring): the first candidate of
        smallest cost in the order vertices, crossings of the vertical line through ``y`` (coordinate 0
        equal), crossings of the horizontal line (coordinate 1 equal); each crossing is ``V[i] + s W[i]``,
        ``s = (y - V[i]) / W[i]`` along its axis, on the edge (``0 <= s <= 1``)."""
        w0, w1 = (float(v) for v in np.asarray(weights, float).reshape(2))
        return np.array(self.closest_point(float(y[0]), float(y[1]), w0, w1))

    def closest_point(self, y0: float, y1: float, w0: float, w1: float) -> tuple:
        """:meth:`closest_on_boundary` of the point (y0, y1) with the weights (w0, w1), as Python floats: the
        boundary point (p0, p1) minimising ``w0 |p0 - y0| + w1 |p1 - y1|`` (the first of equal cost).

        The vertices are visited outwards from ``y0`` along coordinate 0 until ``w0 |v0 - y0|``, a lower
        bound of the cost, exceeds the best; the crossings only on the edges of the band holding ``y``."""
        xs, vs = self._vertex_x, self._vertex_sorted
        n = len(xs)
        right = bisect_left(xs, y0)
        left = right - 1
        best, first, b0, b1 = math.inf, n, None, None
        while left >= 0 or right < n:
            if right < n and (left < 0 or xs[right] - y0 <= y0 - xs[left]):
                v0, v1, i = vs[right]
                right += 1
            else:
                v0, v1, i = vs[left]
                left -= 1
            bound = abs(v0 - y0) * w0
            if bound > best:            # every vertex left is at least as far along coordinate 0
                break
            cost = bound + abs(v1 - y1) * w1
            if cost < best or (cost == best and i < first):
                best, first, b0, b1 = cost, i, v0, v1
        if b0 is None:                  # non-finite point: the first vertex
            b0, b1 = self.vertices[0].tolist()
        for y, (ends, bands) in ((y0, self._crossing_bands[0]), (y1, self._crossing_bands[1])):
            for v, iw, v0, v1, e0, e1 in bands[bisect_right(ends, y)]:
                s = (y - v) * iw
                if 0.0 <= s <= 1.0:
                    p0 = v0 + s * e0
                    p1 = v1 + s * e1
                    cost = abs(p0 - y0) * w0 + abs(p1 - y1) * w1
                    if cost < best:
                        best, b0, b1 = cost, p0, p1
        return b0, b1


def _crossing_bands(V, W, invW, ax) -> tuple:
    """(ends, bands): the sorted end points along axis ``ax`` of the edges V[i] -> V[i] + W[i] (those with a
    reciprocal 1 / W[i, ax]), each widened by 1e-9 of its magnitude, and for each band between consecutive
    ends (``bisect_right(ends, y)``) the edges spanning it, in edge order, as (V[i, ax], 1 / W[i, ax], V[i],
    W[i]).  Widened, the bands hold every edge whose rounded ``s = (y - V[i, ax]) / W[i, ax]`` can lie in
    [0, 1] (its rounding is far below 1e-9 of the end points)."""
    spans = []
    for v, w, iw in zip(V, W, invW):
        if iw[ax] != iw[ax]:            # NaN: parallel to the line, never crossed at one point
            continue
        a, b = v[ax], v[ax] + w[ax]
        lo, hi = min(a, b), max(a, b)
        tol = 1e-9 * (abs(lo) + abs(hi) + (hi - lo))
        spans.append((lo - tol, hi + tol, (v[ax], iw[ax], v[0], v[1], w[0], w[1])))
    ends = sorted({e for lo, hi, _ in spans for e in (lo, hi)})
    bands = [[] for _ in range(len(ends) + 1)]
    for lo, hi, edge in spans:
        for k in range(bisect_right(ends, lo), bisect_right(ends, hi)):
            bands[k].append(edge)
    return ends, bands
