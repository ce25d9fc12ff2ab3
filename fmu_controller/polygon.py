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

from bisect import bisect_right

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
        """The boundary point minimising ``weights' |p - y|`` (module docstring)."""
        return self.closest_points_on_boundary(np.asarray(y, float)[None, :], weights)[0]

    def closest_points_on_boundary(self, Y, weights) -> np.ndarray:
        """:meth:`closest_on_boundary` of every row of ``Y`` (k x 2) in one batch: per row, the first
        candidate of smallest cost in the order vertices, crossings of the vertical line (coordinate 0
        equal), crossings of the horizontal line (coordinate 1 equal)."""
        Y = np.asarray(Y, float)
        V, W, invW = self.vertices, self._W, self._invW
        k, nv = Y.shape[0], V.shape[0]
        s = (Y[:, None, :] - V) * invW    # s[r, i, ax]: edge i's point whose coordinate ax equals Y[r, ax]
        C = np.empty((k, 3, nv, 2))
        C[:, 0] = V
        np.add(V, s[:, :, 0, None] * W, out=C[:, 1])
        np.add(V, s[:, :, 1, None] * W, out=C[:, 2])
        cost = (np.abs(C - Y[:, None, None, :]) @ np.asarray(weights, float)).reshape(k, 3 * nv)
        ok = (s >= 0.0) & (s <= 1.0)      # False for nan: on the edge only
        cost[:, nv:] = np.where(ok.transpose(0, 2, 1).reshape(k, 2 * nv), cost[:, nv:], np.inf)
        return C.reshape(k, 3 * nv, 2)[np.arange(k), cost.argmin(axis=1)]
