"""Closed polygons in the output plane (CA50, IMEP): membership and the weighted-L1 closest boundary point.

Used for two sets of steady outputs: the design model's admissible polygon (pssc.py
``admissible_target``, convex) and the plant's reachable outputs on its steady-state map
(steady_map.py ``reachable_polygon``, the image of the input box, not necessarily convex).

Closest point: the weighted L1 distance ``w'|p - y|`` along one edge is piecewise linear in the
position on the edge, with breakpoints where the edge crosses the horizontal or the vertical line
through ``y``; its minimum over the boundary is therefore at a vertex or at such a crossing, and
comparing all of them is exact, for convex and non-convex polygons alike.

Convex polygons (``convex``: every turn of the boundary the same way) reuse the last answer's kind: the weighted
L1 distance is convex, so a boundary point ``p`` that is optimal for ``y`` by a local condition is the unique
optimum.  A vertex ``v`` is, if ``-g`` (``g = (w0 sign(v0 - y0), w1 sign(v1 - y1))``, the cost's gradient at ``v``)
lies strictly inside the cone of the outward normals of its two edges; the crossing of the vertical line
through ``y`` with an edge of outward normal ``n`` is, inside the edge, if ``w1 |n0| < w0 |n1|`` and ``y``
lies beyond it (``sign(y1 - p1) = sign(n1)``); the horizontal line's likewise with the axes swapped.  A
query first checks the condition of the last answer's vertex or edge (a cycle's targets lie close together)
with a relative margin of 1e-6, and computes the point as the full comparison does (the same expression), else it
compares every candidate.

Membership (``contains``): even-odd rule (a ray from ``y`` towards +x crosses the boundary an odd
number of times).  The edges crossing each band between consecutive vertex heights are listed
once, so one query bisects the band and tests only those edges (a handful, not all of them).
"""
from __future__ import annotations

import math
from bisect import bisect_left, bisect_right

import numpy as np

__all__ = ["Polygon"]

#: relative margin of the optimality condition under which a convex polygon reuses its last answer's kind
_MARGIN = 1e-6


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
        turns = (W[:, 0] * np.roll(W, -1, axis=0)[:, 1] - W[:, 1] * np.roll(W, -1, axis=0)[:, 0]).tolist()
        #: every turn of the boundary the same way (the last answer's kind is then reused, module docstring)
        self.convex = all(t > 0 for t in turns) or all(t < 0 for t in turns)
        turn = 1.0 if turns[0] > 0 else -1.0     # outward normal of an edge (e0, e1): turn * (e1, -e0)
        self._normals = [(turn * e1, -turn * e0) for e0, e1 in Wl]
        self._last = None                        # (w0, w1, kind, data) of the last answer (convex only)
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

        A convex polygon first tries the last answer's vertex or edge (module docstring).  Otherwise the
        vertices are visited outwards from ``y0`` along coordinate 0 until ``w0 |v0 - y0|``, a lower bound of
        the cost, exceeds the best; the crossings only on the edges of the band holding ``y``."""
        last = self._last
        if last is not None and last[0] == w0 and last[1] == w1:
            p = self._reuse(last[2], last[3], y0, y1)
            if p is not None:
                return p
        b0, b1, kind, where = self._closest(y0, y1, w0, w1)
        if self.convex:
            condition = self._condition(kind, where, y0, y1, w0, w1)
            self._last = None if condition is None else (w0, w1, kind, condition)
        return b0, b1

    def _reuse(self, kind, condition, y0: float, y1: float):
        """The optimum of (y0, y1) if the optimality condition of the last answer (``_condition``) holds for it:
        that vertex, or the crossing of that edge computed as ``_closest`` does; else None."""
        if kind is None:                    # a vertex: y on the same side of it along both axes
            v0, v1, s0, s1, tol0, tol1 = condition
            return (v0, v1) if (v0 - y0) * s0 > tol0 and (v1 - y1) * s1 > tol1 else None
        (v, iw, v0, v1, e0, e1, _), side = condition
        s = (y0 - v) * iw if kind == 0 else (y1 - v) * iw
        if not _MARGIN < s < 1.0 - _MARGIN:
            return None
        p0 = v0 + s * e0
        p1 = v1 + s * e1
        beyond = y1 - p1 if kind == 0 else y0 - p0   # y beyond the edge along the other axis
        return (p0, p1) if beyond * side > _MARGIN * (1.0 + abs(p1 if kind == 0 else p0)) else None

    def _condition(self, kind, where, y0: float, y1: float, w0: float, w1: float):
        """What ``_reuse`` checks for the answer (``kind``, ``where``) of ``_closest`` at (y0, y1), if the answer
        meets the local optimality condition there with a margin (module docstring), else None."""
        if kind is None:                    # vertex ``where``: -gradient strictly inside its normal cone
            v0, v1 = self.vertices[where].tolist()
            s0, s1 = (1.0 if v0 > y0 else -1.0), (1.0 if v1 > y1 else -1.0)
            g0, g1 = -w0 * s0, -w1 * s1
            a, b = self._normals[where - 1], self._normals[where]    # of the edges into and out of it
            turn = 1.0 if a[0] * b[1] - a[1] * b[0] > 0 else -1.0
            margin = _MARGIN * math.hypot(g0, g1)
            inside = turn * (a[0] * g1 - a[1] * g0) > margin * math.hypot(*a) and \
                turn * (g0 * b[1] - g1 * b[0]) > margin * math.hypot(*b)
            condition = (v0, v1, s0, s1, _MARGIN * (1.0 + abs(v0)), _MARGIN * (1.0 + abs(v1)))
            return condition if inside and self._reuse(None, condition, y0, y1) else None
        n0, n1 = self._normals[where[6]]
        if kind == 0:                       # vertical line: the edge steeper than the cost's level lines
            steep, side = w1 * abs(n0) < w0 * abs(n1) * (1.0 - _MARGIN), (1.0 if n1 > 0 else -1.0)
        else:
            steep, side = w0 * abs(n1) < w1 * abs(n0) * (1.0 - _MARGIN), (1.0 if n0 > 0 else -1.0)
        condition = (where, side)
        return condition if steep and self._reuse(kind, condition, y0, y1) else None

    def _closest(self, y0: float, y1: float, w0: float, w1: float) -> tuple:
        """:meth:`closest_point` comparing every candidate: (p0, p1, kind, data), kind None and data the vertex
        index for a vertex, kind 0 (vertical line) or 1 (horizontal line) and data (band entry, edge index) for
        a crossing."""
        xs, vs = self._vertex_x, self._vertex_sorted
        n = len(xs)
        right = bisect_left(xs, y0)
        left = right - 1
        best, first, b0, b1, kind, where = math.inf, n, None, None, None, 0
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
                best, first, b0, b1, where = cost, i, v0, v1, i
        if b0 is None:                  # non-finite point: the first vertex
            b0, b1 = self.vertices[0].tolist()
        for axis, y, (ends, bands) in ((0, y0, self._crossing_bands[0]), (1, y1, self._crossing_bands[1])):
            for edge in bands[bisect_right(ends, y)]:
                v, iw, v0, v1, e0, e1, _ = edge
                s = (y - v) * iw
                if 0.0 <= s <= 1.0:
                    p0 = v0 + s * e0
                    p1 = v1 + s * e1
                    cost = abs(p0 - y0) * w0 + abs(p1 - y1) * w1
                    if cost < best:
                        best, b0, b1, kind, where = cost, p0, p1, axis, edge
        return b0, b1, kind, where


def _crossing_bands(V, W, invW, ax) -> tuple:
    """(ends, bands): the sorted end points along axis ``ax`` of the edges V[i] -> V[i] + W[i] (those with a
    reciprocal 1 / W[i, ax]), each widened by 1e-9 of its magnitude, and for each band between consecutive
    ends (``bisect_right(ends, y)``) the edges spanning it, in edge order, as (V[i, ax], 1 / W[i, ax], V[i],
    W[i], i).  Widened, the bands hold every edge whose rounded ``s = (y - V[i, ax]) / W[i, ax]`` can lie in
    [0, 1] (its rounding is far below 1e-9 of the end points)."""
    spans = []
    for i, (v, w, iw) in enumerate(zip(V, W, invW)):
        if iw[ax] != iw[ax]:            # NaN: parallel to the line, never crossed at one point
            continue
        a, b = v[ax], v[ax] + w[ax]
        lo, hi = min(a, b), max(a, b)
        tol = 1e-9 * (abs(lo) + abs(hi) + (hi - lo))
        spans.append((lo - tol, hi + tol, (v[ax], iw[ax], v[0], v[1], w[0], w[1], i)))
    ends = sorted({e for lo, hi, _ in spans for e in (lo, hi)})
    bands = [[] for _ in range(len(ends) + 1)]
    for lo, hi, edge in spans:
        for k in range(bisect_right(ends, lo), bisect_right(ends, hi)):
            bands[k].append(edge)
    return ends, bands
